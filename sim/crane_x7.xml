<!--
  RT Corporation CRANE-X7, 7 arm joints, with the clamping article's hexagonal-prism impactor in place
  of the gripper. This one file is loaded by MuJoCo (the plant, through sim/clamp_scene.xml) and by
  Pinocchio (the controller's model, crane_hil/model/robot.py); edit it, not copies of its numbers.

  Sources (see /work/shared/facts/crane-x7.md):
    kinematics  facts §1.1 (rt-net crane_x7_description URDF; every joint origin has rpy = 0)
    inertials   facts §2 (URDF <inertial>); links 2, 4 and 6 (upper_arm_fixed, lower_arm_fixed, wrist)
                store their tensor in a frame rotated +90 deg about x: the fullinertia below is that
                tensor rotated into the link frame, I_link = Rx(90) I Rx(90)^T (computed; it matches the
                rotated block of facts §2). All inertials are written as pos + fullinertia
                (ixx iyy izz ixy ixz iyz) in the body frame, so Pinocchio and MuJoCo read the same numbers.
    limits      facts §1.3, servo EEPROM column: rad = (raw - 2048) * 2 pi / 4096
    motors      facts §3.1 and dynamixel-x-series.md §1.1-1.2

  Frames: the world/base frame is the underside of the mounting plate (z up). J2's centre is at
  z = 0.005 + 0.036 + 0.064 = 0.105 (the article's modified-DH d1). The tool flange is the J7 frame
  (gripper_base_link); the TCP (site "tcp") is the impactor tip, 0.076 past the flange along tool z,
  i.e. 0.095 past the J6 centre (the article's d7).

  Contacts: only the impactor prism is collidable (contype/conaffinity 1); the link geoms are visual
  (contype 0), because the clamping experiment involves the tip only and the real arm's joint limits
  keep links from meeting. The scene (sim/clamp_scene.xml) adds the dummy and its contact pair.
-->
<mujoco model="crane_x7_impactor">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!-- Integrator: semi-implicit Euler with explicit damping (eulerdamp off), 1 ms step, chosen by
       measurement with the clamp scene: under a steady 20 N press on the 75 N/mm dummy (0.09 kg,
       82 N s/m) implicitfast, implicit and Euler-with-implicit-damping all chatter (+-7 N at 1 ms;
       the implicit damping of the light dummy does not agree with the contact solve), while this
       setting and RK4 hold the force to 1 mN; RK4 costs about 4x per step. Explicit damping is stable
       while (omega dt)^2 + 2 c dt / m < 4 for every damped dof: the arm's joints are far inside
       (c dt / armature < 3e-3); crane_hil.sim.plant checks the dummy's spring-damper against it.
       gravity 9.81: Pinocchio's default too (RobotModel copies this value anyway). -->
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <!-- ONE PLACE for the joint drive-train numbers (armature, frictionloss, damping). All three are
         estimates; none has been identified on the real arm.

         armature = reflected rotor inertia J_rotor * N^2 (kg m^2). No public rotor inertia exists for
         the Dynamixel motors; it is estimated from the motor class:
           XM430-W350 (353.5:1): a 16-17 mm coreless DC motor (the XH430 sibling lists a Maxon
             coreless); that class has rotor inertias of 0.5-0.9 g cm^2. Taken: 0.60 g cm^2 =
             6.0e-8 kg m^2 -> 6.0e-8 * 353.5^2 = 7.5e-3 kg m^2 (range 3.7e-3 .. 1.1e-2, i.e. +-50 %).
           XM540-W270 (272.5:1): a larger coreless motor (about 3.3x the XM430's motor torque,
             10.6/272.5 vs 4.1/353.5 N m before gear losses); scaling the inertia with torque^1.25
             gives 2.7 g cm^2, taken 3.0 g cm^2 = 3.0e-7 kg m^2 -> 3.0e-7 * 272.5^2 = 2.23e-2 kg m^2
             (+-50 %).
           Cross-check: the voltage-driven mechanical time constant J_out / (stall torque / no-load
           speed) is 7.5e-3 / (4.1 / 4.817) = 8.8 ms (XM430) and 2.23e-2 / (10.6 / 3.142) = 6.6 ms
           (XM540), the 5-10 ms typical of small coreless motors.
           The reflected inertia dominates the distal links (J7's own axial inertia is ~5e-5 kg m^2).
         frictionloss = dry (Coulomb) friction at the output, N m. The URDF's 0.2 N m is a Gazebo
           placeholder. In current mode an unloaded XM430 settles near 5 LSB = 13 mA
           (dynamixel-x-series.md §1.2), i.e. 13 mA * 1.783 N m/A = 0.024 N m of breakaway torque; gear
           friction grows with load, so twice that is taken: 0.05 N m (XM430) and 0.08 N m for the
           larger XM540 gear train. Uncertainty: a factor of 2 either way. Kept modest on purpose:
           the article's figures (docs/method.md) must stay reachable with its gains.
         damping = viscous friction at the output, N m s/rad. Assumed: about 0.05 N m of speed-dependent
           loss at the XM430's 4.8 rad/s no-load speed -> 0.01; 0.02 for the XM540. Uncertainty: x3.
           (In current mode the servo's current loop cancels the motor's back-EMF damping, so none of
           the 0.85 N m s/rad voltage-mode damping belongs here.)

         motor ctrlrange = Kt * Current Limit (gear 1, torque at the joint):
           XM430-W350: 1.783 N m/A * 3.21 A = 5.723 N m;  XM540-W270: 2.409 N m/A * 5.51 A = 13.27 N m.
           (At 12 V the servos stall earlier, at 4.1 / 10.6 N m: the supply voltage, not the current
           limit, is then what bounds the torque.) -->
    <default class="xm430">
      <joint armature="7.5e-3" frictionloss="0.05" damping="0.01"/>
      <motor gear="1" ctrlrange="-5.723 5.723"/>
    </default>
    <default class="xm540">
      <joint armature="2.23e-2" frictionloss="0.08" damping="0.02"/>
      <motor gear="1" ctrlrange="-13.27 13.27"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0" rgba="0.85 0.85 0.85 1"/>
    </default>
  </default>

  <asset>
    <!-- the impactor: a regular hexagonal prism, circumradius 3 mm, 40 mm long, centred on its body
         origin (prism axis = z). Used for collision; its inertia is given explicitly below. -->
    <mesh name="hex_prism" vertex="
       0.003     0         -0.020   0.0015  0.0025981 -0.020  -0.0015  0.0025981 -0.020
      -0.003     0         -0.020  -0.0015 -0.0025981 -0.020   0.0015 -0.0025981 -0.020
       0.003     0          0.020   0.0015  0.0025981  0.020  -0.0015  0.0025981  0.020
      -0.003     0          0.020  -0.0015 -0.0025981  0.020   0.0015 -0.0025981  0.020"/>
  </asset>

  <worldbody>
    <!-- the mounting plate (massless in the URDF), its underside is the base frame -->
    <geom name="mounting_plate" class="visual" type="box" pos="-0.01505 0 0.0025"
          size="0.06495 0.05 0.0025" rgba="0.3 0.3 0.3 1"/>

    <!-- shoulder_fixed_part_link: the fixed base (no joint). The URDF puts its frame on top of the
         5 mm mounting plate; here the body frame is the base frame itself (the plate underside) and
         the 0.005 offset is folded into its CoM and into link1's position, because pin 4.1's MJCF
         parser drops the pos of a jointless body that hangs from the world (joint1 came out 5 mm low).
         URDF CoM (-6.73e-3, -1.00e-6, 1.79e-2) + (0, 0, 0.005). -->
    <body name="base">
      <inertial pos="-6.73e-3 -1.00e-6 2.29e-2" mass="0.388"
                fullinertia="3.25e-4 4.83e-4 5.86e-4 1.20e-9 -4.71e-5 1.95e-8"/>
      <geom class="visual" type="cylinder" pos="0 0 0.023" size="0.035 0.018"/>

      <!-- shoulder_revolute_part_link: J1 at 0.005 + 0.036 = 0.041 above the base frame -->
      <body name="link1" pos="0 0 0.041">
        <inertial pos="2.43e-4 -1.05e-4 4.70e-2" mass="0.253"
                  fullinertia="1.79e-4 1.76e-4 8.96e-5 -7.32e-8 8.89e-7 6.23e-7"/>
        <joint name="joint1" class="xm430" axis="0 0 1" range="-2.7396897 2.7396897"/>
        <geom class="visual" type="cylinder" pos="0 0 0.032" size="0.025 0.032"/>

        <!-- upper_arm_fixed_part_link (URDF tensor rotated by Rx(+90 deg) into the link frame) -->
        <body name="link2" pos="0 0 0.064">
          <inertial pos="3.10e-5 1.90e-5 3.42e-2" mass="0.136"
                    fullinertia="1.680e-4 1.340e-4 9.620e-5 4.0e-7 2.05e-8 -6.24e-8"/>
          <joint name="joint2" class="xm540" axis="0 -1 0" range="-1.5707963 1.5707963"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.065" size="0.022"/>

          <!-- upper_arm_revolute_part_link -->
          <body name="link3" pos="0 0 0.065">
            <inertial pos="-1.37e-2 -8.10e-5 9.52e-2" mass="0.321"
                      fullinertia="1.82e-3 1.88e-3 1.59e-4 7.54e-7 -3.73e-5 4.15e-6"/>
            <joint name="joint3" class="xm430" axis="0 0 1" range="-2.7396897 2.7396897"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.185" size="0.02"/>

            <!-- lower_arm_fixed_part_link (rotated tensor) -->
            <body name="link4" pos="0 0 0.185">
              <inertial pos="-9.39e-3 6.40e-5 8.04e-2" mass="0.222"
                        fullinertia="4.890e-4 5.030e-4 1.140e-4 -8.29e-8 -3.90e-6 -2.82e-6"/>
              <joint name="joint4" class="xm430" axis="0 -1 0" range="-2.7918450 0"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.121" size="0.019"/>

              <!-- lower_arm_revolute_part_link -->
              <body name="link5" pos="0 0 0.121">
                <inertial pos="-8.40e-5 4.62e-4 6.37e-2" mass="0.207"
                          fullinertia="2.90e-4 2.57e-4 8.75e-5 1.00e-7 -4.77e-7 -1.69e-5"/>
                <joint name="joint5" class="xm430" axis="0 0 1" range="-2.7396897 2.7396897"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.129" size="0.018"/>

                <!-- wrist_link (rotated tensor) -->
                <body name="link6" pos="0 0 0.129">
                  <inertial pos="6.10e-3 8.26e-4 -3.55e-3" mass="0.140"
                            fullinertia="4.010e-5 7.350e-5 6.130e-5 -6.39e-7 -2.91e-6 4.90e-7"/>
                  <joint name="joint6" class="xm430" axis="0 -1 0" range="-1.5707963 1.5707963"/>
                  <geom class="visual" type="box" pos="0 0 0" size="0.017 0.024 0.017"/>

                  <!-- gripper_base_link: kept as the tool flange body (J7 frame = flange) -->
                  <body name="flange" pos="0 0 0.019">
                    <inertial pos="1.08e-4 -1.03e-3 2.08e-2" mass="0.121"
                              fullinertia="3.20e-5 4.14e-5 4.29e-5 -9.45e-8 2.61e-7 3.88e-7"/>
                    <joint name="joint7" class="xm430" axis="0 0 1" range="-2.9145635 2.9145635"/>
                    <geom class="visual" type="box" pos="0 0 0.015" size="0.017 0.023 0.015"/>
                    <!-- TCP: the impactor tip, 0.076 past the flange, 0.095 past the J6 centre.
                         It sits in the flange body, not in the impactor body: pin 4.1's MJCF parser
                         places a site of a nested fixed body relative to the last fixed body only
                         (a site at impactor z 0.020 came out at flange z 0.043 instead of 0.076). -->
                    <site name="tcp" pos="0 0 0.076" size="0.002" rgba="1 0 0 1"/>

                    <!-- impactor adapter flange: aluminium (2700 kg/m^3) disc, 40 mm diameter, 6 mm
                         thick, on the gripper base's face (flange z 0.030..0.036):
                         m = 2700 * pi * 0.02^2 * 0.006 = 0.02036 kg; ixx = m (3 r^2 + h^2) / 12,
                         izz = m r^2 / 2 -->
                    <body name="impactor_adapter" pos="0 0 0.033">
                      <inertial pos="0 0 0" mass="0.02036"
                                fullinertia="2.0968e-6 2.0968e-6 4.0715e-6 0 0 0"/>
                      <geom class="visual" type="cylinder" size="0.02 0.003" rgba="0.7 0.7 0.75 1"/>

                      <!-- impactor: steel (7850 kg/m^3) hexagonal prism, circumradius R = 3 mm, length
                           L = 40 mm (flange z 0.036..0.076): area 1.5 sqrt(3) R^2 = 2.338e-5 m^2,
                           m = 7.342e-3 kg; izz = (5/12) m R^2, ixx = iyy = m (5 R^2 / 24 + L^2 / 12).
                           Collision: the convex hexagonal mesh above, so the tip face is the article's
                           hexagon. -->
                      <body name="impactor" pos="0 0 0.023">
                        <inertial pos="0 0 0" mass="7.342e-3"
                                  fullinertia="9.9272e-7 9.9272e-7 2.7533e-8 0 0 0"/>
                        <geom name="impactor_prism" type="mesh" mesh="hex_prism" contype="1"
                              conaffinity="1" condim="3" density="0" rgba="0.55 0.55 0.6 1"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- joint speed limits, rad/s, J1..J7 (MuJoCo has no velocity limit; crane_hil.model.robot reads
       this): the servo's no-load speed at 12 V, XM430-W350 46 rpm = 4.8171 rad/s (also the URDF's
       4.81710873), XM540-W270 (J2) 30 rpm = 3.1416 rad/s (dynamixel-x-series.md §1.1). -->
  <custom>
    <numeric name="velocity_limit" data="4.8171087 3.1415927 4.8171087 4.8171087 4.8171087 4.8171087 4.8171087"/>
  </custom>

  <!-- joint torque motors, N m at the joint (gear 1); ctrlrange per class (see the defaults) -->
  <actuator>
    <motor name="joint1" joint="joint1" class="xm430"/>
    <motor name="joint2" joint="joint2" class="xm540"/>
    <motor name="joint3" joint="joint3" class="xm430"/>
    <motor name="joint4" joint="joint4" class="xm430"/>
    <motor name="joint5" joint="joint5" class="xm430"/>
    <motor name="joint6" joint="joint6" class="xm430"/>
    <motor name="joint7" joint="joint7" class="xm430"/>
  </actuator>
</mujoco>

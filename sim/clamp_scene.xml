<!--
  The article's clamping set-up (Section III, Fig. 5; docs/method.md): the CRANE-X7 with its impactor, and
  on the workbench a six-axis force sensor (WEF-6A200-4-RCD-like) carrying a urethane dummy whose top
  surface is centred at the contact point (0.32043, 0, 0.070) m, on the sensor's axis.

  The dummy's tissue is a spring-damper on a slide joint along z (facts/safety-anchors.md §6.2: joint
  stiffness is in N/m; solref is not). The numbers written here are the defaults;
  crane_hil.sim.plant.MujocoClampPlant sets the stiffness, the damping and the spring pre-load
  (springref, so that the top rests at z = 0.070 under the dummy's weight) on the compiled model.

  Stack (z up, base frame = the workbench top = the underside of the robot's mounting plate):
    0 .. 0.040  force sensor with its two adapter plates (fixed to the world); its measuring frame,
                site "ft_sensor", is at the centre of its top plate, z = 0.040, axes = base axes
    0.040 .. 0.070  dummy block 50 x 50 x 30 mm, polyurethane elastomer (about 1200 kg/m^3):
                0.09 kg, taken whole as the moving mass (an upper bound: a block compressed from the
                top moves about a third of its mass; the dummy's mass only matters for the impact
                transient and the damper's damping ratio)
-->
<mujoco model="crane_x7_clamp">
  <include file="crane_x7.xml"/>

  <worldbody>
    <geom name="workbench" type="plane" size="0.4 0.4 0.01" pos="0.15 0 0" contype="0"
          conaffinity="0" rgba="0.45 0.42 0.38 1"/>

    <body name="ft_sensor" pos="0.32043 0 0">
      <geom name="ft_sensor_body" type="cylinder" pos="0 0 0.020" size="0.040 0.020" contype="0"
            conaffinity="0" rgba="0.25 0.25 0.3 1"/>
      <site name="ft_sensor" pos="0 0 0.040" size="0.004"/>

      <!-- dummy: body frame = its bottom face, on the sensor's top plate at rest (slide q = 0) -->
      <body name="dummy" pos="0 0 0.040">
        <inertial pos="0 0 0.015" mass="0.09" diaginertia="2.55e-5 2.55e-5 3.75e-5"/>
        <!-- stiffness 700 N/m = 0.7 N/mm (docs/method.md); damping for zeta = 0.5 with the 0.09 kg block,
             c = 2 * 0.5 * sqrt(700 * 0.09) = 7.94 N s/m; springref = m g / k; range: 25 mm of
             compression (of 30), 5 mm of rebound -->
        <joint name="dummy_slide" type="slide" axis="0 0 1" stiffness="700" damping="7.94"
               springref="1.2613e-3" range="-0.025 0.005"/>
        <geom name="dummy_block" type="box" pos="0 0 0.015" size="0.025 0.025 0.015"
              contype="1" conaffinity="1" rgba="0.95 0.75 0.55 1"/>
        <site name="dummy_base" pos="0 0 0" size="0.003"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- impactor on dummy: one explicit pair (the dynamic impactor-dummy contact is excluded so the
         pair's parameters are the only ones). Stiff: timeconst 2 ms (= 2 x the 1 ms step, the
         fastest MuJoCo allows without refsafe clamping), critical damping, and impedance
         0.99..0.999 over 0.5 mm, so the contact's static compliance is ~1e-7 m/N against the
         spring's 1.4e-3 m/N (0.7 N/mm) or 1.3e-5 m/N (75 N/mm); tests check the penetration.
         Friction 0.6: steel on polyurethane. -->
    <exclude body1="impactor" body2="dummy"/>
    <pair name="impactor_dummy" geom1="impactor_prism" geom2="dummy_block" condim="3"
          friction="0.6 0.6" solref="0.002 1" solimp="0.99 0.999 0.0005 0.5 2"/>
  </contact>

  <sensor>
    <!-- what the sensor carries: the interaction force/torque between the dummy and its support,
         read at the dummy's base; crane_hil.sim.plant turns it into the sensor's reading -->
    <force name="dummy_support_force" site="dummy_base"/>
    <torque name="dummy_support_torque" site="dummy_base"/>
    <!-- the impactor's net contact force on the dummy, base frame (MuJoCo sums the pair's contacts
         in C; crane_hil.sim.plant checks it against mj_contactForce in its tests) -->
    <contact name="impactor_on_dummy" geom1="impactor_prism" geom2="dummy_block" num="1"
             data="force" reduce="netforce"/>
  </sensor>
</mujoco>

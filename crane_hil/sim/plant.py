"""The MuJoCo plant of the clamping experiment: arm + impactor + dummy on a six-axis force sensor.

The scene is ``sim/clamp_scene.xml`` (which includes ``sim/crane_x7.xml``). The dummy's tissue is
a linear spring-damper on a slide joint along z; this module sets its stiffness, damping and
pre-load on the compiled model (``jnt_stiffness``, ``dof_damping``, ``qpos_spring``), so one scene
file serves 0.7 N/mm (the article's dummy, docs/method.md) and 75 N/mm (ISO/TS 15066 hand) alike.

Forces refer to the last physics step: MuJoCo computes contact and sensor forces from the state at
the start of a step, then integrates; ``contact_impulse`` sums exactly those forces times the step.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from crane_hil.errors import ConfigError, SimulationDivergedError
from crane_hil.resources import data_file
from crane_hil.sim.interface import Plant
from crane_hil.vectors import clip, cross3

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
#: damping ratio of the dummy's damper with the dummy's own moving mass, when no damping is given:
#: urethane is lossy (ζ well below 1 but far from undamped); 0.5 keeps the free dummy from ringing
#: after the impactor leaves it, at the cost of a damper force at impact (2 N at 250 mm/s for
#: 0.7 N/mm)
DEFAULT_DUMMY_DAMPING_RATIO = 0.5
#: the dummy's top surface at rest (the contact point's z, docs/method.md), m
DUMMY_TOP_Z = 0.070
#: dummy block height (sim/clamp_scene.xml), m
DUMMY_HEIGHT = 0.030
#: bound on (k dt^2 + 2 c dt) / m for the dummy (explicit damping is stable below 4)
STABILITY_LIMIT = 3.0
#: the warnings with which MuJoCo resets the simulation (mj_resetData: time back to 0)
_RESET_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)


class MujocoClampPlant(Plant):
    """The article's clamping set-up simulated by MuJoCo (implements :class:`Plant`).

    dummy_stiffness: the dummy's spring, N/m (700 = 0.7 N/mm, docs/method.md; 75000 = ISO/TS 15066 hand).
    dummy_damping: its damper, N*s/m; None (or "auto", as config files write it) = damping ratio
        0.5 with the dummy's moving mass,
        c = 2 * 0.5 * sqrt(k * m) (7.94 N*s/m at 700 N/m, 82 N*s/m at 75000 N/m).
    timestep: physics step, s, in (0, 0.001] (the contact's 2 ms time constant needs <= 1 ms);
        stiffness and damping must also satisfy (k dt^2 + 2 c dt) / m <= 3 (explicit damping;
        75 N/mm with the default damping gives 2.66 at 1 ms), else ConfigError.
    seed: accepted so every plant factory has the same signature; this plant is deterministic
        (no noise, no randomised parameters) and does not use it.
    scene: MJCF scene path; default the packaged ``sim/clamp_scene.xml``.

    Attributes for tests and emulators: ``model``/``data`` (MuJoCo), ``arm_qpos_adr`` and
    ``arm_dof_adr`` (index arrays (7,) into qpos / qvel), ``dummy_qpos_adr``, ``dummy_dof_adr``.
    """

    def __init__(
        self,
        dummy_stiffness: float = 700.0,
        dummy_damping: float | str | None = None,
        timestep: float = 0.001,
        seed: int | None = None,
        scene: str | Path | None = None,
    ) -> None:
        super().__init__()
        if not (np.isfinite(dummy_stiffness) and dummy_stiffness > 0.0):
            raise ConfigError(f"dummy_stiffness must be > 0 N/m, got {dummy_stiffness}")
        if isinstance(dummy_damping, str) and dummy_damping == "auto":  # the [plant] TOML value
            dummy_damping = None
        if dummy_damping is not None and not (
            isinstance(dummy_damping, int | float)
            and np.isfinite(dummy_damping)
            and dummy_damping >= 0
        ):
            raise ConfigError(
                f"dummy_damping must be >= 0 N*s/m, None or 'auto', got {dummy_damping!r}"
            )
        if not (np.isfinite(timestep) and 0.0 < timestep <= 0.001):
            raise ConfigError(f"timestep must be in (0, 0.001] s, got {timestep}")
        self.seed = seed
        path = Path(scene) if scene is not None else data_file("sim", "clamp_scene.xml")
        self.model = mujoco.MjModel.from_xml_path(str(path))
        self.data = mujoco.MjData(self.model)
        model = self.model
        model.opt.timestep = timestep
        self._opt = model.opt  # the options struct of this model (read per advance: its timestep)

        joints = [model.joint(name) for name in ARM_JOINTS]
        self.arm_qpos_adr = np.array([int(j.qposadr[0]) for j in joints])
        self.arm_dof_adr = np.array([int(j.dofadr[0]) for j in joints])
        actuators = {model.joint(int(model.actuator_trnid[a, 0])).name: a for a in range(model.nu)}
        self._arm_actuators = np.array([actuators[name] for name in ARM_JOINTS])
        self._ctrl_low = model.actuator_ctrlrange[self._arm_actuators, 0].copy()
        self._ctrl_high = model.actuator_ctrlrange[self._arm_actuators, 1].copy()

        slide = model.joint("dummy_slide")
        self._dummy_joint = int(slide.id)
        self.dummy_qpos_adr = int(slide.qposadr[0])
        self.dummy_dof_adr = int(slide.dofadr[0])
        dummy_body = model.body("dummy")
        self.dummy_mass = float(model.body_subtreemass[dummy_body.id])
        gravity = float(-model.opt.gravity[2])
        self.dummy_stiffness = float(dummy_stiffness)
        if dummy_damping is None:
            dummy_damping = (
                2.0 * DEFAULT_DUMMY_DAMPING_RATIO * np.sqrt(dummy_stiffness * self.dummy_mass)
            )
        self.dummy_damping = float(dummy_damping)
        # the scene integrates damping explicitly (see sim/crane_x7.xml): the free dummy is stable
        # while (omega dt)^2 + 2 c dt / m < 4; keep a 25 % margin
        stability = (
            self.dummy_stiffness * timestep**2 + 2.0 * self.dummy_damping * timestep
        ) / self.dummy_mass
        if stability > STABILITY_LIMIT:
            raise ConfigError(
                f"dummy stiffness {self.dummy_stiffness:g} N/m with damping {self.dummy_damping:g}"
                f" N*s/m is unstable at timestep {timestep:g} s for the {self.dummy_mass:g} kg"
                " dummy"
                f" ((k dt^2 + 2 c dt) / m = {stability:.3g} > {STABILITY_LIMIT}); use a smaller"
                " timestep, less stiffness or less damping"
            )
        model.jnt_stiffness[self._dummy_joint] = self.dummy_stiffness
        model.dof_damping[self.dummy_dof_adr] = self.dummy_damping
        # pre-load: the spring's rest length sits m g / k above q = 0, so q = 0 (top at 70 mm) is
        # the equilibrium under the dummy's own weight
        model.qpos_spring[self.dummy_qpos_adr] = self.dummy_mass * gravity / self.dummy_stiffness

        self._impactor_geom = int(model.geom("impactor_prism").id)
        self._dummy_geom = int(model.geom("dummy_block").id)
        self._dummy_top_offset = DUMMY_HEIGHT  # dummy body frame = its bottom face
        self._dummy_body = int(dummy_body.id)
        self._sensor_site = int(model.site("ft_sensor").id)
        self._support_site = int(model.site("dummy_base").id)
        force = model.sensor("dummy_support_force")
        torque = model.sensor("dummy_support_torque")
        self._force_adr = slice(int(force.adr[0]), int(force.adr[0]) + 3)
        self._torque_adr = slice(int(torque.adr[0]), int(torque.adr[0]) + 3)
        contact = model.sensor("impactor_on_dummy")
        self._contact_adr = slice(int(contact.adr[0]), int(contact.adr[0]) + 3)

        # views into MjData (its buffers stay where mj_makeData put them), so the per-step and
        # per-tick code indexes nothing; the arm's entries as slices when they are contiguous
        data = self.data
        self._arm_qpos = _as_slice(self.arm_qpos_adr)
        self._arm_dof = _as_slice(self.arm_dof_adr)
        self._arm_ctrl = _as_slice(self._arm_actuators)
        self._ctrl_view = data.ctrl[self._arm_ctrl] if isinstance(self._arm_ctrl, slice) else None
        contiguous = isinstance(self._arm_qpos, slice) and isinstance(self._arm_dof, slice)
        self._joint_views = (data.qpos[self._arm_qpos], data.qvel[self._arm_dof]) if contiguous else None
        self._contact_view = data.sensordata[self._contact_adr]
        self._force_view = data.sensordata[self._force_adr]
        self._torque_view = data.sensordata[self._torque_adr]
        self._support_xpos = data.site_xpos[self._support_site]
        self._sensor_xpos = data.site_xpos[self._sensor_site]
        self._sensor_rotation_t = data.site_xmat[self._sensor_site].reshape(3, 3).T
        self._contact_buffer = np.zeros(6)
        # the last step's contact force and the impulse as Python floats: per step, three float
        # products and sums (the same IEEE operations as on arrays, without their call cost)
        self._contact_force = [0.0, 0.0, 0.0]
        self._impulse = [0.0, 0.0, 0.0]
        self._next_law = 0.0
        # MuJoCo's warning counters (views into MjData): mj_resetData, also self.reset, zeroes them
        self._warning_views = {kind: data.warning[int(kind)] for kind in _RESET_WARNINGS}
        self.reset(np.zeros(7))
        # a sensor welded to the world with the world's axes: R^T v is v itself (finite v; the
        # counts it becomes are the same, signed zeros aside), so sensor_wrench skips the products
        self._sensor_in_world_axes = bool(
            model.body_weldid[model.site_bodyid[self._sensor_site]] == 0
            and np.array_equal(data.site_xmat[self._sensor_site], np.eye(3).ravel())
        )
        if abs(self.dummy_top_z() - DUMMY_TOP_Z) > 1e-9:
            raise ConfigError(
                f"{path}: the dummy's top rests at z = {self.dummy_top_z():.6f} m; the clamping"
                f" experiment needs {DUMMY_TOP_Z} m (docs/method.md)"
            )

    # --- Plant interface ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self, q0: np.ndarray) -> None:
        """Arm at rest at q0 (rad, (7,)), dummy at rest at its equilibrium, time 0, impulse 0."""
        q0 = _joint_vector(q0, "q0")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.arm_qpos_adr] = q0
        self.data.qpos[self.dummy_qpos_adr] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._next_law = 0.0
        self._impulse = [0.0, 0.0, 0.0]
        self._contact_force = self._contact_view.tolist()

    def set_torque_law(self, law, period: float = 0.001) -> None:
        super().set_torque_law(law, period)
        self._next_law = self.time

    def apply_joint_torques(self, tau: np.ndarray) -> None:
        """Motor torques, N*m, (7,), clamped to each motor's range (Kt x current limit), held."""
        self.apply_checked_torques(_joint_vector(tau, "tau"))

    def apply_checked_torques(self, tau: np.ndarray) -> None:
        # np.clip's ufunc without its wrapper's cost; in place in MjData's ctrl
        ctrl = self._ctrl_view
        if ctrl is not None:  # (numpy's ufuncs handle a tau that overlaps ctrl)
            clip(tau, self._ctrl_low, self._ctrl_high, out=ctrl)
            return
        self.data.ctrl[self._arm_ctrl] = clip(tau, self._ctrl_low, self._ctrl_high)

    def advance_to(self, t: float) -> None:
        """Step until ``time >= t - 1e-12``; the impulse is updated every step."""
        data = self.data
        # MjData's time read once a step (a property of the binding, not a plain attribute)
        time = data.time
        if time >= t - 1e-12:  # already there (the sensor's read right after the bus's)
            return
        model = self.model
        dt = self._opt.timestep
        contact = self._contact_view
        i0, i1, i2 = self._impulse
        force = self._contact_force
        law = self.torque_law
        step = mujoco.mj_step
        try:
            while time < t - 1e-12:
                if law is not None and time >= self._next_law - 1e-12:
                    self.apply_joint_torques(law(self.joint_positions(), self.joint_velocities()))
                    self._next_law = time + self.torque_law_period
                step(model, data)
                before, time = time, data.time
                # MuJoCo resets a diverged state (time back to 0, then one step): the time stops
                # advancing, by the next step at the latest. Checked here, not by its warning
                # counters after the loop: this runs every tick, a float comparison is free
                if not time > before:
                    raise self._diverged(before)
                force = contact.tolist()
                i0 += force[0] * dt
                i1 += force[1] * dt
                i2 += force[2] * dt
        finally:  # the steps taken count, also when a torque law raised
            self._impulse = [i0, i1, i2]
            self._contact_force = force

    def _diverged(self, at: float) -> SimulationDivergedError:
        """The error for a state MuJoCo found non-finite or huge and reset (see mj_checkAcc)."""
        found = [
            f"{mujoco.mjtWarning(kind).name.removeprefix('mjWARN_BAD')} at DOF "
            f"{self._warning_views[kind].lastinfo}"
            for kind in _RESET_WARNINGS
            if self._warning_views[kind].number
        ]
        what = ", ".join(found) if found else "the time stopped advancing"
        return SimulationDivergedError(
            f"the simulation diverged near t = {at:.4f} s (MuJoCo found a NaN, Inf or huge value: "
            f"{what}, and reset its state): the plant's parameters (dummy stiffness "
            f"{self.dummy_stiffness:g} N/m, damping {self.dummy_damping:g} N*s/m, timestep "
            f"{self.timestep:g} s) or the torques applied make it unstable"
        )

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._arm_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._arm_dof].copy()

    def read_joints(self, q_out: np.ndarray, dq_out: np.ndarray) -> None:
        views = self._joint_views
        if views is not None:
            q_out[:], dq_out[:] = views
            return
        data = self.data
        q_out[:] = data.qpos[self._arm_qpos]
        dq_out[:] = data.qvel[self._arm_dof]

    def contact_force(self) -> np.ndarray:
        """Force of the impactor on the dummy during the last step, N, (3,), base frame
        (pressing down: negative z)."""
        return np.array(self._contact_force)

    def contact_impulse(self) -> np.ndarray:
        """Sum of ``contact_force`` x timestep over every step since reset, N*s, (3,)."""
        return np.array(self._impulse)

    def sensor_wrench(self) -> np.ndarray:
        """The six-axis sensor's reading, (6,) = (F [N], M [N*m]) in its frame (z up, origin at the
        centre of its top plate): the force and moment the dummy exerts on the sensor, i.e. spring +
        damper (+ the end-stop if the dummy bottoms out) + the dummy's weight. At rest the reading
        is F = (0, 0, -m_dummy g) (the driver's tare removes it); pressing the dummy down makes F_z
        more negative by k x compression, the same sign as :meth:`contact_force`."""
        # MuJoCo's force/torque sensors give what the support exerts on the dummy (in the
        # dummy_base site frame, aligned with the sensor frame); the sensor feels the opposite.
        force_on_sensor = -self._force_view
        lever = self._support_xpos - self._sensor_xpos
        moment = cross3(lever, force_on_sensor)
        moment -= self._torque_view  # (-torque) + lever x force, bit for bit
        if self._sensor_in_world_axes:
            return np.concatenate((force_on_sensor, moment))
        rotation_t = self._sensor_rotation_t
        out = np.empty(6)
        out[:3] = rotation_t @ force_on_sensor
        out[3:] = rotation_t @ moment
        return out

    def sensor_wrench_values(self) -> list[float]:
        """:meth:`sensor_wrench` as six Python floats, the same numbers: the per-tick read of the
        simulated sensor, on floats where the sensor has the world's axes (a cross product and a
        few differences of three-vectors cost less than the array operations)."""
        if not self._sensor_in_world_axes:
            return self.sensor_wrench().tolist()
        f0, f1, f2 = self._force_view.tolist()
        f0, f1, f2 = -f0, -f1, -f2  # force_on_sensor
        s0, s1, s2 = self._support_xpos.tolist()
        p0, p1, p2 = self._sensor_xpos.tolist()
        l0, l1, l2 = s0 - p0, s1 - p1, s2 - p2  # lever
        t0, t1, t2 = self._torque_view.tolist()
        # lever x force_on_sensor - torque: cross3's products, then the same subtraction
        return [
            f0,
            f1,
            f2,
            (l1 * f2 - l2 * f1) - t0,
            (l2 * f0 - l0 * f2) - t1,
            (l0 * f1 - l1 * f0) - t2,
        ]

    # --- extras for tests and tools ------------------------------------------------------------

    def dummy_compression(self) -> float:
        """How far the dummy's top is below its rest height, m (positive when pressed)."""
        return float(-self.data.qpos[self.dummy_qpos_adr])

    def dummy_top_z(self) -> float:
        """Height of the dummy's top surface in the base frame, m."""
        return float(self.data.xpos[self._dummy_body][2] + self._dummy_top_offset)

    def tcp_position(self) -> np.ndarray:
        """The impactor tip (site ``tcp``), base frame, m, (3,)."""
        return self.data.site("tcp").xpos.copy()

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that are non-zero, by warning name."""
        counts = {}
        for kind in range(int(mujoco.mjtWarning.mjNWARNING)):
            number = int(self.data.warning[kind].number)
            if number:
                counts[mujoco.mjtWarning(kind).name] = number
        return counts

    def contact_force_from_contacts(self) -> np.ndarray:
        """The impactor's force on the dummy summed over the pair's contacts with mj_contactForce,
        N, (3,), base frame: the reference for the scene's ``impactor_on_dummy`` sensor, which
        :meth:`contact_force` reads (the same number, computed in C: about 10 us less per step)."""
        data = self.data
        total = np.zeros(3)
        if data.ncon == 0:
            return total
        contacts = data.contact
        geoms = contacts.geom
        pair = {self._impactor_geom, self._dummy_geom}
        active = contacts.efc_address >= 0
        frames = contacts.frame
        for i in range(data.ncon):
            if not active[i] or {int(geoms[i, 0]), int(geoms[i, 1])} != pair:
                continue
            mujoco.mj_contactForce(self.model, data, i, self._contact_buffer)
            # contact-frame force (normal, tangent1, tangent2) of geom1 on geom2; the frame's rows
            # are its axes in world coordinates
            force = self._contact_buffer[:3] @ frames[i].reshape(3, 3)
            if geoms[i, 0] == self._impactor_geom:
                total += force
            else:
                total -= force
        return total


def _as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """The indices as a slice when they are consecutive (indexing by it gives a view)."""
    first = int(indices[0])
    if np.array_equal(indices, np.arange(first, first + len(indices))):
        return slice(first, first + len(indices))
    return indices


def _joint_vector(value: np.ndarray, name: str) -> np.ndarray:
    vector = np.asarray(value, dtype=float)
    if vector.shape != (7,):
        raise ValueError(f"{name} must have shape (7,), got {vector.shape}")
    if not np.isfinite(vector).all():
        raise ValueError(f"{name} must be finite, got {vector}")
    return vector

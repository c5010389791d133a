"""The controller's rigid-body model of the CRANE-X7 (Pinocchio), built from ``sim/crane_x7.xml``.

The same MJCF is the MuJoCo plant, so with ``mass_scale=1`` the model equals the plant: M (armature
included), g, J and C agree with MuJoCo to round-off (tests/test_model_dynamics.py). Numbers that
Pinocchio's MJCF parser does not carry (motor torque range, speed limits, gravity) are read from the
MJCF through MuJoCo's compiler, so there is still only one source.

Everything is in the base frame (the underside of the mounting plate, z up); the TCP is the MJCF
site ``tcp`` (the impactor tip), a Pinocchio frame on joint 7.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from crane_hil.errors import ConfigError
from crane_hil.model.postures import start_posture_rad
from crane_hil.model.terms import RobotTerms
from crane_hil.resources import data_file

N_JOINTS = 7
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, N_JOINTS + 1))
TCP_SITE = "tcp"
#: the article's start posture (docs/method.md), rad (defined in model/postures.py)
START_POSTURE = start_posture_rad()


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class OperationalMassZ:
    """The TCP's operational-space mass along base z, kg, two ways.

    point_mass: 1 / (J M^-1 J^T)[2, 2], the mass a force along z meets when the TCP is otherwise
        free (the effective mass of a point contact along z).
    task_mass: (J M^-1 J^T)^-1 [2, 2], the z-z entry of the 6x6 operational-space inertia
        (ΣM̂ without regularisation [20]), the mass along z with the other five task coordinates
        held.
    """

    point_mass: float
    task_mass: float


class RobotModel:
    """Pinocchio model of the arm plus the limits the rest of crane-hil needs. Build it with
    :meth:`from_mjcf`."""

    def __init__(
        self,
        model: pin.Model,
        *,
        mjcf_path: Path,
        body_masses: dict[str, float],
        moving_bodies: tuple[str, ...],
        velocity_limit: np.ndarray,
        effort_limit: np.ndarray,
        mass_scale: float,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.mjcf_path = mjcf_path
        self.mass_scale = mass_scale
        self.tcp_frame_id = model.getFrameId(TCP_SITE)
        self._body_masses = dict(body_masses)
        self._moving_bodies = moving_bodies
        self.q_lower = _readonly(model.lowerPositionLimit)
        self.q_upper = _readonly(model.upperPositionLimit)
        self.velocity_limit = _readonly(velocity_limit)
        self.effort_limit = _readonly(effort_limit)
        self._full_mass = _fills_whole_mass(model, self.data)
        self._take_views()

    def _take_views(self) -> None:
        """numpy views of data.M and data.g, taken once: Pinocchio writes M and g in place, and
        each attribute access builds a new view (0.2 us). They belong to this ``data``: a copy
        of the model takes its own (:meth:`__setstate__`)."""
        self._mass_view = self.data.M
        self._gravity_view = self.data.g

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["_mass_view"], state["_gravity_view"]  # a copy would be a snapshot of M and g
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._take_views()

    @classmethod
    def from_mjcf(cls, path: str | Path | None = None, mass_scale: float = 1.0) -> RobotModel:
        """Load the arm from its MJCF (default: the packaged ``sim/crane_x7.xml``).

        mass_scale: modelling-error factor for robustness studies; every link mass and link
            inertia tensor of this (the controller's) model is multiplied by it (1.1 = a 10 % heavy
            model). The armature (a motor property) and the plant are not touched. 1.0 = exact.
        """
        path = Path(path) if path is not None else data_file("sim", "crane_x7.xml")
        if not (np.isfinite(mass_scale) and mass_scale > 0.0):
            raise ConfigError(f"mass_scale must be a positive number (1.0 = exact), got {mass_scale}")
        model = pin.buildModelFromMJCF(str(path))
        names = tuple(model.names[1:])
        if names != JOINT_NAMES:
            raise ConfigError(f"{path}: expected joints {', '.join(JOINT_NAMES)}, found {names}")
        if not model.existFrame(TCP_SITE):
            raise ConfigError(f"{path}: no site named {TCP_SITE!r} (the impactor tip)")

        mj = mujoco.MjModel.from_xml_path(str(path))
        model.gravity = pin.Motion(np.asarray(mj.opt.gravity, dtype=float), np.zeros(3))
        effort = np.full(N_JOINTS, np.inf)
        for actuator in range(mj.nu):
            joint = mj.joint(int(mj.actuator_trnid[actuator, 0])).name
            if joint in JOINT_NAMES and mj.actuator_ctrllimited[actuator]:
                lo, hi = mj.actuator_ctrlrange[actuator]
                effort[JOINT_NAMES.index(joint)] = min(-lo, hi) * mj.actuator_gear[actuator, 0]
        velocity = np.full(N_JOINTS, np.inf)
        if any(mj.numeric(i).name == "velocity_limit" for i in range(mj.nnumeric)):
            velocity = np.array(mj.numeric("velocity_limit").data, dtype=float)
        model.effortLimit = effort
        model.velocityLimit = velocity

        joint1_body = mj.body(mj.joint("joint1").bodyid[0]).id
        body_masses, moving = {}, []
        for body in range(1, mj.nbody):
            name = mj.body(body).name
            body_masses[name] = float(mj.body_mass[body]) * mass_scale
            if _is_descendant(mj, body, joint1_body):
                moving.append(name)

        if mass_scale != 1.0:
            for i in range(model.njoints):
                inertia = model.inertias[i]
                model.inertias[i] = pin.Inertia(
                    inertia.mass * mass_scale, inertia.lever, inertia.inertia * mass_scale
                )
        return cls(
            model,
            mjcf_path=path,
            body_masses=body_masses,
            moving_bodies=tuple(moving),
            velocity_limit=velocity,
            effort_limit=effort,
            mass_scale=mass_scale,
        )

    # --- per-tick terms ---------------------------------------------------------------------------

    def terms(self, q: np.ndarray, dq: np.ndarray) -> RobotTerms:
        """All model terms at (q rad (7,), dq rad/s (7,)) in one pass (see :class:`RobotTerms`).

        One computeAllTerms (kinematics, joint Jacobians, M, nle, g) plus one Coriolis-matrix
        pass; about 10 us per call here (the Pinocchio part is about 6 us).
        """
        model, data = self.model, self.data
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        pin.computeAllTerms(model, data, q, dq)
        # getFrameJacobian, computeCoriolisMatrix and SE3.homogeneous return fresh arrays: made
        # read-only, not copied (the TCP's position and rotation are views into its 4x4 pose:
        # one array where SE3.translation and .rotation each cost a conversion and a copy); M
        # and g are views into ``data``, so those are copied (from the views kept)
        jacobian = pin.getFrameJacobian(model, data, self.tcp_frame_id, _LOCAL_WORLD_ALIGNED)
        jacobian.setflags(write=False)
        pose = pin.updateFramePlacement(model, data, self.tcp_frame_id).homogeneous
        pose.setflags(write=False)
        mass = self._mass_view.copy() if self._full_mass else _symmetric_from_upper(self._mass_view)
        mass.setflags(write=False)
        coriolis = pin.computeCoriolisMatrix(model, data, q, dq)
        coriolis.setflags(write=False)
        gravity = self._gravity_view.copy()
        gravity.setflags(write=False)
        return RobotTerms(pose[:3, 3], pose[:3, :3], jacobian, mass, coriolis, gravity)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose at q (rad, (7,)): (position m (3,), rotation (3, 3)), base frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        tcp = self.data.oMf[self.tcp_frame_id]
        return tcp.translation.copy(), tcp.rotation.copy()

    def frame_poses(
        self, q: np.ndarray, names: tuple[str, ...]
    ) -> list[tuple[tuple[float, float, float], tuple[float, float, float, float]]]:
        """Base-frame poses of the model frames ``names`` at q (rad, (7,)): per frame its position
        (x, y, z) m and orientation as a unit quaternion (x, y, z, w). Uses this model's own
        Pinocchio data: a thread that calls it needs its own RobotModel."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        poses = []
        for name in names:
            placement = self.data.oMf[self.model.getFrameId(name)]
            x, y, z = (float(v) for v in placement.translation)
            qx, qy, qz, qw = (float(v) for v in pin.Quaternion(placement.rotation).coeffs())
            poses.append(((x, y, z), (qx, qy, qz, qw)))
        return poses

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric TCP Jacobian at q, (6, 7): rows 0-2 linear, 3-5 angular, base frame."""
        return pin.computeFrameJacobian(
            self.model,
            self.data,
            np.asarray(q, dtype=float),
            self.tcp_frame_id,
            pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
        ).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q), (7, 7), armature included."""
        mass = _symmetric_from_upper(pin.crba(self.model, self.data, np.asarray(q, dtype=float)))
        mass.setflags(write=True)
        return mass

    def operational_mass_z(self, q: np.ndarray) -> OperationalMassZ:
        """The TCP's operational-space mass along base z at q (see :class:`OperationalMassZ`)."""
        jacobian = self.jacobian(q)
        inverse_mass = jacobian @ np.linalg.solve(self.mass_matrix(q), jacobian.T)
        return OperationalMassZ(
            point_mass=float(1.0 / inverse_mass[2, 2]),
            task_mass=float(np.linalg.inv(inverse_mass)[2, 2]),
        )

    # --- masses ---------------------------------------------------------------------------------

    def link_masses(self) -> dict[str, float]:
        """Mass of every MJCF body, kg (the fixed base included), times ``mass_scale``."""
        return dict(self._body_masses)

    @property
    def total_moving_mass(self) -> float:
        """Mass of everything J1 moves (link1 onward, impactor included), kg."""
        return float(sum(self._body_masses[name] for name in self._moving_bodies))


_LOCAL_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_UPPER = np.triu(np.ones((N_JOINTS, N_JOINTS), dtype=bool))


def _symmetric_from_upper(upper: np.ndarray) -> np.ndarray:
    """The symmetric M from its upper triangle (what Pinocchio 2 and 3 fill), a new array."""
    return np.where(_UPPER, upper, upper.T)  # one pass (half the cost of a copy and a fill)


def _fills_whole_mass(model: pin.Model, data: pin.Data) -> bool:
    """Whether this Pinocchio's computeAllTerms leaves the whole symmetric M in ``data.M`` (4.x
    does), so a tick copies it instead of mirroring the upper triangle; checked at a posture
    whose M has no zero below the diagonal, on a scratch Data."""
    scratch = model.createData()
    q = np.linspace(0.3, 0.9, model.nq)
    pin.computeAllTerms(model, scratch, q, np.zeros(model.nv))
    mass = scratch.M
    lower = np.tril_indices(model.nv, -1)
    return bool(np.all(mass[lower] != 0.0) and np.array_equal(mass, mass.T))


def _is_descendant(mj: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(mj.body_parentid[body])
    return False

"""The safety controller of Fig. 2: blocks A (controller), B (observer), C (reshaping) composed.

Patterns (article Section III-B) are a configuration of the same blocks, not three code paths
(``control.strategy`` names them, and the baselines, in :mod:`~crane_hil.control.strategies`):

    I    block A only: L_ref = ΣM̂·v_ref, x_rsp = x_cmd
    II   A + B: L̂_ext is fed into L_ref [18]
    III  A + B + C: x_cmd is reshaped by [16], [17]

The observer RUNS in every pattern (its L̂_ext and F̂_ext are in every ControlOutput, so Fig. 7-like
plots exist for pattern I too); it only feeds L_ref in II and III. Its input is
L̃[k] = L_ref[k−1] − ΣM̂·ẋ[k] [13]: the torque held over the last period delivered the momentum
increment of L_ref[k−1], so that is the reference the measured ẋ[k] can follow; using L_ref[k] would
bias L̃ by one tick's increment. This does not depend on whether L̂ is in L_ref, which is why
pattern I can log it.

One tick (:meth:`SafetyController.step`): ΣM̂ [20], [21] -> L̃ [13] -> observer [14], [15] ->
reshaping [16], [17] -> pose error [19] -> controller [18], [10]. No Pinocchio dynamics inside (the
terms come in). A modelling error ([model] mass_scale, η in [23]) belongs to the model that produces
the terms (``RobotModel.from_mjcf(mass_scale=...)``), not to this class.

Baselines (``residual-stop``, ``residual-reflex``, ``force-stop``) run pattern II with a
:class:`~crane_hil.control.strategies.ContactReaction` in front of block A: until it detects the
contact the command passes through; after, it is the hold (or retreat) command. Its activity is
reported as ``reshaping_active`` and its command change as ``offset`` (x_cmd − x_rsp), so the
recording, the summary and the supervisor's retreat bound read it as they read the reshaping.

Skipped ticks (``step(..., dt=)``, dt = the real interval since the previous tick). Every block
integrates over dt (v_ref, the observer's ZOH, the reshaping offset and filter), and the torque is
the momentum increment divided by dt. That torque was held for the whole interval that follows, so
a tick whose interval is longer than the previous one's delivered ΔL_ref[k−1]·dt[k]/dt[k−1], not
ΔL_ref[k−1]: the difference is kept as the offset between L_ref and the momentum the arm was
given, and L̃ is taken against that (otherwise the observer would read every skip as a contact).
The baselines' contact reaction (control/strategies.py) and the tangential hold integrate over dt too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from crane_hil.control.compensation import TangentialHold
from crane_hil.control.controller import MomentumController
from crane_hil.control.observer import MomentumObserver
from crane_hil.control.opspace import operational_space
from crane_hil.control.params import (
    PATTERNS,
    BaselineParams,
    ControlParams,
    ForceCapParams,
    NullspaceParams,
    ReshapingParams,
)
from crane_hil.control.pose import pose_error, rotation_of_vector
from crane_hil.control.reshaping import MotionReshaper, with_sensor_prediction
from crane_hil.control.smallops import all_true, any_true, constant, new_tuple
from crane_hil.control.strategies import ContactReaction, resolve_strategy
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms


class ControlOutput(NamedTuple):
    """Everything one tick computed; base frame; N*s for momenta, N for forces, m and rad for poses.

    tau (7,) N*m; x (3,) and rotation (3, 3): the measured TCP pose; x_cmd (3,), x_rsp (3,),
    rotation_rsp (3, 3): command and reshaped command; e (6,) = x_rsp − x [19]; dx (6,) = Jθ̇;
    L_ref (6,) [18]; L_tilde (6,) [13]; L_hat (6,) [15]; F_hat (6,) [14]; F_hat_filtered (6,) (the
    reshaping gate's input); L_adj (6,) [16] as applied; offset (6,) = x_cmd − x_rsp [17];
    reshaping_active: any axis reshaping; gate (6,) bool; v_ref (6,); det_inverse_mass: det ΣM̂_inv;
    regularised: [21] used its regularised branch; tau_nullspace (7,): the posture term inside tau;
    force_capped (6,) bool: axes over the force cap this tick.
    """

    tau: np.ndarray
    x: np.ndarray
    rotation: np.ndarray
    x_cmd: np.ndarray
    x_rsp: np.ndarray
    rotation_rsp: np.ndarray
    e: np.ndarray
    dx: np.ndarray
    L_ref: np.ndarray
    L_tilde: np.ndarray
    L_hat: np.ndarray
    F_hat: np.ndarray
    F_hat_filtered: np.ndarray
    L_adj: np.ndarray
    offset: np.ndarray
    reshaping_active: bool
    gate: np.ndarray
    v_ref: np.ndarray
    det_inverse_mass: float
    regularised: bool
    tau_nullspace: np.ndarray
    force_capped: np.ndarray


class SafetyController:
    """The composed controller at loop period ``dt`` (s). See the module docstring for one tick.

    The parameters are the control room's own types (:mod:`crane_hil.control.params`); the run
    configuration's [control], [reshaping], [nullspace], [safety] and [baseline] sections satisfy
    them (``crane_hil.runtime.experiment.safety_controller`` builds one from a whole configuration).
    ``safety`` None: no force cap; ``baseline`` is needed only by a baseline strategy.
    """

    def __init__(
        self,
        config: ControlParams,
        dt: float,
        reshaping: ReshapingParams,
        nullspace: NullspaceParams,
        safety: ForceCapParams | None = None,
        baseline: BaselineParams | None = None,
        torque_limits: np.ndarray | None = None,
    ) -> None:
        if config.pattern not in PATTERNS:
            raise ValueError(f"unknown pattern {config.pattern!r}; known: {', '.join(PATTERNS)}")
        self.strategy = resolve_strategy(config.strategy, config.pattern)
        if self.strategy.pattern != config.pattern:
            raise ValueError(
                f"strategy {self.strategy.name!r} runs pattern "
                f"{self.strategy.pattern!r}, not {config.pattern!r}"
            )
        if self.strategy.detector is not None and baseline is None:
            raise ValueError(f"strategy {self.strategy.name!r} needs its baseline parameters")
        self.pattern = config.pattern
        self.dt = float(dt)
        self._dt = constant(dt)  # the period as the ufuncs' scalar operand
        self.mu = float(config.mu)
        self._feed_observer = config.pattern in ("II", "III")
        self._reshape = config.pattern == "III"
        headroom = reshaping.compensation_headroom if reshaping.law == "budget" else 0.0
        self.controller = MomentumController(
            config.kp,
            config.kd,
            dt,
            config.momentum_derivative_filter_hz,
            nullspace.enabled,
            nullspace.damping,
            nullspace.stiffness,
            config.external_momentum,
            compensation_torque_limits=(
                headroom * np.asarray(torque_limits, dtype=float)
                if torque_limits is not None
                and headroom > 0.0
                and self._reshape
                and config.external_momentum == "joint-impulse"
                else None
            ),
        )
        # the budget law judges the impulse predict_s ahead: the observer extrapolates L̂
        self.predict_s = float(reshaping.predict_s) if reshaping.law == "budget" else 0.0
        self.observer = MomentumObserver(config.k1, config.k2, dt, config.observer, self.predict_s)
        self.tangential_hold = TangentialHold(dt, config.contact_compensation)
        self.reshaper = MotionReshaper(
            config.l_index,
            dt,
            reshaping.stop,
            reshaping.force_filter_hz,
            reshaping.hysteresis_n,
            reshaping.max_speed,
            reshaping.max_angular_speed,
            reshaping.law,
        )
        self._budget = reshaping.law == "budget"
        self._use_sensor_impulse = reshaping.law == "budget" and reshaping.impulse_source == "auto"
        # the reshaping's gate then filters, on its translational axes, the force the tangential
        # hold filters (the sensor's when one is read, else F̂), from the same reset: with the
        # same weight the hold takes that filtered force instead of filtering it again
        self._shared_force_filter = (
            self._reshape
            and self._use_sensor_impulse
            and self.reshaper.force_filter_weight == self.tangential_hold.filter_weight
        )
        # the force cap (not in the article) acts through the reshaping, so only in pattern III
        self.force_cap = float(safety.force_cap) if safety is not None and self.strategy.force_cap else 0.0
        self.force_cap_source = safety.force_cap_source if safety is not None else "auto"
        self._zeros6 = np.zeros(6)
        self._zeros6.setflags(write=False)
        self._closed = np.zeros(6, dtype=bool)
        self._closed.setflags(write=False)
        self._l_ref_prev = np.zeros(6)
        self._l_ref_before = self._l_ref_prev  # L_ref[k−2]
        self._dt_prev = self.dt
        self._delivered_offset = np.zeros(6)  # delivered momentum − L_ref, from skipped ticks
        self._corrected = False  # _delivered_offset or _undelivered has become non-zero
        self.reaction: ContactReaction | None = None
        if self.strategy.detector is not None and baseline is not None:
            self.reaction = ContactReaction(
                self.strategy,
                dt,
                baseline.residual_gain,
                baseline.residual_threshold,
                baseline.force_threshold,
                baseline.retreat_distance,
                baseline.retreat_speed,
            )
        self._l_sensor = [0.0, 0.0, 0.0]  # the sensor's impulse ∫F dt, N*s
        # the motors' torque limits (N*m, (7,)): the observer's L̃ then counts only the torque the
        # motors can deliver (a clamped goal current is momentum the arm never received)
        self.torque_limits = (
            None
            if torque_limits is None or not config.observer_applied_torque
            else np.asarray(torque_limits, dtype=float).reshape(7)
        )
        self._torque_lows = None if self.torque_limits is None else -self.torque_limits
        # a torque block A checked within its compensation headroom is within these limits too
        # when the headroom is a part of them (the common tick then skips a second check)
        headroom_limits = self.controller.compensation_torque_limits
        self._headroom_within_limits = bool(
            self.torque_limits is not None
            and headroom_limits is not None
            and np.all(headroom_limits <= self.torque_limits)
        )
        self._undelivered = np.zeros(6)
        self._undelivered_rate: np.ndarray | None = None  # N*s/s of clamped torque, this tick
        self._forget_turn()

    def reset(self, terms: RobotTerms, dq: np.ndarray, q: np.ndarray | None = None) -> None:
        """Start a run at the state of ``terms`` with joint velocities dq (rad/s, (7,); at rest: 0).

        v_ref starts at ẋ = Jθ̇ and L_ref[−1] at ΣM̂ẋ (the arm's momentum), so the first L̃ is zero
        and the first torque delivers the first tick's full momentum increment, also when the run
        starts with a pose error. q (rad, (7,)) is the posture the null-space stiffness holds.
        """
        ops = operational_space(terms.jacobian, terms.mass, self.mu)
        dx = terms.jacobian @ dq
        self._l_ref_prev = ops.mass @ dx
        self._l_ref_before = self._l_ref_prev
        self._dt_prev = self.dt
        self._delivered_offset = np.zeros(6)
        self._corrected = False  # _delivered_offset or _undelivered has become non-zero
        self.controller.reset(dx, posture=q, joint_momentum=terms.jacobian.T @ self._l_ref_prev)
        self.observer.reset()
        self.tangential_hold.reset()
        self.reshaper.reset()
        if self.reaction is not None:
            self.reaction.reset(terms, dq)
        self._l_sensor = [0.0, 0.0, 0.0]  # the sensor's impulse ∫F dt, N*s
        self._undelivered = np.zeros(6)
        self._undelivered_rate: np.ndarray | None = None  # N*s/s of clamped torque, this tick
        self._forget_turn()

    def _forget_turn(self) -> None:
        """Empty the caches of the reshaped pose (:meth:`_reshaped_position`, :meth:`_turned_rotation`)."""
        self._turn_offset = self._turn_rotation = self._turn = self._turned = None
        self._shift_offset = self._shift_position = self._shifted = None

    def _reshaped_position(self, offset: np.ndarray, position: np.ndarray) -> np.ndarray:
        """x_rsp = x_cmd − the offset's translational part (m, (3,), read-only), reused while
        the offset and a read-only command position are the arrays of the last tick (as
        :meth:`_turned_rotation` does)."""
        if (
            offset is not self._shift_offset
            or position is not self._shift_position
            or position.flags.writeable
        ):
            self._shifted = shifted = position - offset[:3]
            shifted.setflags(write=False)
            self._shift_offset, self._shift_position = offset, position
        return self._shifted

    def _turned_rotation(self, offset: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """R_rsp = exp(−[φ]×)·R_cmd for the offset's rotational part φ (read-only, (3, 3)).

        The reshaper replaces its offset when it moves and never writes it (read-only), and a
        trajectory hands out one read-only rotation array while it holds, so most ticks of a
        reshaped run find both arrays as they were and reuse the last result (the same numbers:
        nothing else enters). A writable rotation may have changed in place: always multiplied.
        """
        if offset is not self._turn_offset:
            self._turn = rotation_of_vector(-offset[3:])
            self._turn_offset, self._turn_rotation = offset, None
        if rotation is not self._turn_rotation or rotation.flags.writeable:
            turned = self._turn.dot(rotation)
            turned.setflags(write=False)
            self._turn_rotation, self._turned = rotation, turned
        return self._turned

    def step(
        self,
        terms: RobotTerms,
        dq: np.ndarray,
        command: TaskCommand,
        q: np.ndarray | None = None,
        f_measured: np.ndarray | None = None,
        dt: float | None = None,
    ) -> ControlOutput:
        """One control tick from the model terms at the measured state, θ̇ (7,) and the command.

        q (rad, (7,)) is only needed with a null-space stiffness > 0. f_measured (3,), N: the
        measured contact force in the base frame (robot on environment), for the force cap; None
        when no sensor is read. dt: s since the previous tick (default the period; see the
        module docstring for skipped ticks).
        """
        if dt is None or dt == self.dt:  # the blocks take None as "my period" (their constants)
            dt, block_dt, dt_operand = self.dt, None, self._dt
        else:
            block_dt = dt_operand = dt
        position, rotation, jacobian, mass, coriolis, gravity = terms
        command_position, command_rotation, command_velocity, command_acceleration = command
        ops = operational_space(jacobian, mass, self.mu)
        inverse_mass, operational_mass = ops.inverse, ops.mass
        dx = jacobian.dot(dq)
        if dt != self._dt_prev:
            l_ref_step = self._l_ref_prev - self._l_ref_before  # L_ref[k−1] − L_ref[k−2]
            self._delivered_offset = self._delivered_offset + l_ref_step * (dt / self._dt_prev - 1.0)
            self._corrected = True
        if self._undelivered_rate is not None:  # the clamped torque, held over the interval
            self._undelivered += self._undelivered_rate * dt_operand
            self._undelivered_rate = None
            self._corrected = True
        # L̃ = L_ref[k−1] (+ the corrections) − ΣM̂ẋ [13], taken inside the observer's product
        reference = self._l_ref_prev
        if self._corrected:  # otherwise both corrections are still zero
            reference = reference + self._delivered_offset - self._undelivered
        l_hat, f_hat, l_ahead, l_tilde = self.observer.step_from(
            reference, operational_mass.dot(dx), block_dt
        )

        x_rsp, rotation_rsp = command_position, command_rotation
        velocity_rsp, accel_rsp = command_velocity, command_acceleration
        l_adj, offset, gate, active = self._zeros6, self._zeros6, self._closed, False
        f_filtered = self._zeros6
        capped = self._closed
        compensation = l_hat
        if self._reshape:
            forces = None if f_measured is None else f_measured.tolist()  # Python floats, N
            capped = self._over_cap(f_hat, forces)
            judged = f_gate = None
            if self._budget:
                if forces is not None and self._use_sensor_impulse:
                    # the sensor's impulse ∫F dt, in Python floats (the same IEEE arithmetic)
                    impulse = self._l_sensor
                    self._l_sensor = impulse = [
                        impulse[0] + dt * forces[0],
                        impulse[1] + dt * forces[1],
                        impulse[2] + dt * forces[2],
                    ]
                    # predicted_impulse(L̂, F̂, predict_s, the sensor's impulse, its force)
                    judged = with_sensor_prediction(l_ahead, self.predict_s, impulse, forces)
                    f_gate = f_hat.copy()
                    f_gate[:3] = f_measured
                else:
                    judged = l_ahead  # predicted_impulse(L̂, F̂, predict_s)
            (
                l_adj,
                offset,
                reshaping_velocity,
                reshaping_acceleration,
                gate,
                _,
                f_filtered,
                compensation,
                active,
                moved,
                turned,
            ) = self.reshaper.step(
                l_hat,
                f_hat,
                inverse_mass,
                None if capped is self._closed else capped,
                command_velocity,
                judged,
                f_gate,
                block_dt,
            )
            if active or moved:
                x_rsp = self._reshaped_position(offset, command_position)
                if turned:
                    rotation_rsp = self._turned_rotation(offset, command_rotation)
                if active:  # otherwise the reshaping's velocity and acceleration are zero
                    velocity_rsp = command_velocity - reshaping_velocity
                    accel_rsp = command_acceleration + reshaping_acceleration
        elif self.reaction is not None:
            target = self.reaction.step(terms, dq, command, f_measured, dt)
            if self.reaction.detected:
                active = True
                x_rsp, rotation_rsp = target.position, target.rotation
                velocity_rsp, accel_rsp = target.velocity, target.acceleration
                offset = np.zeros(6)
                offset[:3] = command_position - x_rsp
                offset.setflags(write=False)

        if self._feed_observer:
            compensation = self.tangential_hold.step(
                compensation,
                f_hat[:3] if f_measured is None else f_measured,
                command_velocity[:3],
                block_dt,
                f_filtered[:3] if self._shared_force_filter and block_dt is None else None,
            )
        e = pose_error(x_rsp, rotation_rsp, position, rotation)
        tau, l_ref, v_ref, tau_nullspace, within_headroom = self.controller.step(
            e,
            velocity_rsp - dx,
            accel_rsp,
            ops,
            jacobian,
            coriolis,
            gravity,
            dq,
            compensation if self._feed_observer else None,
            q,
            block_dt,
        )
        self._l_ref_before = self._l_ref_prev
        self._l_ref_prev = l_ref
        self._dt_prev = dt
        if self.reaction is not None:
            self.reaction.held(tau)
        if (
            self.torque_limits is not None
            and not (within_headroom and self._headroom_within_limits)
            and not all_true(np.abs(tau) <= self.torque_limits)
        ):
            # the task-space momentum of the clamped part: J̄ᵀ = ΣM̂ J M̂⁻¹ of it
            excess = tau - np.minimum(np.maximum(tau, self._torque_lows), self.torque_limits)
            self._undelivered_rate = operational_mass.dot(ops.mass_inv_jt.T.dot(excess))
        return new_tuple(
            ControlOutput,
            (
                tau,
                position,
                rotation,
                command_position,
                x_rsp,
                rotation_rsp,
                e,
                dx,
                l_ref,
                l_tilde,
                l_hat,
                f_hat,
                f_filtered,
                l_adj,
                offset,
                active,
                gate,
                v_ref,
                ops.det_inverse,
                ops.regularised,
                tau_nullspace,
                capped,
            ),
        )

    def _over_cap(self, f_hat: np.ndarray, forces: list[float] | None) -> np.ndarray:
        """Translational axes whose contact force magnitude exceeds the force cap (6 bools).

        forces: the measured force (3 Python floats, N), None when no sensor is read."""
        if self.force_cap <= 0.0:
            return self._closed
        source = self.force_cap_source
        if source == "auto":
            source = "measured" if forces is not None else "estimated"
        if source == "measured":
            if forces is None:
                return self._closed
            force = forces
        else:
            force = f_hat[:3].tolist()
        if max(map(abs, force)) <= self.force_cap:  # the common tick, in Python floats
            return self._closed
        above = np.abs(force) > self.force_cap
        if not any_true(above):  # a NaN force: never over the cap
            return self._closed
        over = np.zeros(6, dtype=bool)
        over[:3] = above
        return over

"""Momentum controller, block A of Fig. 2: [10], [18], [19].

    v_ref = ∫ (ΣKp·e + ΣKd·ė + ẍ_rsp) dt          reference task velocity, (6,)
    L_ref = ΣM̂ · v_ref (+ L̂_ext in patterns II, III)   [18], N*s (linear), N*m*s (angular)
    τ_ref = d/dt (Jᵀ L_ref) − Ĉᵀ θ̇ + ĝ             [10], N*m, (7,)

Discretisation at the loop period dt: v_ref by explicit Euler with the current tick's error; the
joint momentum reference p_ref = Jᵀ L_ref is differentiated by a backward difference, so the torque
held over the next period delivers exactly the momentum increment p_ref[k] − p_ref[k−1]. The first
tick after :meth:`MomentumController.reset` differentiates against the joint momentum given to
``reset`` (the pipeline passes the arm's Jᵀ ΣM̂ ẋ at reset), or has zero derivative if none is given.
Zero derivative is only right at zero error: with an error e at the first tick it would drop the
increment ΣM̂·ΣKp·e·dt for good, and the observer would read that as a constant external momentum.

How L̂_ext enters p_ref (``external_momentum``). Read literally, [18] puts L̂_ext into L_ref and [10]
differentiates Jᵀ(ΣM̂ v_ref + L̂_ext), which contains J̇ᵀ L̂_ext. L̂_ext is a task-space *impulse*
(∫F dt), and the joint torque the contact exerts is Jᵀ F at each instant, so the joint-space impulse
the estimate stands for is ∫Jᵀ F̂ dt, not Jᵀ ∫F̂ dt: the extra J̇ᵀ L̂_ext is a velocity feedback whose
gain grows with the accumulated impulse. In a long press (pattern II) |L̂_ext| passes 25 N·s, that
gain (~|L̂|·|∂J/∂θ| ≈ 7 N·m·s/rad) dwarfs the damping of ΣKd, and the arm goes unstable (simulated:
J2 runs away at 6.5 s, with or without contact friction or a derivative filter). The default
``"joint-impulse"`` therefore carries the estimate as p_ext = Σ Jᵀ ΔL̂_ext (its derivative is Jᵀ F̂,
exact for the held torque) and differentiates Jᵀ ΣM̂ v_ref + p_ext; ``"literal"`` keeps Jᵀ L_ref.
The two agree while J is constant; L_ref itself (and hence the observer's L̃) is the same in both.

Compensation headroom (NOT in the article; ``compensation_torque_limits``, the pipeline passes
``reshaping.compensation_headroom`` × the motors' torque limits under the budget law). Pattern III's
compensation is integral action on the contact force: on a stiff hand it pushes the arm into its
current limits within ~0.15 s, where a clamped joint bends the wrench (the tool tilts) and the
observer reads the clamped part as external momentum. Each tick's increment of p_ext is therefore
scaled by the largest s ∈ [0, 1] that keeps every joint's torque within the given limits, and the
part cut is dropped, not owed (the compensation then lags L̂ by it for good). The PD and feedforward
of [18] are not touched, so the supervisor's saturation rule still sees a controller that cannot
track.

An optional first-order low-pass on that derivative (cut-off in Hz, 0 = off, the default and the
article) tames encoder noise at the price of a lag.
"""

from __future__ import annotations

from operator import le as _at_most
from typing import NamedTuple

import numpy as np

from crane_hil.control.opspace import OperationalSpace
from crane_hil.control.params import EXTERNAL_MOMENTUM_FORMS
from crane_hil.control.smallops import constant, new_tuple


class ControllerStep(NamedTuple):
    """One tick of block A. tau: τ_ref (7,), N*m; l_ref: L_ref (6,); v_ref: v_ref (6,), m/s, rad/s;
    tau_nullspace: the null-space posture part already contained in ``tau`` (zeros when off);
    within_headroom: ``tau`` was checked within ``compensation_torque_limits`` on every joint."""

    tau: np.ndarray
    l_ref: np.ndarray
    v_ref: np.ndarray
    tau_nullspace: np.ndarray
    within_headroom: bool = False


#: how L̂_ext enters the joint momentum reference p_ref whose time derivative is the torque [10]


class MomentumController:
    """Block A with its integrator (v_ref) and differentiator (previous p_ref) state.

    kp, kd: diagonals of ΣKp (1/s^2) and ΣKd (1/s), (6,). dt: loop period, s.
    derivative_filter_hz: cut-off of the optional low-pass on d/dt(Jᵀ L_ref); 0 disables it.

    Null-space posture term (NOT in the article; off by default): the arm has 7 joints for a 6-D
    task, and the article's law leaves the 1-D null space uncontrolled. When enabled, the torque
    τ₀ = −D·θ̇ − K·(θ − θ_start) is passed through the dynamically consistent projector
    Nᵀ = I − Jᵀ ΣM̂ J M̂⁻¹, so (with an exact model, away from the regularised region of [21]) it
    causes no task-space acceleration and leaves ΣM̂ẋ, hence the observer's L̃ [13], untouched. D is
    ``nullspace_damping`` (N*m*s/rad), K ``nullspace_stiffness`` (N*m/rad, needs the joint angles).
    """

    def __init__(
        self,
        kp: np.ndarray,
        kd: np.ndarray,
        dt: float,
        derivative_filter_hz: float = 0.0,
        nullspace_enabled: bool = False,
        nullspace_damping: float = 0.0,
        nullspace_stiffness: float = 0.0,
        external_momentum: str = "joint-impulse",
        compensation_torque_limits: np.ndarray | None = None,
    ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.kp = np.array(kp, dtype=float).reshape(6)
        self.kd = np.array(kd, dtype=float).reshape(6)
        self.dt = float(dt)
        self._dt = constant(dt)  # the period as the ufuncs' scalar operand
        self.derivative_filter_hz = float(derivative_filter_hz)
        self._alpha = (
            1.0 - np.exp(-2.0 * np.pi * derivative_filter_hz * dt) if derivative_filter_hz > 0 else 1.0
        )
        self.nullspace_enabled = bool(nullspace_enabled)
        self.nullspace_damping = float(nullspace_damping)
        self.nullspace_stiffness = float(nullspace_stiffness)
        if external_momentum not in EXTERNAL_MOMENTUM_FORMS:
            raise ValueError(
                f"unknown external_momentum {external_momentum!r}; known: "
                f"{', '.join(EXTERNAL_MOMENTUM_FORMS)}"
            )
        self.external_momentum = external_momentum
        self.compensation_torque_limits = (
            None
            if compensation_torque_limits is None
            else np.asarray(compensation_torque_limits, dtype=float).reshape(7)
        )
        if self.compensation_torque_limits is not None and external_momentum != "joint-impulse":
            raise ValueError("compensation_torque_limits needs external_momentum='joint-impulse'")
        # one tick of v_ref, v_ref + dt·(ΣKp·e + ΣKd·ė + ẍ_rsp), as one product of
        # [I dt·ΣKp dt·ΣKd dt·I] (6, 24) with (v_ref, e, ė, ẍ_rsp) stacked
        self._integrator = np.hstack(
            [np.eye(6), self.dt * np.diag(self.kp), self.dt * np.diag(self.kd), self.dt * np.eye(6)]
        )
        self._integrator.setflags(write=False)
        self._limits = (
            None if self.compensation_torque_limits is None else self.compensation_torque_limits.tolist()
        )
        self._zeros7 = np.zeros(7)
        self._zeros7.setflags(write=False)
        self._room = np.empty(7)  # scratch of _compensation_share
        self._bound = np.empty(7)
        self.reset(np.zeros(6))

    def reset(
        self,
        task_velocity: np.ndarray,
        posture: np.ndarray | None = None,
        joint_momentum: np.ndarray | None = None,
    ) -> None:
        """Start at v_ref = ẋ (m/s, rad/s, (6,); zero at rest) so the first tick is smooth.

        posture: joint angles θ_start (rad, (7,)) the null-space stiffness pulls toward.
        joint_momentum: Jᵀ L_ref at reset (N*m*s, (7,)) for the first backward difference; None
        gives the first tick a zero derivative.
        """
        self.v_ref = np.array(task_velocity, dtype=float).reshape(6)
        self._p_prev: np.ndarray | None = (
            None if joint_momentum is None else np.array(joint_momentum, dtype=float).reshape(7)
        )
        self._dp = np.zeros(7)
        self._p_ext = np.zeros(7)  # joint-space impulse of the estimate, sum of Jᵀ ΔL̂ (N*m*s)
        self._l_ext_prev = np.zeros(6)
        # the part of L̂ in L_ref: None while it is all of it (no limit has cut an increment)
        self._l_ext_fed: np.ndarray | None = None
        self._posture = None if posture is None else np.array(posture, dtype=float).reshape(7)

    def step(
        self,
        e: np.ndarray,
        e_dot: np.ndarray,
        accel_rsp: np.ndarray,
        ops: OperationalSpace,
        jacobian: np.ndarray,
        coriolis: np.ndarray,
        gravity: np.ndarray,
        dq: np.ndarray,
        l_ext_hat: np.ndarray | None,
        q: np.ndarray | None = None,
        dt: float | None = None,
    ) -> ControllerStep:
        """One tick of [18] and [10].

        e, e_dot: x_rsp − x and ẋ_rsp − Jθ̇, (6,). accel_rsp: ẍ_rsp, (6,). ops: ΣM̂ at this posture.
        jacobian (6, 7), coriolis Ĉ (7, 7), gravity ĝ (7,), dq θ̇ (7,) rad/s.
        l_ext_hat: L̂_ext (6,) fed into L_ref (patterns II, III), or None (pattern I).
        q: joint angles (7,), rad; only needed for the null-space stiffness.
        dt: seconds since the previous tick (default the period); after skipped deadlines v_ref
        integrates over the real interval and p_ref is differentiated over it, so the torque
        keeps its size instead of delivering the whole interval's increment in one period.
        """
        if dt is None or dt == self.dt:
            dt, alpha = self._dt, self._alpha
            v_ref = self._integrator.dot(np.concatenate((self.v_ref, e, e_dot, accel_rsp)))
        else:
            alpha = (
                1.0 - np.exp(-2.0 * np.pi * self.derivative_filter_hz * dt)
                if self.derivative_filter_hz > 0
                else 1.0
            )
            v_ref = self.v_ref + dt * (self.kp * e + self.kd * e_dot + accel_rsp)
        # a new array each tick, handed out as it is (never written after)
        self.v_ref = v_ref
        dp = tau = None  # the filtered derivative of p_ref and the torque, once computed
        within = False  # tau checked within the compensation limits
        # products with a transposed matrix as vector-matrix products: θ̇·Ĉ = Ĉᵀθ̇, L·J = JᵀL (the
        # same BLAS call without the transposed view)
        coriolis_torque = dq.dot(coriolis)  # Ĉᵀθ̇, once per tick (the share needs it too)
        l_ref = ops.mass.dot(v_ref)
        p_ref = l_ref.dot(jacobian)
        if l_ext_hat is not None:
            if self.external_momentum == "literal":
                l_ref += l_ext_hat
                p_ref = l_ref.dot(jacobian)
            else:
                delta = l_ext_hat - self._l_ext_prev
                dp_comp = delta.dot(jacobian)
                l_ext_before = self._l_ext_prev
                self._l_ext_prev = np.array(l_ext_hat, dtype=float)
                # first as if the whole increment fits (the common tick); the torque is checked
                # against the headroom after, and only a tick beyond it computes its share
                p_base = p_ref
                p_ext = self._p_ext + dp_comp
                p_ref = p_base + p_ext
                cut = False
                if self._limits is not None and self._p_prev is not None:
                    dp = (p_ref - self._p_prev) / dt if alpha == 1.0 else self._derivative(p_ref, dt, alpha)
                    tau = dp - coriolis_torque + gravity
                    # |τ| <= limit on every joint, in Python floats (a NaN is not within)
                    within = all(map(_at_most, map(abs, tau.tolist()), self._limits))
                    if not within:
                        share = self._compensation_share(
                            p_base + self._p_ext, dp_comp, coriolis_torque, gravity, dt, alpha
                        )
                        p_ext = self._p_ext + share * dp_comp
                        p_ref = p_base + p_ext
                        delta = share * delta  # the cut part is dropped, not owed
                        dp = tau = None
                        cut = share != 1.0
                self._p_ext = p_ext
                if cut or self._l_ext_fed is not None:
                    fed = l_ext_before if self._l_ext_fed is None else self._l_ext_fed
                    self._l_ext_fed = fed = fed + delta
                    l_ref += fed
                else:  # all of L̂ so far
                    l_ref += l_ext_hat
        if self._p_prev is not None:
            if dp is None:
                dp = self._derivative(p_ref, dt, alpha)
            self._dp = dp
        self._p_prev = p_ref
        if tau is None:
            tau = self._dp - coriolis_torque + gravity
        tau_null = self._zeros7
        if self.nullspace_enabled:
            tau_null = self._nullspace_torque(ops, jacobian, dq, q)
            tau += tau_null
            within = False  # the posture term was not part of the check
        return new_tuple(ControllerStep, (tau, l_ref, v_ref, tau_null, within))

    def _derivative(self, p_ref: np.ndarray, dt: float, alpha: float) -> np.ndarray:
        """d/dt p_ref by the backward difference over dt, low-passed with weight alpha (1: off)."""
        rate = (p_ref - self._p_prev) / dt
        if alpha == 1.0:
            return rate
        return self._dp + alpha * (rate - self._dp)

    def _compensation_share(
        self,
        p_base: np.ndarray,
        dp_comp: np.ndarray,
        coriolis_torque: np.ndarray,
        gravity: np.ndarray,
        dt: float,
        alpha: float,
    ) -> float:
        """The largest s in [0, 1] such that the torque with s times this tick's compensation
        increment stays within ``compensation_torque_limits`` on every joint (0 if the torque
        without it is already beyond a limit in the increment's direction). coriolis_torque: Ĉᵀθ̇;
        dt, alpha: this tick's interval and derivative-filter weight."""
        rest = self._dp + alpha * ((p_base - self._p_prev) / dt - self._dp) - coriolis_torque + gravity
        push = alpha * dp_comp / dt
        # room per joint: (±limit − rest)/push toward the limit push points at, inf where push is
        # 0 (or NaN); into preallocated buffers, without np.errstate (a third of the cost)
        room, bound = self._room, self._bound
        np.copysign(self.compensation_torque_limits, push, out=bound)
        np.subtract(bound, rest, out=bound)
        room.fill(np.inf)
        np.divide(bound, push, out=room, where=np.abs(push) > 0.0)
        return min(max(float(room.min()), 0.0), 1.0)

    def _nullspace_torque(
        self, ops: OperationalSpace, jacobian: np.ndarray, dq: np.ndarray, q: np.ndarray | None
    ) -> np.ndarray:
        tau0 = -self.nullspace_damping * dq
        if self.nullspace_stiffness > 0:
            if q is None or self._posture is None:
                raise ValueError("null-space stiffness needs joint angles q and a reset posture")
            tau0 -= self.nullspace_stiffness * (q - self._posture)
        # Nᵀτ₀ = τ₀ − Jᵀ ΣM̂ (J M̂⁻¹ τ₀); J M̂⁻¹ = (M̂⁻¹Jᵀ)ᵀ because M̂ is symmetric.
        return tau0 - jacobian.T.dot(ops.mass.dot(ops.mass_inv_jt.T.dot(tau0)))

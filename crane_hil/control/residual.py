"""The generalized-momentum residual: the collision detector the field uses (a baseline, not the article).

De Luca and Mattone's observer on the joint momentum p = M(q)·q̇ (ICRA 2003, De Luca et al. IROS 2006;
the detector in Haddadin, Albu-Schäffer, De Luca and Hirzinger, IROS 2008):

    r = K_O · (p − p₀ − ∫ (τ + C(q, q̇)ᵀ q̇ − g(q) + r) dt)          N*m, (7,)

With an exact model, dr/dt = K_O·(τ_ext − r): r is τ_ext through a first-order low-pass of time
constant 1/K_O, per joint, with no need for the joint accelerations. τ_ext is the joint torque the
environment exerts on the arm (the robot pushing down on a hand feels the hand pushing up), so
τ_ext = Jᵀ·(−F_ext) in the article's convention [8] where F_ext is what the robot exerts.

Discretisation at the loop period dt: the integral is a left Riemann sum of the terms each tick held
over its period (τ is the torque written at the end of the tick, :meth:`MomentumResidual.held`), and
r[k] = K_O·(p[k] − p₀ − Σ_{j<k} (τ_j + C_jᵀq̇_j − g_j + r_j)·dt). For a step τ_ext on a free body this
gives r[k] = τ_ext·(1 − (1 − K_O·dt)^k), the exact solution of the sampled first-order lag (stable
for K_O·dt < 2; 50/s at 2 ms is 0.1).

Gain. Open implementations use K_O ≈ 10–100 1/s; the default 50 1/s (20 ms time constant) is the
middle of that range and well above the 2.77 Hz bandwidth of the article's observer, as the
residual's purpose (detect, not regulate) asks.
"""

from __future__ import annotations

import numpy as np


class MomentumResidual:
    """The residual r (N*m, (7,)) on 7 joints with the diagonal gain K_O (1/s, scalar or (7,)).

    Per tick: :meth:`step` with the model terms at the measured state, then :meth:`held` with the
    torque that will act over the next period.
    """

    def __init__(self, gain: float | np.ndarray, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.gain = np.broadcast_to(np.asarray(gain, dtype=float), (7,)).copy()
        if not (self.gain > 0).all() or (self.gain * dt >= 2.0).any():
            raise ValueError(f"residual gain must be in (0, 2/dt) = (0, {2.0 / dt:g}) 1/s")
        self.dt = float(dt)
        self.reset(np.zeros(7))

    def reset(self, momentum: np.ndarray) -> None:
        """Start at the joint momentum p₀ = M q̇ (N*m*s, (7,); zero at rest); r = 0."""
        # p₀ + ∫(τ + Cᵀq̇ − g + r) dt, the momentum r compares p with (N*m*s, (7,))
        self._expected = np.array(momentum, dtype=float).reshape(7)
        self._pending: np.ndarray | None = None
        self._beta = np.zeros(7)
        self.r = np.zeros(7)

    def step(
        self,
        mass: np.ndarray,
        coriolis: np.ndarray,
        gravity: np.ndarray,
        dq: np.ndarray,
        dt: float | None = None,
    ) -> np.ndarray:
        """r[k] from M(q) (7, 7), C(q, q̇) (7, 7), g(q) (7,) and q̇ (7,) at this tick (a new
        array each step, never written after).

        dt: s since the previous step (default the period): the terms held since then are
        integrated over the real interval, so skipped ticks leave r what it would have been."""
        if self._pending is not None:
            self._expected = self._expected + self._pending * (self.dt if dt is None else dt)
            self._pending = None
        self.r = r = self.gain * (mass.dot(dq) - self._expected)
        self._beta = dq.dot(coriolis) - gravity  # Ĉᵀq̇ − g
        return r

    def held(self, tau: np.ndarray) -> None:
        """The joint torque τ (N*m, (7,)) commanded for the period that follows this tick."""
        self._pending = np.asarray(tau, dtype=float) + self._beta + self.r

"""Momentum observer, block B of Fig. 2: [13]-[15], and the earlier form [25].

Per axis, with the observer input L̃ = L_ref − ΣM̂ẋ [13] (N*s) and w = ∫(L̃ − L̂) dt:

    article [14], [15]:  F̂ = K1·w + K2·(L̃ − L̂),  dL̂/dt = F̂  ->  [24] (K2 s + K1)/(s² + K2 s + K1)
    earlier [25]:        F̂ = K1·w − K2·L̂,        dL̂/dt = F̂  ->  [25] K1/(s² + K2 s + K1)

(the transfer functions are L̂/L̃).

Both share the state matrix A = [[0, −1], [K1, −K2]] on x = (w, L̂); they differ in the input vector
(B = (1, K2) or (1, 0)). Discretisation: exact zero-order hold at the loop period, Φ = exp(A·dt),
Γ = ∫₀^dt exp(A·s) ds·B, the input held over each period. The discrete step response then equals the
continuous one at every sample (K1 = 49, K2 = 14: 13.5 % overshoot at t = 2/7 s), and the frequency
response matches [24] to well within 1 % up to the 2.77 Hz corner at dt = 2 ms. The discrete poles
are exp(λ·dt) for the continuous poles λ: inside the unit circle exactly when K1 > 0 and K2 > 0, at
any period; :func:`discrete_poles` lets configuration validation check that.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from crane_hil.control.params import OBSERVER_FORMS
from crane_hil.control.smallops import new_tuple

FORMS = OBSERVER_FORMS


def expm_small(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix: scaling and squaring, 18-term Taylor series.

    Accurate to machine precision for the 3x3 blocks used here (no SciPy in the dependencies).
    """
    norm = float(np.max(np.sum(np.abs(matrix), axis=1)))
    squarings = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    scaled = matrix / (2.0**squarings)
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    for n in range(1, 19):
        term = term @ scaled / n
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _state_matrix(k1: float, k2: float) -> np.ndarray:
    return np.array([[0.0, -1.0], [k1, -k2]])


def _input_vector(k2: float, form: str) -> np.ndarray:
    if form not in FORMS:
        raise ValueError(f"unknown observer form {form!r}; known: {', '.join(FORMS)}")
    return np.array([1.0, k2 if form == "article" else 0.0])


def zoh(k1: float, k2: float, dt: float, form: str = "article") -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of one axis: (Φ (2, 2), Γ (2,)) on the state (w, L̂)."""
    block = np.zeros((3, 3))
    block[:2, :2] = _state_matrix(k1, k2)
    block[:2, 2] = _input_vector(k2, form)
    exp_block = expm_small(block * dt)
    return exp_block[:2, :2], exp_block[:2, 2]


def discrete_poles(k1: float, k2: float, dt: float, form: str = "article") -> np.ndarray:
    """Poles of the discretised observer (complex, (2,)) for scalar gains K1 (1/s^2), K2 (1/s).

    The two forms share their state matrix, so ``form`` only checks the name. |z| < 1 is required.
    """
    _input_vector(k2, form)
    return np.linalg.eigvals(zoh(k1, k2, dt, form)[0]).astype(complex)


class ObserverStep(NamedTuple):
    """One tick: l_hat L̂_ext[k] (6,), N*s; f_hat F̂_ext[k] by [14] (6,), N; l_ahead: the
    estimate extrapolated ``horizon_s`` ahead, L̂ + horizon·F̂ (F̂ = dL̂/dt [15]), (6,), N*s;
    l_tilde: the input L̃[k] the step took (6,), N*s. The caller may write l_ahead: it shares
    no memory with the other three or the state."""

    l_hat: np.ndarray
    f_hat: np.ndarray
    l_ahead: np.ndarray
    l_tilde: np.ndarray


class MomentumObserver:
    """Block B for 6 axes with per-axis gains (diagonals of ΣK1, ΣK2), discretised by exact ZOH.

    k1 (1/s^2), k2 (1/s): (6,) or scalars. dt: loop period, s.
    form: "article" [14] or "earlier" [25]. horizon_s: how far ahead ``l_ahead`` extrapolates
    L̂, s (the budget law's predicted impulse, :func:`~crane_hil.control.reshaping.predicted_impulse`).

    The state is z = (w, L̂, L̃ held), (18,). One step is one linear map of z and the new input
    L̃[k] (the discrete state space written as a single matrix, :meth:`_transition`; the
    difference [13] that makes L̃ can be left to it, :meth:`step_from`):

        (w, L̂)[k] = Φ (w, L̂)[k−1] + Γ L̃[k−1]      the ZOH over the interval
        F̂[k]      = K1·w[k] − K2·L̂[k] + D·L̃[k]     [14] read out (D = K2, or 0 in the earlier form)

    with F̂'s row of the matrix the readout of the advanced state, so the step is one product
    (and L̂ + horizon·F̂ one more block of its rows).
    """

    def __init__(
        self,
        k1: np.ndarray | float,
        k2: np.ndarray | float,
        dt: float,
        form: str = "article",
        horizon_s: float = 0.0,
    ) -> None:
        self.k1 = np.broadcast_to(np.asarray(k1, dtype=float), (6,)).copy()
        self.k2 = np.broadcast_to(np.asarray(k2, dtype=float), (6,)).copy()
        self.dt = float(dt)
        self.form = form
        self.horizon_s = float(horizon_s)
        self._discrete: dict[float, np.ndarray] = {}
        self._transitions: dict[float, np.ndarray] = {}
        self._zeros = np.zeros(6)
        self._zeros.setflags(write=False)
        self._step_matrix = self._coefficients(self.dt)
        self._step_transition = self._transition(self.dt)
        self.reset()

    def _coefficients(self, dt: float) -> np.ndarray:
        """The ZOH discretisation over ``dt`` as (2, 3, 6): [[Φ00, Φ01, Γ0], [Φ10, Φ11, Γ1]] per
        axis, which carries the stacked state (w, L̂, held L̃) to the next (w, L̂). Kept per
        interval (intervals are whole periods, so a few entries cover every skip)."""
        found = self._discrete.get(dt)
        if found is None:
            found = np.empty((2, 3, 6))
            for axis in range(6):
                phi, gamma = zoh(self.k1[axis], self.k2[axis], dt, self.form)
                found[:, :2, axis] = phi
                found[:, 2, axis] = gamma
            if len(self._discrete) < 64:
                self._discrete[dt] = found
        return found

    def _transition(self, dt: float) -> np.ndarray:
        """The step over ``dt`` as one matrix T (30, 30, read-only): T·(z[k−1], a, b) =
        (z[k], F̂[k], L̂[k] + horizon·F̂[k]) with z = (w, L̂, L̃ held) and the input
        L̃[k] = a − b (:meth:`step_from`). Kept per interval, as :meth:`_coefficients`."""
        found = self._transitions.get(dt)
        if found is None:
            (p00, p01, g0), (p10, p11, g1) = self._coefficients(dt)
            feed = self.k2 if self.form == "article" else np.zeros(6)
            blocks = [
                [p00, p01, g0, 0.0, 0.0],  # w[k]
                [p10, p11, g1, 0.0, 0.0],  # L̂[k]
                [0.0, 0.0, 0.0, 1.0, -1.0],  # the input L̃[k] = a − b, held for the next interval
                # F̂[k] = K1·w[k] − K2·L̂[k] + D·L̃[k], with w[k] and L̂[k] from the rows above
                [
                    self.k1 * p00 - self.k2 * p10,
                    self.k1 * p01 - self.k2 * p11,
                    self.k1 * g0 - self.k2 * g1,
                    feed,
                    -feed,
                ],
            ]
            # L̂[k] + horizon·F̂[k], from the two rows above (L̂[k] again when the horizon is 0)
            horizon = self.horizon_s
            blocks.append([row + horizon * force for row, force in zip(blocks[1], blocks[3], strict=True)])
            found = np.block([[np.diag(np.broadcast_to(b, (6,))) for b in row] for row in blocks])
            found.setflags(write=False)
            if len(self._transitions) < 64:
                self._transitions[dt] = found
        return found

    def reset(self) -> None:
        """L̂ = 0, ∫(L̃ − L̂) = 0."""
        # z = (w = ∫(L̃ − L̂), L̂, the held input L̃); replaced each step, never written
        self._state = np.zeros(18)

    @property
    def l_hat(self) -> np.ndarray:
        """The estimate L̂_ext of the last step (a copy), N*s, (6,)."""
        return self._state[6:12].copy()

    def step(self, l_tilde: np.ndarray, dt: float | None = None) -> ObserverStep:
        """Take L̃[k] (6,) and return L̂[k] and F̂[k] (new arrays, never written after).

        dt: seconds since the previous step (default the period). The state is first carried
        from k − 1 to k by the exact ZOH over that interval with L̃[k − 1] held (the input did
        stay at L̃[k − 1] until this tick, however long that took), then read out. At a constant
        period this is the same arithmetic as advancing right after each output.
        """
        return self.step_from(l_tilde, self._zeros, dt)

    def step_from(self, reference: np.ndarray, momentum: np.ndarray, dt: float | None = None) -> ObserverStep:
        """:meth:`step` with L̃[k] = reference − momentum [13] (L_ref[k−1] − ΣM̂ẋ[k], (6,) each,
        N*s), the difference taken inside the step's one product."""
        transition = self._step_transition if dt is None or dt == self.dt else self._transition(float(dt))
        advanced = transition.dot(np.concatenate((self._state, reference, momentum)))
        self._state = advanced[:18]
        return new_tuple(ObserverStep, (advanced[6:12], advanced[18:24], advanced[24:], advanced[12:18]))

    def frequency_response(self, frequency_hz: np.ndarray | float) -> np.ndarray:
        """Discrete transfer L̂/L̃ at e^{jωdt}, complex, shape (..., 6)."""
        f = np.asarray(frequency_hz, dtype=float)[..., None]
        z = np.exp(1j * 2.0 * np.pi * f * self.dt)
        # H(z) = c (zI − Φ)⁻¹ Γ with c = (0, 1), written out for the 2x2 case.
        (p00, p01, g0), (p10, p11, g1) = self._step_matrix
        det = (z - p00) * (z - p11) - p01 * p10
        return (p10 * g0 + (z - p00) * g1) / det

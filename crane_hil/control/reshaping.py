"""Motion reshaping, block C of Fig. 2: [16], [17], with the stop condition the article leaves out.

[16], read symmetrically per axis (the article prints the positive case only; pressing down gives a
negative z momentum in the base frame):

    L_adj = 0                          where |L̂_ext| ≤ L_index
          = L̂_ext − sign(L̂_ext)·L_index  elsewhere
    x_rsp = x_cmd − ∫ ΣM̂_inv · L_adj dt                                   [17]

The 6-D offset ∫ΣM̂_inv·L_adj dt (m, rad) is integrated by explicit Euler. Its rotational part is
kept as a base-frame rotation vector φ and applied as R_rsp = exp(−[φ]×)·R_cmd (the pose-error
convention of
:mod:`crane_hil.control.pose`); that is exact while the reshaping rotates about one axis and
first-order otherwise, which is enough for an offset of a few degrees.

Stop condition. After the contact ends the true impulse cannot shrink, so if it ended above L_index
the literal law keeps L_adj ≠ 0 and x_rsp runs away at ΣM̂_inv·L_adj forever (docs/method.md).
``stop="literal"`` keeps that behaviour for comparison. ``stop="force-gate"`` (default) reshapes an
axis only while the low-pass-filtered F̂_ext on that axis (first order, ``force_filter_hz``, default
5 Hz) still pushes into the contact, i.e. has the sign of the excess L̂ − sign(L̂)·L_index. The gate
is a Schmitt trigger with the band [0, h] (``hysteresis_n``, default 0.5 N): it opens when
sign(L̂)·F̂_filt ≥ h and closes when sign(L̂)·F̂_filt ≤ 0. While it is closed the offset holds, so
x_rsp settles.

Why that is safe: the offset can only grow in the direction away from the contact (−ΣM̂_inv·L_adj
with L_adj of the contact's sign), and only while the contact still pushes: contact that pushes
again re-opens the gate and the command retreats again; without contact force the offset never
grows, and noise can only ever move the command further from the contact, never toward it. The raw
F̂ is not used because its sign chatters at the sampling frequency once the contact has ended
(docs/method.md, deviation 2).

Retreat speed cap (not in the article). The observer lags the contact (2.77 Hz): after the contact
ends L̂ still rises to its overshoot and the gate stays open for a few hundred ms, so the uncapped
retreat ΣM̂_inv·L_adj reaches ~0.8 m/s and takes the command ~125 mm up (1-D model). The
translational part of ΣM̂_inv·L_adj is therefore limited so that x_rsp moves away from x_cmd's own
motion no faster than ``max_speed`` (default 0.25 m/s, the approach speed and ISO 10218's reduced
speed; the offset may reach max_speed + |ẋ_cmd|, so a retreat during the approach reverses it), the
rotational part likewise with ``max_angular_speed``; in
the same model the command then settles ~40 mm above the surface, and the peak impulse is unchanged
(10.24 N·s), because the contact is left within the first few millimetres of the retreat.

Force cap (the article's Section VI future work). ``force_over_cap`` (6 bools per tick, from the
pipeline) marks axes whose contact force exceeds the cap. Such an axis retreats the same way as one
over L_index, with its threshold lowered to zero (L_adj = L̂) from then on, its gate held open while
the force is over the cap; the lowered threshold stays until the gate closes (the contact stopped
pushing), then L_index applies again.

ẍ_rsp for [18]: inside an open gate dL_adj/dt = F̂, so the reshaping acceleration is −ΣM̂_inv·F̂ on
the reshaping axes (dΣM̂_inv/dt neglected). The jumps of the reshaping velocity when a gate opens or
closes with |L̂| > L_index are not differentiated (they would be one-tick torque impulses); the PD
part of [18] absorbs them. With ``stop="literal"`` L_adj is continuous and this is the exact
derivative.

Everything above is ``law="article"``. The budget law (``law="budget"``, the run configuration's
default; NOT in the article) keeps what [27] says the article's law achieves, L_ref ≈ ΣM̂ẋ_cmd +
L_index once the limit acts, on hands the printed law does not hold on:

* [16] judges ``l_trigger`` instead of L̂: the pipeline passes the predicted impulse
  L + τ·F (:func:`predicted_impulse`, τ = ``reshaping.predict_s``), on the estimate and, when a
  force sensor is read, on the sensor's impulse, the larger of the two;
* an axis over its limit latches while the gate is open (``f_gate``: the sensor's force when one is
  read), and its ``compensation`` (the L̂ that block A adds to L_ref) is frozen at its magnitude
  when it latched: it may fall, never grow. That is [27] held exactly: the printed law removes
  L_adj from L_ref through ẍ_rsp, which needs the command to move at ΣM̂_inv·L_adj; with the speed
  cap it cannot, and on a 75 N/mm hand the compensation then pushes with F̂ ~ 90 N while the command
  retreats (19.9 N·s, 99 N);
* while latched the command retreats at ``max_speed`` (``max_angular_speed``), relative to the
  command's own motion, along ΣM̂_inv·sign(L); there is no ẍ_rsp term (the freeze did its job);
* the gate closes at a push of ``SENSOR_RELEASE_N`` on a sensor's force (which decays to 0 without
  crossing it) and at h/2 on F̂ (a 10 % model error leaves F̂ a bias of a few tenths of a newton).

Its price on the article's dummy (0.7 N/mm): the limit acts τ·F ≈ 0.35 N·s early (9.5 instead of
10.0 N·s), and the command settles lower (97 instead of 101 mm). The compensation headroom that
keeps the press off the motors' limits is in :class:`~crane_hil.control.controller.MomentumController`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from crane_hil.control.params import RESHAPING_LAWS, RESHAPING_STOPS
from crane_hil.control.smallops import any_true, constant, new_tuple
from crane_hil.vectors import clip

STOPS = RESHAPING_STOPS
#: "article": [16]-[17] as printed (with the stop condition and speed cap above); "budget": the
#: momentum-budget law of :class:`MotionReshaper` (the default of the run configuration)
LAWS = RESHAPING_LAWS
#: budget law: a sensor's push below this is no push (a few counts of a WEF-6A200's noise), N
SENSOR_RELEASE_N = 0.05


def _norm(vector: np.ndarray) -> float:
    """Euclidean norm of a small vector: np.linalg.norm's sqrt(x·x), without its overhead."""
    return math.sqrt(vector.dot(vector))


def excess_momentum(l_hat: np.ndarray, l_index: np.ndarray) -> np.ndarray:
    """[16] per axis, symmetric: 0 inside ±L_index, else L̂ − sign(L̂)·L_index. N*s, (6,)."""
    return np.sign(l_hat) * np.maximum(np.abs(l_hat) - l_index, 0.0)


class ReshapingStep(NamedTuple):
    """One tick of block C.

    l_adj: L_adj that entered [17] this tick (zero on closed-gate axes), (6,), N*s.
    offset: ∫ΣM̂_inv·L_adj dt after this tick, (6,), m and rad (x_rsp = x_cmd − offset).
    velocity: ΣM̂_inv·L_adj, (6,), m/s, rad/s (ẋ_rsp = ẋ_cmd − velocity).
    acceleration: the reshaping part of ẍ_rsp with its sign, −ΣM̂_inv·F̂ on reshaping axes, (6,).
    gate: per-axis gate state (all True for ``stop="literal"``), (6,) bool.
    active: per-axis "this axis is reshaping" (gate open and |L̂| > L_index), (6,) bool.
    f_filtered: the low-pass-filtered F̂ the gate looks at, (6,), N.
    compensation: the L̂_ext that block A adds to L_ref [18] this tick, (6,), N*s: L̂_ext itself
        under the article's law; under the budget law frozen on an axis once the limit acted.
    any_active: some axis is reshaping (``active.any()``).
    moved: the offset is not zero (some axis has reshaped since the reset).
    turned: the offset's rotational part is not zero.
    """

    l_adj: np.ndarray
    offset: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    gate: np.ndarray
    active: np.ndarray
    f_filtered: np.ndarray
    compensation: np.ndarray
    any_active: bool
    moved: bool
    turned: bool


class MotionReshaper:
    """Block C with its offset integrator and the force gate's filter and trigger state.

    l_index: L_index per axis, N*s, (6,) or scalar. dt: loop period, s. stop: "force-gate" |
    "literal". force_filter_hz: cut-off of the first-order filter on F̂, Hz. hysteresis_n: gate band
    h, N.
    """

    def __init__(
        self,
        l_index: np.ndarray | float,
        dt: float,
        stop: str = "force-gate",
        force_filter_hz: float = 5.0,
        hysteresis_n: float = 0.5,
        max_speed: float = np.inf,
        max_angular_speed: float = np.inf,
        law: str = "article",
    ) -> None:
        if stop not in STOPS:
            raise ValueError(f"unknown reshaping stop {stop!r}; known: {', '.join(STOPS)}")
        if law not in LAWS:
            raise ValueError(f"unknown reshaping law {law!r}; known: {', '.join(LAWS)}")
        if law == "budget" and not (np.isfinite(max_speed) and np.isfinite(max_angular_speed)):
            raise ValueError(
                "the budget law retreats at max_speed and max_angular_speed: both must be finite"
            )
        self.law = law
        # the gate closes at a push of 0 N (article law), or as the module docstring says
        self._gate_close = constant(0.5 * float(hysteresis_n) if law == "budget" else 0.0)
        self._sensor_close = np.array([SENSOR_RELEASE_N] * 3 + [float(self._gate_close)] * 3)
        self.l_index = np.broadcast_to(np.asarray(l_index, dtype=float), (6,)).copy()
        self.dt = float(dt)
        self.stop = stop
        self.force_filter_hz = float(force_filter_hz)
        self._alpha = constant(1.0 - np.exp(-2.0 * np.pi * force_filter_hz * dt))
        #: the force filter's weight per period, 1 − exp(−2π·force_filter_hz·dt)
        self.force_filter_weight = float(self._alpha)
        self.hysteresis_n = float(hysteresis_n)
        self._hysteresis = constant(hysteresis_n)
        self.max_speed = float(max_speed)
        self.max_angular_speed = float(max_angular_speed)
        self._no_cap = np.zeros(6, dtype=bool)
        self._closed_gates = np.zeros(6, dtype=bool)  # every gate closed, nothing active
        self._closed_gates.setflags(write=False)
        self._zeros = np.zeros(6)  # a tick's l_adj, velocity, acceleration when there is none
        self._zeros.setflags(write=False)
        self._dt = constant(dt)  # the period as the ufuncs' scalar operand
        self.reset()

    def reset(self) -> None:
        """Offset 0, filter 0, gates closed (open, for ``stop="literal"``)."""
        # the offset and the filtered force are replaced each time they change, never written:
        # a tick hands them out as they are (read-only), without a copy
        self._offset = self._zeros
        self._f_filtered = self._zeros
        self._gate = np.full(6, self.stop == "literal")
        self._gate.setflags(write=False)  # replaced each tick, never written: handed out as is
        self._open = self.stop == "literal"  # some gate is open (_gate.any(), kept)
        self._capped = np.zeros(6, dtype=bool)
        self._any_capped = False  # _capped.any(), kept
        self._latched = np.zeros(6, dtype=bool)
        self._compensation_cap = np.full(6, np.inf)
        self._compensation_floor = np.full(6, -np.inf)  # −_compensation_cap, kept
        self._froze = False  # budget law: a limit has acted, the compensation has a cap
        self._moved = False  # the offset has left zero
        self._turned = False  # its rotational part has

    def step(
        self,
        l_hat: np.ndarray,
        f_hat: np.ndarray,
        inverse_mass: np.ndarray,
        force_over_cap: np.ndarray | None = None,
        command_velocity: np.ndarray | None = None,
        l_trigger: np.ndarray | None = None,
        f_gate: np.ndarray | None = None,
        dt: float | None = None,
    ) -> ReshapingStep:
        """Advance one tick with L̂_ext (6,), F̂_ext (6,), ΣM̂_inv (6, 6), the axes over the
        force cap (6 bools; None: no axis is) and ẋ_cmd (6,, optional: the speed caps then bound the
        reshaped command's own speed, so a retreat during the approach does reverse it).

        l_trigger: the impulse [16] compares with L_index (6,), N*s; default L̂_ext. The budget
        law passes the predicted impulse (:func:`predicted_impulse`).
        f_gate: the force the gate filters (6,), N; default F̂_ext. The budget law passes the
        sensor's force on the translational axes when a sensor is read.
        dt: s since the previous tick (default the period): the filter and the offset integrate
        over it."""
        if dt is None or dt == self.dt:
            dt, alpha = self._dt, self._alpha
        else:
            alpha = 1.0 - np.exp(-2.0 * np.pi * self.force_filter_hz * dt)
        if force_over_cap is None:  # the common tick: no axis over the cap
            over, any_over = self._no_cap, False
        else:
            over = force_over_cap
            any_over = any_true(over)
        capped = self._capped
        if any_over:
            capped |= over
        any_capped = self._any_capped or any_over
        filtered = self._f_filtered
        filtered = filtered + alpha * ((f_hat if f_gate is None else f_gate) - filtered)
        filtered.setflags(write=False)
        self._f_filtered = filtered
        l_index = np.where(capped, 0.0, self.l_index) if any_capped else self.l_index
        judged = l_hat if l_trigger is None else l_trigger
        direction = np.sign(judged)
        if self.stop == "force-gate":
            pushing = direction * filtered
            if not (any_capped or self._open) and max(pushing.tolist()) < self.hysteresis_n:
                # the common tick: every gate is closed and no push opens one (a NaN push
                # never does; max() over a NaN gives a NaN or the largest of the others)
                return self._closed_step(l_hat, filtered)
            close = self._gate_close if f_gate is None else self._sensor_close
            if any_capped:
                self._gate = (self._gate | (pushing >= self._hysteresis) | over) & ((pushing > close) | over)
                capped &= self._gate
                self._any_capped = any_true(capped)
            else:  # the common tick: the same rule without the force cap's terms
                self._gate = (self._gate | (pushing >= self._hysteresis)) & (pushing > close)
            self._open = any_true(self._gate)
        elif any_over:
            self._any_capped = True
        size = np.abs(judged)  # > l_index: [16] acts on the axis
        if self.law == "budget":
            return self._budget_step(l_hat, direction, size, l_index, inverse_mass, command_velocity, dt)
        excess = direction * np.maximum(size - l_index, 0.0)  # excess_momentum(judged, l_index)
        active = self._gate & (excess != self._zeros)
        if not any_true(active):  # the common tick: nothing to reshape, the offset holds
            return self._holding(self._gate, active, filtered, l_hat)
        l_adj = np.where(active, excess, 0.0)
        velocity = inverse_mass.dot(l_adj)
        acceleration = -inverse_mass.dot(np.where(active, f_hat, 0.0))
        for part, limit in ((slice(0, 3), self.max_speed), (slice(3, 6), self.max_angular_speed)):
            if command_velocity is not None:
                limit = limit + _norm(command_velocity[part])
            speed = _norm(velocity[part])
            if speed > limit:
                velocity[part] *= limit / speed
                acceleration[part] = 0.0  # at the cap the retreat moves at constant speed
        self._integrate(dt, velocity)
        return new_tuple(
            ReshapingStep,
            (
                l_adj,
                self._offset,
                velocity,
                acceleration,
                self._gate,
                active,
                filtered,
                l_hat,
                True,
                self._moved,
                self._turned,
            ),
        )

    def _closed_step(self, l_hat: np.ndarray, filtered: np.ndarray) -> ReshapingStep:
        """The tick on which every gate stays closed: nothing reshapes, the offset holds; the
        compensation is L̂ (under the budget law: within the cap a limit has set)."""
        self._gate = self._latched = closed = self._closed_gates
        compensation = l_hat
        if self._froze:  # budget law: sign(L̂)·min(|L̂|, cap) as in _budget_step, as a clamp
            compensation = clip(l_hat, self._compensation_floor, self._compensation_cap)
        return self._holding(closed, closed, filtered, compensation)

    def _holding(
        self, gate: np.ndarray, active: np.ndarray, filtered: np.ndarray, compensation: np.ndarray
    ) -> ReshapingStep:
        """The result of a tick on which nothing reshapes: no L_adj, velocity or acceleration,
        the offset as it was."""
        zeros = self._zeros
        return new_tuple(
            ReshapingStep,
            (zeros, self._offset, zeros, zeros, gate, active, filtered, compensation, False,
             self._moved, self._turned),
        )

    def _integrate(self, dt: float, velocity: np.ndarray) -> None:
        """offset += dt·velocity (a new read-only array), and the flags that say whether it has
        left zero."""
        offset = self._offset + dt * velocity
        offset.setflags(write=False)
        self._offset = offset
        if not self._turned:
            self._turned = any_true(offset[3:])
        if not self._moved:
            self._moved = self._turned or any_true(offset[:3])

    def _budget_step(
        self,
        l_hat: np.ndarray,
        direction: np.ndarray,
        judged_size: np.ndarray,
        l_index: np.ndarray,
        inverse_mass: np.ndarray,
        command_velocity: np.ndarray | None,
        dt: float,
    ) -> ReshapingStep:
        """The budget law (module docstring): latch on the judged impulse (its sign
        ``direction`` and its magnitude ``judged_size`` against ``l_index``: |L| > L_index is
        |L| − L_index > 0, one operation fewer), freeze the compensation, retreat at the capped
        speed while the gate is open."""
        zeros = self._zeros
        active = (self._latched | (judged_size > l_index)) & self._gate
        self._latched = active
        any_active = any_true(active)
        if not (self._froze or any_active):  # the common tick: no limit has acted yet
            return self._holding(self._gate, active, self._f_filtered, l_hat)
        self._froze = True
        size = np.abs(l_hat)
        if any_active:
            # the cap falls to |L̂| on the latched axes, in place (the array is this reshaper's own)
            np.minimum(self._compensation_cap, size, out=self._compensation_cap, where=active)
            np.negative(self._compensation_cap, out=self._compensation_floor)
        # sign(L̂)·min(|L̂|, cap): copysign gives the same numbers in one call (min(|L̂|, cap) is 0
        # where L̂ is, and NaN where L̂ is)
        compensation = np.copysign(np.minimum(size, self._compensation_cap), l_hat)
        velocity = l_adj = zeros
        if any_active:
            velocity = np.zeros(6)
            l_adj = np.zeros(6)
            beyond = np.maximum(judged_size - l_index, 0.0)  # |L| − L_index > 0 where latched
            np.multiply(direction, beyond, out=l_adj, where=active)  # [16]
            away = inverse_mass.dot(np.where(active, direction, 0.0))
            for part, limit in ((slice(0, 3), self.max_speed), (slice(3, 6), self.max_angular_speed)):
                if command_velocity is not None:
                    limit = limit + _norm(command_velocity[part])
                size = _norm(away[part])
                if size > 0.0:
                    velocity[part] = away[part] * (limit / size)
            self._integrate(dt, velocity)
        return new_tuple(
            ReshapingStep,
            (
                l_adj,
                self._offset,
                velocity,
                zeros,
                self._gate,
                active,
                self._f_filtered,
                compensation,
                any_active,
                self._moved,
                self._turned,
            ),
        )


def predicted_impulse(
    l_hat: np.ndarray,
    f_hat: np.ndarray,
    horizon_s: float,
    l_sensor: np.ndarray | list[float] | None = None,
    f_sensor: np.ndarray | list[float] | None = None,
) -> np.ndarray:
    """The impulse the budget law judges: L̂ + horizon·F̂ per axis (6,), N*s.

    With a force sensor, ``l_sensor`` (its impulse ∫F dt, (3,)) and ``f_sensor`` (its force, (3,))
    give a second prediction on the translational axes, L_meas + horizon·F_meas; each axis takes
    the one of larger magnitude (the sensor has no observer lag; the estimate still sees contacts
    the sensor cannot, e.g. on a link). The pipeline takes L̂ + horizon·F̂ from the observer
    (``ObserverStep.l_ahead``) and the sensor's part from :func:`with_sensor_prediction`.
    """
    judged = l_hat + horizon_s * f_hat
    if l_sensor is not None and f_sensor is not None:
        with_sensor_prediction(judged, float(horizon_s), l_sensor, f_sensor)
    return judged


def with_sensor_prediction(
    judged: np.ndarray,
    horizon_s: float,
    l_sensor: np.ndarray | list[float],
    f_sensor: np.ndarray | list[float],
) -> np.ndarray:
    """``judged`` (6,), N*s, written in place on each translational axis where the sensor's
    prediction L_meas + horizon·F_meas is larger in magnitude (:func:`predicted_impulse`);
    returns it. l_sensor, f_sensor: (3,) arrays or Python floats."""
    # three axes in Python floats (the same IEEE arithmetic, a third of five numpy calls)
    estimated = judged.tolist()
    impulses = l_sensor.tolist() if isinstance(l_sensor, np.ndarray) else l_sensor
    forces = f_sensor.tolist() if isinstance(f_sensor, np.ndarray) else f_sensor
    for axis in (0, 1, 2):
        sensed = impulses[axis] + horizon_s * forces[axis]
        if abs(sensed) > abs(estimated[axis]):
            judged[axis] = sensed
    return judged

"""Which part of L̂_ext block A adds to L_ref [18] during a contact (not in the article).

Patterns II and III feed the observer's L̂_ext into L_ref. Along an axis the environment yields to
(the dummy's normal) that is the article's compensation: it removes the steady-state error. Across a
frictional contact it is integral action against stiction: while the contact sticks the TCP cannot
move, any position error stays, and L̂ grows with the friction force the arm itself builds up,
until the contact slips, the wound-up compensation overshoots and the contact sticks again on the
other side. That is a stick-slip limit cycle (hunting), the classic failure of an integrator
against Coulomb friction. Simulated, pattern II on the 0.7 N/mm dummy swings F_x by ±9.6 N at a
7 N normal force with a period of about 1.6 s, growing; the same run with friction 0 in the plant,
or with the lateral compensation masked, is steady, while ideal encoders (no quantisation) or no
rotational compensation leave the cycle as it is.

:class:`TangentialHold` therefore feeds, while the contact pushes, only the part of each L̂ increment
along the contact normal n (the direction of the low-pass-filtered contact force); the tangential
part is held at its value from before the contact. n is the direction in which the command
approached the contact when the contact began (a clamp closes along it; the contact force's own
direction is already tilted by the friction the impact builds up: 20° at 75 N/mm), or the force's
direction if the command stood still. Rotational axes are passed unchanged. Out of
contact every increment is fed, so the compensation of a modelling error (gravity, η in [23]) in free
motion is the article's. ``mode="all"`` feeds everything, as the article does.

Contact: the filtered force (first order, 5 Hz) is larger than ``contact_n`` (1 N, above the bias a
10 % model error leaves in F̂ in free motion).

The price: a tangential steady-state error that the contact holds is not removed (the article's arm
reports e_x ≈ 0.5 mm, e_y ≈ −1 mm in pattern II anyway), and a push along the surface is limited by
the PD alone, as in pattern I.
"""

from __future__ import annotations

import math

import numpy as np

from crane_hil.control.params import COMPENSATION_MODES
from crane_hil.control.smallops import constant

MODES = COMPENSATION_MODES


class TangentialHold:
    """The tangential hold of the compensation at loop period ``dt`` (s).

    mode: "normal" (the hold) | "all" (the article). filter_hz: cut-off of the first-order filter on
    the contact force, Hz. contact_n: the filtered force magnitude above which the contact pushes, N.
    """

    def __init__(
        self, dt: float, mode: str = "normal", filter_hz: float = 5.0, contact_n: float = 1.0
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown compensation mode {mode!r}; known: {', '.join(MODES)}")
        self.mode = mode
        self.contact_n = float(contact_n)
        self.dt = float(dt)
        self.filter_hz = float(filter_hz)
        self._alpha = constant(1.0 - math.exp(-2.0 * math.pi * filter_hz * dt))
        #: the filter's weight per period, 1 − exp(−2π·filter_hz·dt)
        self.filter_weight = float(self._alpha)
        self.reset()

    def reset(self) -> None:
        """Nothing fed yet, filter at 0 N."""
        self._previous = np.zeros(6)
        # the tangential part of the increments held back in contact, (6,) with zero rotational
        # axes; None until the first contact (everything fed so far: what is fed is the input)
        self._held: np.ndarray | None = None
        self._force = np.zeros(3)
        self.in_contact = False
        self.normal = np.zeros(3)
        # the part of a 6-D increment held back: (I − n nᵀ) on the translational axes, 0 on the
        # rotational ones, (6, 6)
        self._tangential = np.zeros((6, 6))

    def step(
        self,
        compensation: np.ndarray,
        force: np.ndarray,
        approach: np.ndarray | None = None,
        dt: float | None = None,
        filtered: np.ndarray | None = None,
    ) -> np.ndarray:
        """Take the compensation block A would add (6,), N*s, the contact force (3,), N (the
        estimate F̂_ext or the sensor's, robot on environment) and the command's velocity (3,),
        m/s; return what block A adds (6,): ``compensation`` itself until a contact has held a
        tangential part back. dt: s since the previous step (default the period;
        the force filter integrates over it, so a skipped tick does not slow it down).

        filtered: ``force`` already through this low-pass (the same input since the reset, the
        same ``filter_weight``: the reshaping's filter of the same force, in pattern III), (3,),
        N; it then becomes this filter's state instead of the filter running a second time."""
        if self.mode == "all":
            return compensation
        if filtered is None:
            alpha = (
                self._alpha
                if dt is None or dt == self.dt
                else 1.0 - math.exp(-2.0 * math.pi * self.filter_hz * dt)
            )
            filtered = self._force + alpha * (force - self._force)
        self._force = filtered
        size = math.sqrt(filtered.dot(filtered))
        if size > self.contact_n and not self.in_contact:
            speed = 0.0 if approach is None else math.sqrt(approach.dot(approach))
            # the direction the command approached the contact in (a clamp closes along it; the
            # force's own direction is tilted by the friction the impact already built up), or
            # the force's direction when the command stood still
            self.normal = approach / speed if speed > 1e-3 else self._force / size
            self._tangential[:3, :3] = np.eye(3) - np.outer(self.normal, self.normal)
        self.in_contact = size > self.contact_n
        # what is fed is the compensation less the tangential parts held since the reset
        if self.in_contact:
            across = self._tangential.dot(compensation - self._previous)
            self._held = across if self._held is None else self._held + across
        self._previous = compensation.copy()
        return compensation if self._held is None else compensation - self._held

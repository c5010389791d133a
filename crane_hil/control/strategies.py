"""Contact-safety strategies: the article's patterns and the baselines the field uses, by name.

``control.strategy`` (``--controller``) picks one; every strategy runs the article's momentum
controller (block A, :mod:`~crane_hil.control.controller`) and differs in what watches the contact
and what it does then. The observer (block B) runs in all of them, so L̂_ext is recorded everywhere.

=================  =======  ===========================================================================
strategy           pattern  what it is
=================  =======  ===========================================================================
``pattern-I``      I        the article's pattern I: block A only
``pattern-II``     II       pattern II: A + B, L̂_ext fed into L_ref [18]
``none``           II       pattern II with the force cap off: no contact-safety layer at all, only the
                            supervisor's hardware limits. The force cap acts through the reshaping, so
                            today ``none`` and ``pattern-II`` run the same; ``none`` names the baseline
``article``        III      A + B + C: the momentum limit L_index alone (force cap off)
``article+cap``    III      the momentum limit and the force cap ``safety.force_cap`` (the article's
                            Section VI future work; 140 N by default, ISO/TS 15066's hand)
``residual-stop``  II       De Luca-Mattone generalized-momentum residual (:mod:`.residual`), any joint
                            |r_i| > ``baseline.residual_threshold`` -> hold the pose of detection
``residual-reflex`` II      the same detection -> retreat ``baseline.retreat_distance`` along the
                            estimated contact force at ``baseline.retreat_speed``, then hold there
``force-stop``     II       the sensor's |F_meas| > ``baseline.force_threshold`` -> hold the pose
=================  =======  ===========================================================================

Sources. The residual and the stop/reflex reactions: Haddadin, Albu-Schäffer, De Luca and Hirzinger,
"Collision detection and reaction: a contribution to safe physical human-robot interaction", IROS
2008 (a stop keeps a clamped hand clamped; a reflex releases it). The force threshold: power and
force limiting in the manner of ISO/TS 15066 (a measured contact force over a limit stops the robot).
Gains and thresholds, with their reasons, are in ``config/default.toml`` ``[baseline]``.

"Hold" here is the controller holding the pose the arm had when the contact was detected (zero
velocity and acceleration reference): a controlled stop with power kept (IEC 60204-1 category 2).
Against a stiff contact the controller then keeps pressing with the force of that instant; that
is the point of the comparison. Detection latches: once it has acted the strategy does not re-arm.

``"auto"`` follows ``control.pattern``: I -> ``pattern-I``, II -> ``pattern-II``, III ->
``article+cap`` (what pattern III did before strategies existed).
"""

from __future__ import annotations

__all__ = ["PATTERN_STRATEGY", "STRATEGIES", "ContactReaction", "Strategy", "resolve_strategy"]


import math

import numpy as np

from crane_hil.control.params import PATTERN_STRATEGY, STRATEGIES, Strategy, resolve_strategy
from crane_hil.control.residual import MomentumResidual
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms

# the table lives in control.params (configuration checks names against it); re-exported here


class ContactReaction:
    """A baseline's detector and reaction: watches the contact, and once it trips replaces the
    command by a hold (or a retreat, then a hold) at the pose of detection.

    strategy: a :class:`Strategy` with a detector. residual_gain K_O (1/s) and residual_threshold
    (N*m, on any joint) for the residual; force_threshold (N, on |F_meas|) for the force detector;
    retreat_distance (m) and retreat_speed (m/s) for the retreat. dt: loop period, s.
    """

    def __init__(
        self,
        strategy: Strategy,
        dt: float,
        residual_gain: float,
        residual_threshold: float,
        force_threshold: float,
        retreat_distance: float,
        retreat_speed: float,
    ) -> None:
        if strategy.detector not in ("residual", "force") or strategy.reaction not in ("hold", "retreat"):
            raise ValueError(f"strategy {strategy.name!r} has no baseline detector and reaction")
        self.strategy = strategy
        self.dt = float(dt)
        self.residual = MomentumResidual(residual_gain, dt)
        self.residual_threshold = float(residual_threshold)
        self.force_threshold = float(force_threshold)
        self.retreat_distance = float(retreat_distance)
        self.retreat_speed = float(retreat_speed)
        self._zeros6 = np.zeros(6)
        self._zeros6.setflags(write=False)
        self.reset_state()

    def reset_state(self) -> None:
        self.detected = False
        self.since_detection = 0.0  # s of reaction, over the real intervals
        self._hold: TaskCommand | None = None
        self._direction = np.zeros(3)

    def reset(self, terms: RobotTerms, dq: np.ndarray) -> None:
        """Start a run at the state of ``terms`` with joint velocities dq (rad/s, (7,))."""
        self.residual.reset(terms.mass @ dq)
        self.reset_state()

    def step(
        self,
        terms: RobotTerms,
        dq: np.ndarray,
        command: TaskCommand,
        f_measured: np.ndarray | None,
        dt: float | None = None,
    ) -> TaskCommand:
        """Update the detector at this tick's state; return the command to track (``command``
        itself until detection). f_measured: sensor force (3,), N, base frame, or None. dt: s
        since the previous step (default the period): the residual and the retreat integrate
        over it, so skipped ticks neither slow the retreat down nor bias the residual."""
        if dt is None:
            dt = self.dt
        r = self.residual.step(terms.mass, terms.coriolis, terms.gravity, dq, dt)
        if not self.detected and self._tripped(r, f_measured):
            self.detected = True
            self._hold = TaskCommand(terms.position.copy(), terms.rotation.copy(), self._zeros6, self._zeros6)
            self._direction = self._away_from_contact(terms, r, command)
        if not self.detected:
            return command
        self.since_detection += dt  # the first reaction tick counts one interval, as before
        if self.strategy.reaction == "hold":
            return self._hold
        travelled = min(self.retreat_speed * self.since_detection, self.retreat_distance)
        moving = travelled < self.retreat_distance
        velocity = np.zeros(6)
        if moving:
            velocity[:3] = self._direction * self.retreat_speed
        return TaskCommand(
            self._hold.position + self._direction * travelled, self._hold.rotation, velocity, self._zeros6
        )

    def held(self, tau: np.ndarray) -> None:
        """The torque (N*m, (7,)) written for the next period (the residual integrates it)."""
        self.residual.held(tau)

    def _tripped(self, r: np.ndarray, f_measured: np.ndarray | None) -> bool:
        if self.strategy.detector == "residual":
            # max |r_i| in Python floats first; numpy's rule (a NaN never trips) decides a trip
            if max(map(abs, r.tolist())) <= self.residual_threshold:
                return False
            return bool(np.abs(r).max() > self.residual_threshold)
        if f_measured is None:
            return False
        f = np.asarray(f_measured, dtype=float)  # |F| as np.linalg.norm's sqrt(F.F), unwrapped
        return math.sqrt(f.dot(f)) > self.force_threshold

    @staticmethod
    def _away_from_contact(terms: RobotTerms, r: np.ndarray, command: TaskCommand) -> np.ndarray:
        """Unit vector (3,) of the contact force on the robot, F = (Jᵀ)⁺ r; the reverse of the
        commanded motion when the estimate has no translational part."""
        wrench = np.linalg.lstsq(terms.jacobian.T, r, rcond=None)[0]
        for vector in (wrench[:3], -np.asarray(command.velocity[:3], dtype=float)):
            norm = float(np.linalg.norm(vector))
            if norm > 1e-9:
                return vector / norm
        return np.array([0.0, 0.0, 1.0])

"""What the motors get after the supervisor stops a run: the reactions, their IEC 60204-1 stop
categories (:mod:`crane_hil.runtime.stopping`) and the hold's damping law.

========== ===================================================== =====================================
reaction   what the motors get                                    used when
========== ===================================================== =====================================
hold (2)   gravity compensation + joint velocity damping          the bus works and the arm must stop
                                                                  where it is: joint near a limit, joint
                                                                  too fast, the reshaped command out of
                                                                  its bounds, supply voltage or
                                                                  temperature out of range, a Bus
                                                                  Watchdog trip (current control is
                                                                  restarted first: the arm fell limp),
                                                                  a motor hardware error (that servo
                                                                  cut its own torque; the other six
                                                                  hold, it stays off until a reboot)
release(2) gravity compensation only (the arm can be pushed)      the bus works but the contact cannot
                                                                  be judged or is too hard: a host
                                                                  freeze past max_state_age, force
                                                                  sensor stale/silent/saturated, goal
                                                                  current saturated for a streak
torque-off goal current 0, torque off: the arm falls (the Bus    the bus or the model cannot be
(0)        Watchdog is the last line if even that write is lost)  trusted: no state past max_state_age,
                                                                  the port gone, NaN/inf
========== ===================================================== =====================================

*hold* and *release* last ``safety.reaction_hold_s`` each; then the controlled stop backs off from
the contact and hands the arm to the servos' own position control (category 2: the arm is held).
The recorded names are the enum's values ("hold", "release", "torque-off").
"""

from __future__ import annotations

import enum

import numpy as np

from crane_hil.model.terms import RobotTerms

#: the hold's joint damping per unit of joint inertia, 1/s: each joint's velocity decays with a
#: ~20 rad/s bandwidth (M_ii · 20 N*m*s/rad), fast against the arm's motion, slow against the loop
HOLD_DAMPING_BANDWIDTH = 20.0


class Reaction(enum.StrEnum):
    """How a stopped run leaves the motors; a ``str`` whose value is the recorded name."""

    HOLD = "hold"
    RELEASE = "release"
    TORQUE_OFF = "torque-off"

    @property
    def stop_category(self) -> int:
        """IEC 60204-1: 2 = controlled stop, power kept (the servos hold the arm); 0 = power cut
        at once (the arm falls)."""
        return STOP_CATEGORY[self]


#: the stop category each reaction ends in (see :attr:`Reaction.stop_category`)
STOP_CATEGORY = {Reaction.HOLD: 2, Reaction.RELEASE: 2, Reaction.TORQUE_OFF: 0}


def reaction_torque(reaction: Reaction, terms: RobotTerms, dq: np.ndarray) -> np.ndarray:
    """Joint torque (7,), N*m, for a hold (gravity + damping) or a release (gravity only) at the
    state the terms were computed at; dq (7,) rad/s."""
    tau = np.array(terms.gravity, dtype=float)
    if reaction is Reaction.HOLD:
        tau -= np.diag(terms.mass) * HOLD_DAMPING_BANDWIDTH * np.asarray(dq)
    return tau

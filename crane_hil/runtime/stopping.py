"""How a run stops, by IEC 60204-1 stop category, and the arm's end state.

* **Category 0**, power cut at once: goal current 0 and torque off (``ArmBus.close``). The
  CRANE-X7's gears are back-drivable, so **the arm falls**. Kept only where there is no choice: a
  bus that does not answer, non-finite values (nothing can be trusted to command), ``park off``.
* **Category 1**, controlled stop, then power cut: none in crane-hil. Cutting the power of a held
  arm drops it wherever it stands; that is a person's act (``park off --yes``, the supply switch).
* **Category 2**, controlled stop, power kept: every stop whose bus still works (the run's end,
  Ctrl-C, SIGTERM, the hold and release reactions, and ``park rest``, which carries the arm slowly
  to the upright rest posture and holds it there: a balance point, not a support).
  :class:`ControlledStop` first leaves the contact (it never moves toward it): what the reshaping
  already retreated is kept, and if the last contact force was above ``stop.contact_force_n`` the
  tool backs off ``stop.backoff_m`` against that force, in current mode, with gravity compensation
  and a joint-space PD on the way; then it hands the arm to the servos' own position control
  holding the present posture (:meth:`~crane_hil.transport.base.ArmBus.hold_position`): soft
  (factory gains, Goal Current a little above the gravity load, so a person can push it away),
  without sagging (the goal is droop-compensated by the gravity load), with the Bus Watchdog
  armed: a host that dies later leaves the servos braking, i.e. holding, not limp. A motor
  hardware error (the servo cut its own torque) is such a stop too: the bus answers for the
  others, so they back off and hold, and the faulted motor is left as its servo put it, torque off
  until a reboot (the operator's business, not the stop's); :attr:`StopReport.limp_joints` names
  it. One found by the end-of-run stop (after the loop's last look) makes the run a safety stop
  all the same.

The start-up is no exception: from the moment a Torque Enable = 1 has been sent (its read back may
fail, the write may have landed all the same) the motors may carry the arm, so a signal or an
error there is a category-2 stop holding the arm where it is (a torque-on that a motor in hardware
error refuses: the others are held, it is named). Before that nothing of the run has powered the
arm: nothing is cut, and the end state is ``"untouched"`` (a limp arm stays as it was; one a
previous run left held stays held).

Category 2 is not an emergency stop (IEC 60204-1 allows only 0 or 1 there): the lab's emergency
stop must cut the servos' supply, and then the arm falls.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crane_hil.clock import Clock
from crane_hil.config.schema import StopConfig
from crane_hil.errors import SafetyFault, TransportError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import ArmProfile
from crane_hil.transport.base import ArmBus, ArmState, PositionHold

CATEGORY_0, CATEGORY_1, CATEGORY_2 = 0, 1, 2
#: joint-space PD of the back-off: bandwidth, rad/s, and damping ratio, per joint from diag(M)
BACKOFF_BANDWIDTH = 25.0
BACKOFF_DAMPING_RATIO = 0.7
#: how long the back-off's end point is held before the hand-over, s
BACKOFF_SETTLE_S = 0.1
#: reads in a row that may fail during a stop before it gives up on the bus. A stop whose bus
#: still works must not drop the arm for one late reply (a loaded host, a busy emulator); a tick
#: whose read failed writes nothing (the previous command, gravity compensation, stays for those
#: few periods, well inside the Bus Watchdog's 100 ms)
STOP_READ_ATTEMPTS = 5
#: a held arm must reach a commanded posture within this, rad, and be this still, rad/s, to count
#: as arrived (a rest posture with zero gravity torque holds without torque only when reached at
#: rest)
ARRIVED_RAD = np.deg2rad(1.0)
SETTLED_RAD_S = 0.01


@dataclass(frozen=True)
class StopReport:
    """What a controlled stop did: category, end state ("held" | "limp" | "untouched": the
    start-up ended before any torque came on, the arm is as the run found it), back-off distance (m),
    the torque-off window of the hand-over (s, None where unknown), if it failed, why, the
    motors whose Bus Watchdog had tripped before the hand-over (the arm was limp until then), and
    the joints a held arm does not hold (``limp_joints``, e.g. ("J5",): their motors report a
    hardware error, torque off until a reboot; "held" is then true of the others)."""

    category: int
    end_state: str
    backoff_m: float = 0.0
    switch_s: float | None = None
    error: str | None = None
    watchdog_tripped: tuple[int, ...] = ()
    limp_joints: tuple[str, ...] = ()


def limp_joint_names(bus: ArmBus) -> tuple[str, ...]:
    """The joints the bus's last hold left limp (motors in hardware error), as "J1".."J7"."""
    return tuple(f"J{i + 1}" for i in bus.limp_joints)


def read_state(bus: ArmBus, attempts: int = STOP_READ_ATTEMPTS) -> ArmState:
    """``bus.read_state()``, tried up to ``attempts`` times in a row (see
    :data:`STOP_READ_ATTEMPTS`); raises the last failure."""
    for k in range(attempts):
        try:
            return bus.read_state()
        except TransportError:
            if k == attempts - 1:
                raise
    raise AssertionError("unreachable")


def hold_for(
    model: RobotModel,
    profile: ArmProfile,
    cfg: StopConfig,
    q: np.ndarray,
    path: np.ndarray | None = None,
    speed_rad_s: float = 0.0,
) -> PositionHold:
    """The :class:`PositionHold` of posture ``q``: Goal Current = scale x the largest gravity
    current on ``path`` (postures (n, 7), default just ``q``) + margin; droop compensated by the
    gravity torque at ``q``."""
    postures = np.atleast_2d(q if path is None else path)
    zero = np.zeros(len(q))
    gravity_current = np.max(
        [np.abs(model.terms(p, zero).gravity) / profile.torque_constants for p in postures], axis=0
    )
    limit = np.minimum(cfg.current_scale * gravity_current + cfg.current_margin_a, profile.current_limits)
    return PositionHold(
        q=q,
        current_limit=limit,
        p_gain=cfg.p_gain,
        i_gain=cfg.i_gain,
        d_gain=cfg.d_gain,
        profile_velocity=speed_rad_s,
        torque=model.terms(q, zero).gravity,
    )


class ControlledStop:
    """Category-2 stop of a bus that still works: back off from the contact, then hold.

    record(state, tau, amps): called for every tick of the back-off (the run's recorder).
    """

    def __init__(
        self,
        bus: ArmBus,
        model: RobotModel,
        profile: ArmProfile,
        clock: Clock,
        period: float,
        cfg: StopConfig,
        record: Callable[[ArmState, np.ndarray, np.ndarray], None] | None = None,
    ) -> None:
        self.bus, self.model, self.profile, self.clock = bus, model, profile, clock
        self.period = float(period)
        self.cfg = cfg
        self.record = record

    def run(self, contact_force: np.ndarray | None) -> StopReport:
        """Back off against ``contact_force`` (the force the robot last exerted, N, base frame,
        None if unknown) if it is above the threshold, then hand over. Raises what the bus raises
        (the caller then cuts the power: category 0)."""
        moved = 0.0
        force = None if contact_force is None else np.asarray(contact_force, dtype=float)[:3]
        servo_backoff = None
        if (
            force is not None
            and np.all(np.isfinite(force))
            and self.cfg.backoff_m > 0
            and np.linalg.norm(force) > self.cfg.contact_force_n
        ):
            direction = -force / np.linalg.norm(force)
            if self.bus.poll_watchdog():  # the motors refuse goal currents: hand over first
                servo_backoff = direction
            else:
                try:
                    moved = self.back_off(direction)
                except TransportError:
                    # replies too late for the host's own back-off (a loaded host), or a watchdog
                    # trip found meanwhile: hand over where it is, then let the servos back off
                    # (they need no host timing)
                    servo_backoff = direction
        with self.bus.patient():  # the hand-over may wait: no period to keep from here on
            state = read_state(self.bus)
            self._check(state)
            self.bus.hold_position(hold_for(self.model, self.profile, self.cfg, state.q))
        modes = getattr(self.bus, "modes", None)
        switch = getattr(modes, "last_switch_s", None)
        tripped = tuple(getattr(modes, "tripped_at_hand_over", ()))
        if servo_backoff is not None:
            moved = self._servo_back_off(state.q, servo_backoff)
        return StopReport(CATEGORY_2, "held", backoff_m=moved, switch_s=switch,
                          watchdog_tripped=tripped, limp_joints=limp_joint_names(self.bus))

    def _servo_back_off(self, q: np.ndarray, direction: np.ndarray) -> float:
        """The back-off by the servos' own position control (the arm already held): the goal
        moves to the backed-off posture at the back-off speed. A failure leaves it held where it
        is. Returns how far the tool moved, m."""
        model, cfg = self.model, self.cfg
        x0 = model.fk(q)[0]
        dq = np.linalg.pinv(model.jacobian(q)) @ np.concatenate([cfg.backoff_m * direction, np.zeros(3)])
        speed = float(np.max(np.abs(dq))) / (cfg.backoff_m / cfg.backoff_speed)
        with contextlib.suppress(TransportError, SafetyFault):
            reached = move_held(
                self.bus, model, self.profile, self.clock, cfg, q + dq, max(speed, 1e-3), poll_s=self.period
            )
            return float(np.linalg.norm(model.fk(reached)[0] - x0))
        return 0.0

    def back_off(self, direction: np.ndarray) -> float:
        """Move the tool ``backoff_m`` along the unit vector ``direction`` (orientation kept) at
        ``backoff_speed``, in current mode; returns the distance the tool actually moved, m."""
        bus, model, cfg = self.bus, self.model, self.cfg
        state = read_state(bus)
        self._check(state)
        q0 = np.array(state.q)
        x0 = model.fk(q0)[0]
        twist = np.concatenate([cfg.backoff_m * direction, np.zeros(3)])
        dq_total = np.linalg.pinv(model.jacobian(q0)) @ twist
        duration = cfg.backoff_m / cfg.backoff_speed
        m_diag = np.diag(model.terms(q0, np.zeros(len(q0))).mass)
        kp = m_diag * BACKOFF_BANDWIDTH**2
        kd = m_diag * 2.0 * BACKOFF_DAMPING_RATIO * BACKOFF_BANDWIDTH
        start = self.clock.now()
        ticks = int(np.ceil((duration + BACKOFF_SETTLE_S) / self.period))
        for k in range(ticks):
            self.clock.sleep_until(start + (k + 1) * self.period)
            state = read_state(bus)
            self._check(state)
            s = min(1.0, (k + 1) * self.period / duration)
            s = s * s * (3.0 - 2.0 * s)  # smooth start and end
            q_ref = q0 + s * dq_total
            terms = model.terms(state.q, state.dq)
            tau = terms.gravity + kp * (q_ref - state.q) - kd * np.asarray(state.dq)
            amps, _ = self.profile.torque_to_current(tau)
            bus.write_currents(amps)
            if self.record is not None:
                self.record(state, tau, amps)
        return float(np.linalg.norm(model.fk(state.q)[0] - x0))

    @staticmethod
    def _check(state: ArmState) -> None:
        if not (np.isfinite(state.q).all() and np.isfinite(state.dq).all()):
            raise SafetyFault("non-finite joint state during the controlled stop")


def move_held(
    bus: ArmBus,
    model: RobotModel,
    profile: ArmProfile,
    clock: Clock,
    cfg: StopConfig,
    q_goal: np.ndarray,
    speed_rad_s: float,
    poll_s: float = 0.02,
) -> np.ndarray:
    """Let the servos carry a held arm to ``q_goal`` at ``speed_rad_s`` (Profile Velocity) and
    wait, reading the arm every ``poll_s`` of ``clock`` (a run passes its period: a stepped
    emulator steps its plant once per read), until every joint is within :data:`ARRIVED_RAD` and
    still; returns the posture reached. Raises SafetyFault if it does not arrive within 1.5 x
    the planned time + 2 s."""
    # no control period to keep: the reads wait for a reply however slow (a loaded host's, a
    # freeze's), as a stop's do, instead of the loop's one-period bound
    with bus.patient():
        return _move_held(bus, model, profile, clock, cfg, q_goal, speed_rad_s, poll_s)


def _move_held(bus: ArmBus, model: RobotModel, profile: ArmProfile, clock: Clock, cfg: StopConfig,
               q_goal: np.ndarray, speed_rad_s: float, poll_s: float) -> np.ndarray:
    q0 = read_state(bus).q
    path = np.linspace(q0, q_goal, 8)
    bus.hold_position(
        hold_for(model, profile, cfg, np.asarray(q_goal, dtype=float), path=path, speed_rad_s=speed_rad_s)
    )
    planned = float(np.max(np.abs(np.asarray(q_goal) - q0))) / speed_rad_s
    deadline = clock.now() + 1.5 * planned + 2.0
    while True:
        clock.sleep_until(clock.now() + poll_s)
        state = read_state(bus)
        q = state.q
        if np.max(np.abs(q - q_goal)) < ARRIVED_RAD and np.max(np.abs(state.dq)) < SETTLED_RAD_S:
            return q
        if clock.now() > deadline:
            worst = int(np.argmax(np.abs(q - q_goal)))
            raise SafetyFault(
                f"the servos did not bring J{worst + 1} to {np.rad2deg(q_goal[worst]):.1f} deg "
                f"(it is at {np.rad2deg(q[worst]):.1f} deg after {1.5 * planned + 2.0:.1f} s)"
            )

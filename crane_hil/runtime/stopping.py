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
  So is a motor that stops answering while the others answer (one silent motor makes every group
  read fail): where the group read fails, the stop reads the motors one by one
  (:func:`read_for_stop`). One that answers is enough for a category-2 stop: those that answer
  are held at their present posture; a silent one, which may still hear the bus (a reply lost
  on a damaged line, a motor whose replies come garbled or late), gets the same hold in the
  same Sync Writes (they have no reply to lose) with its posture from the loop's last good
  state, if that is at most :data:`SILENT_GOAL_STATE_AGES` state-age limits old; its hold
  cannot be confirmed. With an older one it gets nothing (no torque off either): it keeps its
  last Goal Current until its Bus Watchdog stops it once the driver has gone (limp).
  :attr:`StopReport.silent_joints` names them. If the hand was pressed (the last contact force
  above ``stop.contact_force_n``) and every silent motor was sent its hold, the answering joints
  then back off by the servos alone (:func:`backoff_step`: the silent joints kept still, the
  orientation given up if six joints cannot keep it), read one by one, so that a hand clamped
  when a motor went silent is not left pressed under the held tool.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from crane_hil.clock import Clock
from crane_hil.config.schema import StopConfig
from crane_hil.errors import PortError, SafetyFault, TransportError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import ArmProfile
from crane_hil.transport.base import N_JOINTS, ArmBus, ArmState, PositionHold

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
#: a silent motor's hold goes out only if the loop's last good state, its goal, is at most this
#: many state-age limits (safety.max_state_age) old when the hand-over starts. One limit is what
#: the loop tolerates blind before it stops, so a stop for a silent motor always begins with a
#: state just past it; the second is for the stop to find which motor is silent (each motor's
#: read, retried) and hand over: against the emulator on the wall clock (2 ms, pty timeouts of
#: 4.4 ms) the hand-over started 134 ms after the last good state, J3 or J7 silent; in lock-step
#: no clock time passes in the stop. Meanwhile that motor drives the loop's last Goal Current, as
#: every motor does through a blind interval: at the clamping runs' joint speeds (1.05 rad/s at
#: most, J4 in pattern III) its joint is then within 10 deg of that state, the hold's largest step
SILENT_GOAL_STATE_AGES = 2.0
#: a back-off without some joints (:func:`backoff_step`): directions the others move the tool
#: less than this fraction of their best are left out of the solve (the pseudo-inverse's rtol),
#: the tool must come within this fraction of the back-off distance of the point it should
#: reach, and no joint may move more than this, rad
BACKOFF_RTOL = 1e-2
BACKOFF_REACH = 0.25
BACKOFF_MAX_JOINT_RAD = np.deg2rad(30.0)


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
    #: the joints whose motors did not answer the stop (e.g. ("J3",)): "held" is true of the
    #: others; each was sent the hold without a reply to confirm it, but those of ``left_alone``
    silent_joints: tuple[str, ...] = ()
    #: the silent joints that were sent nothing: no posture recent enough to hold them at
    #: (:data:`SILENT_GOAL_STATE_AGES`); they keep their last Goal Current until their Bus
    #: Watchdog stops them, limp
    left_alone: tuple[str, ...] = ()


def joint_names(joints: Sequence[int]) -> tuple[str, ...]:
    """Joint indices (J1 = 0) as "J1".."J7"."""
    return tuple(f"J{i + 1}" for i in joints)


def limp_joint_names(bus: ArmBus) -> tuple[str, ...]:
    """The joints the bus's last hold left limp (motors in hardware error), as "J1".."J7"."""
    return joint_names(bus.limp_joints)


@dataclass(frozen=True)
class StopState:
    """The arm as a stop reads it: in one group read, or, where that fails, motor by motor.

    q, dq: rad, rad/s (7,), NaN for a joint whose motor did not answer; hardware_error: Hardware
    Error Status per joint (0 where not known); silent: the joints (indices, J1 = 0) whose motors
    did not answer (empty when the group read worked).
    """

    q: np.ndarray
    dq: np.ndarray
    hardware_error: tuple[int, ...]
    silent: tuple[int, ...] = ()

    @classmethod
    def of(cls, state: ArmState) -> StopState:
        """Every motor answered: ``state`` (an :class:`ArmState` of the group read)."""
        return cls(state.q, state.dq, state.hardware_error)

    @property
    def answering(self) -> tuple[int, ...]:
        """The joints whose motors answered."""
        return tuple(i for i in range(N_JOINTS) if i not in self.silent)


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


def read_each_motor(bus: ArmBus, attempts: int = STOP_READ_ATTEMPTS,
                    known_silent: Sequence[int] = ()) -> StopState:
    """Every motor alone (:meth:`ArmBus.read_motor`), each tried up to ``attempts`` times in a
    row, as :func:`read_state` tries the group read: which motors answer, and where they are.
    ``known_silent``: joints a read has just found silent, not asked again (silent here too).
    Raises the last failure if none answers, and a PortError (the port has gone) at once."""
    q, dq = np.full(N_JOINTS, np.nan), np.full(N_JOINTS, np.nan)
    errors = [0] * N_JOINTS
    silent: list[int] = []
    failure: TransportError | None = None
    for i in range(N_JOINTS):
        if i in known_silent:
            silent.append(i)
            continue
        reading = None
        for _ in range(attempts):
            try:
                reading = bus.read_motor(i)
                break
            except PortError:
                raise
            except TransportError as exc:
                failure = exc
        if reading is None:
            silent.append(i)
            continue
        q[i], dq[i], errors[i] = reading.q, reading.dq, reading.hardware_error
    if len(silent) == N_JOINTS:
        raise failure or TransportError("no motor to read: every one is known silent")
    for array in (q, dq):
        array.setflags(write=False)
    return StopState(q, dq, tuple(errors), tuple(silent))


def read_for_stop(bus: ArmBus, attempts: int = STOP_READ_ATTEMPTS) -> StopState:
    """The arm for a stop: the group read (:func:`read_state`); where it keeps failing, each
    motor alone (:func:`read_each_motor`), so that one silent motor does not hide the others.
    Raises a PortError (the port has gone) at once, and the last failure if no motor answers."""
    try:
        return StopState.of(read_state(bus, attempts))
    except PortError:
        raise
    except TransportError:
        return read_each_motor(bus, attempts)


def backoff_step(jacobian: np.ndarray, twist: np.ndarray, still: Sequence[int] = ()) -> np.ndarray | None:
    """The joint step (rad, (7,)) that moves the tool by ``twist`` ((6,): m then rad, base
    frame) at the posture of ``jacobian`` ((6, 7)): the least-squares step of all joints, or, with
    joints kept ``still`` (silent motors: held at their last posture), the step of the others,
    which give up the orientation where they cannot keep it too. None if they cannot move the
    tool that way (:data:`BACKOFF_RTOL`, :data:`BACKOFF_REACH`, :data:`BACKOFF_MAX_JOINT_RAD`)."""
    if not still:
        return np.linalg.pinv(jacobian) @ twist
    movable = np.array(jacobian, dtype=float)
    movable[:, list(still)] = 0.0  # the least-norm step then leaves those joints where they are
    reach = BACKOFF_REACH * float(np.linalg.norm(twist[:3]))
    for rows in (slice(None), slice(0, 3)):  # the whole twist, then the translation alone
        step = np.linalg.pinv(movable[rows], rtol=BACKOFF_RTOL) @ twist[rows]
        step[list(still)] = 0.0  # exactly (the SVD leaves rounding there)
        if (np.linalg.norm(movable[:3] @ step - twist[:3]) <= reach
                and np.max(np.abs(step)) <= BACKOFF_MAX_JOINT_RAD):
            return step
    return None


def hold_for(
    model: RobotModel,
    profile: ArmProfile,
    cfg: StopConfig,
    q: np.ndarray,
    path: np.ndarray | None = None,
    speed_rad_s: float = 0.0,
    unconfirmed: Sequence[int] = (),
    left_alone: Sequence[int] = (),
) -> PositionHold:
    """The :class:`PositionHold` of posture ``q``: Goal Current = scale x the largest gravity
    current on ``path`` (postures (n, 7), default just ``q``) + margin; droop compensated by the
    gravity torque at ``q``. ``unconfirmed``, ``left_alone``: the joints of silent motors (see
    :class:`PositionHold`)."""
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
        unconfirmed=tuple(unconfirmed),
        left_alone=tuple(left_alone),
    )


class ControlledStop:
    """Category-2 stop of a bus that still works: back off from the contact, then hold.

    record(state, tau, amps): called for every tick of the back-off (the run's recorder).
    last_state, last_state_at: the loop's last good state and when it was read (s on ``clock``),
    the posture a silent motor is held at; silent_max_age: how old that state may be when the
    hold is sent, s (:data:`SILENT_GOAL_STATE_AGES` x the run's max_state_age; 0: never);
    found: what a read just before the stop found (:func:`read_for_stop`), if it had to read
    motor by motor: with silent motors there the stop holds the others at once.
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
        last_state: ArmState | None = None,
        last_state_at: float | None = None,
        silent_max_age: float = 0.0,
        found: StopState | None = None,
    ) -> None:
        self.bus, self.model, self.profile, self.clock = bus, model, profile, clock
        self.period = float(period)
        self.cfg = cfg
        self.record = record
        self.last_state, self.last_state_at = last_state, last_state_at
        self.silent_max_age = float(silent_max_age)
        self.found = found

    def run(self, contact_force: np.ndarray | None) -> StopReport:
        """Back off against ``contact_force`` (the force the robot last exerted, N, base frame,
        None if unknown) if it is above the threshold, then hand over; where motors do not
        answer, hold the others where they are (see the module docstring). Raises what the bus
        raises (the caller then cuts the power: category 0)."""
        direction = self._backoff_direction(contact_force)
        if self.found is not None and self.found.silent:
            with self.bus.patient():
                return self._hold_answering(self.found, direction)
        moved = 0.0
        servo_backoff = None
        if direction is not None:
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
            state = read_for_stop(self.bus)
            if state.silent:  # the others hold, then back off by the servos if still due
                return self._hold_answering(state, servo_backoff)
            self._check(state)
            self.bus.hold_position(hold_for(self.model, self.profile, self.cfg, state.q))
        switch, tripped = self._hand_over_figures()
        if servo_backoff is not None:
            moved = self._servo_back_off(state.q, servo_backoff)
        return StopReport(CATEGORY_2, "held", backoff_m=moved, switch_s=switch,
                          watchdog_tripped=tripped, limp_joints=limp_joint_names(self.bus))

    def _backoff_direction(self, contact_force: np.ndarray | None) -> np.ndarray | None:
        """The unit vector the tool backs off along (against the force it last exerted), or
        None if no back-off is due (no finite force above ``stop.contact_force_n``, or
        ``stop.backoff_m`` 0)."""
        if contact_force is None or self.cfg.backoff_m <= 0:
            return None
        force = np.asarray(contact_force, dtype=float)[:3]
        magnitude = float(np.linalg.norm(force))
        if not np.isfinite(magnitude) or magnitude <= self.cfg.contact_force_n:
            return None
        return -force / magnitude

    def _hand_over_figures(self) -> tuple[float | None, tuple[int, ...]]:
        """The last hand-over's torque-off window (s, None where unknown) and the IDs whose Bus
        Watchdog it found tripped."""
        modes = getattr(self.bus, "modes", None)
        return getattr(modes, "last_switch_s", None), tuple(getattr(modes, "tripped_at_hand_over", ()))

    def _hold_answering(self, found: StopState, direction: np.ndarray | None) -> StopReport:
        """Hold the motors that answer at their posture in ``found``; send each silent one the
        same hold at its posture in the loop's last good state if that is recent enough, else
        nothing (see the module docstring). Then, with a back-off ``direction`` and every silent
        motor sent its hold, the answering joints back off by the servos."""
        self._check(found)
        silent = list(found.silent)
        q = np.array(found.q)
        last = self.last_state
        age = (np.inf if last is None or self.last_state_at is None
               else self.clock.now() - self.last_state_at)
        # the last known posture also stands in for a left-alone joint in the gravity load of the
        # others' hold (0 where none is known)
        q[silent] = last.q[silent] if last is not None else 0.0
        fresh = age <= self.silent_max_age
        hold = hold_for(self.model, self.profile, self.cfg, q,
                        unconfirmed=silent if fresh else (), left_alone=() if fresh else silent)
        self.bus.hold_position(hold)
        switch, tripped = self._hand_over_figures()
        # a left-alone joint may still be moving under its last Goal Current: no back-off, whose
        # step depends on where it is
        moved = 0.0 if direction is None or not fresh else self._servo_back_off(q, direction, silent)
        return StopReport(CATEGORY_2, "held", backoff_m=moved, switch_s=switch, watchdog_tripped=tripped,
                          limp_joints=limp_joint_names(self.bus), silent_joints=joint_names(silent),
                          left_alone=joint_names(() if fresh else silent))

    def _servo_back_off(self, q: np.ndarray, direction: np.ndarray, still: Sequence[int] = ()) -> float:
        """The back-off by the servos' own position control (the arm already held): the goal
        moves to the backed-off posture at the back-off speed; the joints ``still`` (silent
        motors) keep their goal, and the others are read one by one (:func:`backoff_step`). A
        failure leaves the arm held where it is. Returns how far the tool had moved when the
        servos counted as arrived (every joint within :data:`ARRIVED_RAD`: a few mm of a 20 mm
        back-off either way), m."""
        model, cfg = self.model, self.cfg
        x0 = model.fk(q)[0]
        dq = backoff_step(model.jacobian(q), np.concatenate([cfg.backoff_m * direction, np.zeros(3)]), still)
        if dq is None:
            return 0.0
        speed = float(np.max(np.abs(dq))) / (cfg.backoff_m / cfg.backoff_speed)
        with contextlib.suppress(TransportError, SafetyFault):
            reached = move_held(self.bus, model, self.profile, self.clock, cfg, q + dq, max(speed, 1e-3),
                                poll_s=self.period, silent=still)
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
    def _check(state: ArmState | StopState) -> None:
        """Finite q and dq, of the joints that answered (a :class:`StopState`'s silent joints
        are NaN)."""
        answering = list(state.answering) if isinstance(state, StopState) else slice(None)
        if not (np.isfinite(state.q[answering]).all() and np.isfinite(state.dq[answering]).all()):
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
    silent: Sequence[int] = (),
) -> np.ndarray:
    """Let the servos carry a held arm to ``q_goal`` at ``speed_rad_s`` (Profile Velocity) and
    wait, reading the arm every ``poll_s`` of ``clock`` (a run passes its period: a stepped
    emulator steps its plant once per read), until every joint is within :data:`ARRIVED_RAD` and
    still; returns the posture reached. ``silent``: joints whose motors do not answer; their goal
    is sent unconfirmed, the others are read one by one, and the posture returned has the goal
    for them. Raises SafetyFault if it does not arrive within 1.5 x the planned time + 2 s, and
    TransportError if another motor stops answering."""
    # no control period to keep: the reads wait for a reply however slow (a loaded host's, a
    # freeze's), as a stop's do, instead of the loop's one-period bound
    with bus.patient():
        return _move_held(bus, model, profile, clock, cfg, np.asarray(q_goal, dtype=float), speed_rad_s,
                          poll_s, list(silent))


def _move_held(bus: ArmBus, model: RobotModel, profile: ArmProfile, clock: Clock, cfg: StopConfig,
               q_goal: np.ndarray, speed_rad_s: float, poll_s: float, silent: list[int]) -> np.ndarray:
    def where() -> tuple[np.ndarray, np.ndarray]:
        if not silent:
            state = read_state(bus)
            return state.q, state.dq
        found = read_each_motor(bus, known_silent=silent)
        if len(found.silent) > len(silent):
            raise TransportError(f"{', '.join(joint_names(sorted(set(found.silent) - set(silent))))} "
                                 "stopped answering too")
        q, dq = np.array(found.q), np.array(found.dq)
        q[silent], dq[silent] = q_goal[silent], 0.0  # not read: taken as held at its goal
        return q, dq

    q0 = where()[0]
    path = np.linspace(q0, q_goal, 8)
    bus.hold_position(
        hold_for(model, profile, cfg, q_goal, path=path, speed_rad_s=speed_rad_s, unconfirmed=silent)
    )
    planned = float(np.max(np.abs(q_goal - q0))) / speed_rad_s
    deadline = clock.now() + 1.5 * planned + 2.0
    while True:
        clock.sleep_until(clock.now() + poll_s)
        q, dq = where()
        if np.max(np.abs(q - q_goal)) < ARRIVED_RAD and np.max(np.abs(dq)) < SETTLED_RAD_S:
            return q
        if clock.now() > deadline:
            worst = int(np.argmax(np.abs(q - q_goal)))
            raise SafetyFault(
                f"the servos did not bring J{worst + 1} to {np.rad2deg(q_goal[worst]):.1f} deg "
                f"(it is at {np.rad2deg(q[worst]):.1f} deg after {1.5 * planned + 2.0:.1f} s)"
            )

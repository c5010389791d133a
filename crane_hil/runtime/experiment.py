"""The clamping experiment of the article (docs/method.md) through the loop, on any arm backend.

One tick: read the arm -> model terms -> command sample -> controller -> torque to current (the
profile, one place) -> one batched write -> read the force sensor -> record. The same code runs on the
simulated bus, on the Dynamixel driver against the emulator and on a real arm; only the
:class:`Session` differs.

Safety in this module is structural: whatever ends the run, a ``finally`` stops the arm by the
stop category of what ended it (:mod:`crane_hil.runtime.stopping`): category 2 (back off from the
contact, then the servos hold the arm) wherever the bus still works, category 0 (goal current 0,
torque off: the arm falls) where it does not; the bus is closed after it and the recorder after
that. Torque comes on only after the first command (gravity compensation at the held pose) has been
written, and from then on a start-up that ends (a signal, a motor refusing torque) holds the arm
too; one that ends before leaves the arm as it found it. The supervisor
(:mod:`crane_hil.runtime.supervisor`) decides *when* to stop; this module guarantees *how*.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from crane_hil.clock import SimulatedClock
from crane_hil.config.schema import Config, start_posture_rad
from crane_hil.control.pipeline import ControlOutput, SafetyController
from crane_hil.control.trajectory import ClampTrajectory
from crane_hil.errors import BusLateError, CraneHilError, SafetyFault, SensorTimeoutError, TransportError
from crane_hil.profiles.motors import ArmProfile
from crane_hil.recording import rows
from crane_hil.recording.held_signals import HeldSignals
from crane_hil.recording.log import unix_time_ns
from crane_hil.runtime.loop import FixedRateLoop, TickTiming
from crane_hil.runtime.reactions import STOP_CATEGORY, Reaction, reaction_torque
from crane_hil.runtime.session import Session
from crane_hil.runtime.stopping import (
    CATEGORY_0,
    CATEGORY_2,
    SILENT_GOAL_STATE_AGES,
    STOP_READ_ATTEMPTS,
    ControlledStop,
    StopReport,
    StopState,
    hold_for,
    joint_names,
    limp_joint_names,
    move_held,
    read_for_stop,
    read_state,
)
from crane_hil.runtime.supervisor import TRANSIENT_BUS_ERRORS, Supervisor
from crane_hil.transport.base import ArmState, WrenchSample

#: a tick without a new force record hands the controller the newest one while it is at most
#: this many periods old (a record that is simply not due yet, at the sensor's own rate); older,
#: the force cap and the sensor impulse fall back to F̂ (README "Timing policy")
HELD_SAMPLE_PERIODS = 2
#: what a close whose torque-off writes went out but were not confirmed leaves: the driver's own
#: writes, not the Bus Watchdog, most likely stopped the motors
TORQUE_OFF_SENT = ("the torque-off writes were sent, their replies lost: the arm is most likely "
                   "limp (torque off)")


class StartPostureError(CraneHilError):
    """The arm is too far from the experiment's start posture to start safely."""


@dataclass
class RunResult:
    """How the run ended. ``fault`` is None for a run that reached its duration."""

    ticks: int
    duration: float
    loop_stats: dict[str, float | int]
    fault: str | None = None
    reaction: Reaction | None = None
    interrupted: bool = False
    stop: StopReport | None = None
    #: wall seconds of each tick's work, in tick order (benchmarks take per-tick statistics)
    compute_s: np.ndarray | None = None


def safety_controller(config: Config, arm_profile: ArmProfile | None = None) -> SafetyController:
    """The controller of Fig. 2 at the configured period, from the [control], [reshaping],
    [nullspace], [safety] (force cap) and [baseline] sections; with the arm's profile it knows the
    motors' torque limits (Kt x Current Limit), which the observer input and the budget law use."""
    limits = None
    if arm_profile is not None:
        limits = arm_profile.torque_constants * arm_profile.current_limits
    return SafetyController(config.control, config.loop.period, config.reshaping,
                            config.nullspace, config.safety, config.baseline, limits)


def _except(report: StopReport) -> str:
    """The words a stop event adds for a held arm with limp or silent joints (e.g. ", except J5
    (hardware error: torque off)"); empty for none."""
    parts = []
    if report.limp_joints:
        parts.append(f"{', '.join(report.limp_joints)} (hardware error: torque off)")
    sent = [j for j in report.silent_joints if j not in report.left_alone]
    if sent:
        parts.append(f"{', '.join(sent)} (did not answer: hold sent, not confirmed)")
    if report.left_alone:
        parts.append(f"{', '.join(report.left_alone)} (did not answer, its last state too old to "
                     "hold it at: nothing sent, limp once its Bus Watchdog trips)")
    return f", except {'; '.join(parts)}" if parts else ""


def _with_ids(joints: tuple[str, ...], profile: ArmProfile) -> str:
    """Joint names with their Dynamixel IDs, e.g. "J3 (ID 4)"."""
    ids = {j.name: j.dxl_id for j in profile.joints}
    return ", ".join(f"{name} (ID {ids[name]})" for name in joints)


def _vec(a: np.ndarray) -> list[float]:
    return [float(v) for v in a]


class ClampExperiment:
    """Runs the clamping experiment on ``session`` for ``duration`` seconds."""

    def __init__(self, session: Session, duration: float) -> None:
        self.s = session
        self.duration = float(duration)
        cfg = session.config
        self.period = cfg.loop.period
        self.controller = safety_controller(cfg, session.arm_profile)
        self.supervisor = Supervisor(
            session.supervisor_config, session.arm_profile, self.period, session.model,
            has_sensor=session.sensor is not None,
        )
        self.L_meas = np.zeros(3)
        self.last_sample: WrenchSample | None = None
        self.trajectory: ClampTrajectory | None = None
        self._t0 = 0.0
        #: the start-up's events (clock time, kind, message, data), recorded once t = 0 is known
        #: (None: not in the start-up)
        self._startup_events: list[tuple[float, str, str, dict[str, Any]]] | None = None
        self._torque_enable_s = 0.0  # how long before t = 0 the first motor's torque came on
        self._reshaping_reported = False
        self._last_tick = -1
        self._last_control_tick = -1  # the tick the control blocks last ran
        self._last_sample_tick = -1  # the tick that read the last force sample
        self._last_state_at = 0.0  # loop-clock time of the newest valid arm state
        #: the newest valid arm state (the posture a stop holds a silent motor at)
        self._last_state: ArmState | None = None
        #: what the stop's read before the stop found, when it had to read motor by motor
        self._stop_found: StopState | None = None
        #: how the run ended; set when run() returns or raises
        self.result: RunResult | None = None
        #: whether closing the bus confirmed goal current 0 and torque off (else the Bus Watchdog
        #: is what stops the motors); False until the run has shut down
        self.stopped_cleanly = False
        #: with stopped_cleanly False: whether the torque-off writes went out (replies lost)
        self.close_writes_sent = False
        self._last_output: ControlOutput | None = None
        self.stop_report: StopReport | None = None
        self.reaction_ticks = 0
        #: the loop is under way (the start-up switched torque on for every joint)
        self.started = False

    # ---------------------------------------------------------------------------------------------
    def run(self, on_open: Callable[[], None] | None = None) -> RunResult:
        """Open the devices, start, run the loop, stop. ``on_open`` is called once the devices
        are open and before the start (the CLI enters real-time scheduling there, so a port that
        cannot be opened is reported before anything else); it may replace the session's clock,
        which the loop then follows."""
        s = self.s
        loop = FixedRateLoop(self.period, s.clock)
        n_ticks = int(round(self.duration / self.period)) + 1
        result_fault: str | None = None
        reaction: Reaction | None = None
        interrupted = False
        category = CATEGORY_0  # until the run is under way: _start_up_category() decides
        try:
            s.bus.open()
            if s.sensor is not None:
                s.sensor.open()
            if on_open is not None:
                on_open()
                loop.clock = s.clock
            if s.recorder is not None:
                s.recorder.rows.reserve(n_ticks + self._reaction_ticks() + self._backoff_ticks())
                # the fault log reads a whole tick's values from its recorded row
                self.supervisor.fault_log.rows = s.recorder.rows
            # a simulated plant on the wall clock (--sim --realtime) starts at t = 0 here: the
            # set-up (the row store: seconds for a long run; any stall of a loaded host) must not
            # pass on it, where the arm, torque off, would fall away from the start posture
            restart = getattr(s.clock, "restart", None)
            if restart is not None:
                restart()
            if s.recorder is not None and not isinstance(s.clock, SimulatedClock):
                s.recorder.start_writer(s.clock.now)  # encodes while the loop sleeps
            self._start()
            self.started = True
            category = CATEGORY_2
            loop.run(self._tick, max_ticks=n_ticks, on_timing=self._on_timing)
        except SafetyFault as fault:
            result_fault, reaction = str(fault), self.supervisor.reaction
            category = (STOP_CATEGORY.get(reaction, CATEGORY_0) if self.started
                        else self._start_up_category())
            self._event(
                "fault", str(fault), reaction=reaction, detected_at=self.supervisor.detected_at,
                category=category,
            )
            if not self._react(reaction):
                category = CATEGORY_0
                if self.started and self.supervisor.bus_silent and self._bus_answers_again():
                    # a burst of lost replies, not a dead bus: cutting the power now would drop
                    # an arm the servos can hold. The controlled stop holds it (torque off only
                    # where that fails too)
                    category = CATEGORY_2
                    found = self._stop_found
                    if found is None:
                        self._event("bus-answers", "the bus answers again: the controlled stop "
                                    "holds the arm instead of switching torque off",
                                    category=category)
                    else:  # one silent motor (or a few) fails every group read
                        silent = joint_names(found.silent)
                        self._event("bus-answers", f"the bus answers but for "
                                    f"{_with_ids(silent, s.arm_profile)}, whose motor does not "
                                    "answer even alone: the controlled stop holds the others "
                                    "instead of switching torque off",
                                    category=category, silent_joints=list(silent))
            raise
        except CraneHilError as exc:
            result_fault = str(exc)
            category = self._error_category(exc)
            if category == CATEGORY_2 and self.started:
                # the loop's ticks hand the bus's errors to the supervisor, so what reaches
                # here is the software's own (the recorder failing, say) while the bus works:
                # no reason to drop the arm. The controlled stop holds it; where that fails
                # too, it falls back to torque off (_end_state)
                self._event("fault", str(exc), reaction=Reaction.HOLD, category=category)
                raise
            if category == CATEGORY_2:
                # torque may be on: a fault of the start-up (a motor in hardware error, a torque
                # enable the bus did not confirm) is a safety stop like one in the loop, and
                # the servos hold the arm where it is
                result_fault = f"start-up stopped while switching torque on: {exc}"
                self._event("fault", result_fault, category=category)
                raise SafetyFault(result_fault) from exc
            self._event("fault", str(exc), reaction=Reaction.TORQUE_OFF, category=category)
            raise
        except BaseException as exc:  # Ctrl-C, SIGTERM (the CLI's Terminated), or a bug
            if isinstance(exc, Exception):
                result_fault = f"internal error: {exc!r}"
                category = self._error_category(exc)
                self._event("fault", result_fault, category=category,
                            reaction=Reaction.HOLD if category == CATEGORY_2 else Reaction.TORQUE_OFF)
            else:
                interrupted = True
                if not self.started:
                    category = self._start_up_category()
                self._event("stop", "interrupted by signal", category=category)
            raise
        finally:
            # nothing cuts the stop short: a signal from here on (a second Ctrl-C, SIGTERM) waits
            # until the arm is held and the run's end is recorded, then acts. Cutting the power
            # at once is the lab's emergency stop's job (or `park off`): here the arm would fall
            # onto the hand the run just released
            with HeldSignals() as held:
                self._finish_run(loop, category, result_fault, reaction, interrupted, held)
        if self.result.fault is not None:  # the stop found what the run did not: a safety stop
            raise SafetyFault(self.result.fault)
        return self.result

    def _finish_run(self, loop: FixedRateLoop, category: int, result_fault: str | None,
                    reaction: Reaction | None, interrupted: bool, held: HeldSignals) -> None:
        """The end of every run, whatever ended it: the stop by its category, the devices
        closed, the result and the recording's last events."""
        s = self.s
        self.supervisor.finish()
        try:
            self._end_state(category)
        finally:
            self._shutdown()
        if held.caught:
            self._event("signal-held", "a signal during the stop waited until it was done",
                        signals=[int(number) for number in held.caught])
        tripped = self.stop_report.watchdog_tripped if self.stop_report is not None else ()
        if tripped and result_fault is None:  # a host freeze the loop did not see (after its end)
            result_fault = (f"the Bus Watchdog of ID(s) {list(tripped)} had tripped before the "
                            "hand-over (the host was silent longer than its time): the arm was "
                            "limp until the servos took it")
            # no reaction ran (the loop had ended): the hand-over itself was the stop
            self._event("fault", result_fault, category=CATEGORY_2)
        silent = self.stop_report.silent_joints if self.stop_report is not None else ()
        if silent and result_fault is None:  # a motor that went silent after the loop's end
            sent = ("nothing was sent to it: its last state was too old" if self.stop_report.left_alone
                    else "its hold was sent, not confirmed")
            result_fault = (f"{_with_ids(silent, s.arm_profile)} did not answer the end-of-run "
                            f"stop ({sent}); the other joints are held")
            self._event("fault", result_fault, category=CATEGORY_2, silent_joints=list(silent))
        limp = self.stop_report.limp_joints if self.stop_report is not None else ()
        if limp and result_fault is None:  # a hardware error after the loop's last look
            ids = [s.arm_profile.joints[i].dxl_id for i in s.bus.limp_joints]
            result_fault = (f"hardware error on {', '.join(limp)} (ID(s) {ids}) found by the "
                            "end-of-run stop: its servo cut its own torque (limp until a reboot); "
                            "the other joints are held")
            self._event("fault", result_fault, category=CATEGORY_2, limp_joints=list(limp))
        stats = loop.stats.summary()
        stats["stale_ticks"] = self.supervisor.stale_ticks
        stats["stale_sensor_ticks"] = self.supervisor.stale_samples
        stats["max_state_age_s"] = self.supervisor.max_state_age
        self.result = RunResult(
            ticks=loop.stats.ticks,
            duration=self.duration,
            loop_stats=stats,
            fault=result_fault,
            reaction=reaction,
            interrupted=interrupted,
            stop=self.stop_report,
            compute_s=loop.stats.compute_times(),
        )
        if s.recorder is not None:
            s.recorder.commit()
            self._event("stop", "run ended", **self.result.loop_stats)
            if result_fault and self.supervisor.fault_log:  # a clean run has no fault
                s.recorder.write(
                    "/fault_log",
                    self._t(),
                    {
                        "t": self._t(),
                        "fault": result_fault,
                        "ticks": self.supervisor.fault_log.as_json(),
                    },
                )

    # ---------------------------------------------------------------------------------------------
    def _t(self) -> float:
        return self.s.clock.now() - self._t0

    def _bus_answers_again(self) -> bool:
        """Whether the arm bus, whose silence ended the run, answers now (a stop's read, retried,
        each on the loop's timeout: a burst of lost replies is over, a bus that answers 150 ms
        late still counts as silent): the group read, or where it fails, one motor at least read
        alone (one silent motor fails every group read; the others still answer, and the stop
        holds them: it is given what was found). Nothing is written."""
        bus = self.s.bus
        if not bus.is_open:
            return False
        try:  # the loop's own timing, retried: a bus that answers only far too late is silent
            found = read_for_stop(bus)
        except CraneHilError:
            return False
        self._stop_found = found if found.silent else None
        return True

    def _error_category(self, exc: BaseException) -> int:
        """The stop category of a run ended by an error that is no safety fault. In the start-up:
        :meth:`_start_up_category`. In the loop: 2 (the controlled stop, which holds the arm)
        while the bus is open and the error is not the bus's own (a port gone, say); 0 for a
        bus error, whose stop could not be trusted. A bug in the software or a failing recorder
        says nothing about the bus: the servos' own position control holds the arm."""
        if not self.started:
            return self._start_up_category()
        if isinstance(exc, TransportError) or not self.s.bus.is_open:
            return CATEGORY_0
        return CATEGORY_2

    def _start_up_category(self) -> int:
        """The stop category of a run that ends in its start-up (a signal, an error): 2 once a
        motor may have torque on from this start-up (a Torque Enable = 1 was sent; a lost reply
        does not mean it did not land): the motors that are on carry the arm and the others
        let it hang, so the servos hold it where it is, as at any other stop. 0 before that:
        nothing of this run powered the arm, so nothing is cut either (``_end_state``: a held
        arm stays held, a limp one untouched)."""
        bus = self.s.bus
        if bus.is_open and not bus.held and any(bus.torque_enabled):
            return CATEGORY_2
        return CATEGORY_0

    def _start(self) -> None:
        """Check the start posture, tare, hold the pose with torque still off, then enable torque.

        t = 0 is when the last motor's torque came on. The start-up's events are recorded then,
        at their negative times, and the recording's clock starts (its log_time zero); a start-up
        that fails records them from when it began."""
        self._t0 = self.s.clock.now()
        self._startup_events = []
        try:
            self._start_up()
        finally:
            events, self._startup_events = self._startup_events, None
            for at, kind, message, data in events:
                self._event(kind, message, at=at, **data)
        self._event("torque-on", "torque enabled on every joint", enable_s=self._torque_enable_s)

    def _start_up(self) -> None:
        s, cfg = self.s, self.s.config
        # before the loop there is no deadline (torque off, or the servos hold the arm): a late
        # reply is worth another try, as in a stop
        state = read_state(s.bus)
        q_start = start_posture_rad(cfg)
        worst = int(np.argmax(np.abs(state.q - q_start)))
        off = abs(state.q[worst] - q_start[worst])
        if off > s.start_tolerance_rad and s.bus.held and off <= np.deg2rad(cfg.stop.start_max_deg):
            # a previous stop left the arm held near the start: the servos carry it there
            self._event("move-to-start", "the servos move the held arm to the start posture",
                        q=_vec(state.q))
            move_held(s.bus, s.model, s.arm_profile, s.clock, cfg.stop, q_start,
                      np.deg2rad(cfg.stop.start_speed_deg_s), poll_s=self.period)
            state = read_state(s.bus)
            worst = int(np.argmax(np.abs(state.q - q_start)))
            off = abs(state.q[worst] - q_start[worst])
        if off > s.start_tolerance_rad:
            raise StartPostureError(
                f"joint J{worst + 1} is at {np.rad2deg(state.q[worst]):.1f} deg, the start posture "
                f"wants {np.rad2deg(q_start[worst]):.1f} deg (tolerance "
                f"{np.rad2deg(s.start_tolerance_rad):.1f} deg): move the arm to "
                f"({', '.join(f'{v:g}' for v in cfg.experiment.start_posture_deg)}) deg first "
                f"(an arm that a previous run "
                f"left held within {cfg.stop.start_max_deg:g} deg of it is moved there by itself)"
            )
        if s.sensor is not None:
            s.sensor.tare(s.tare_samples)
        terms = s.model.terms(state.q, state.dq)
        e = cfg.experiment
        self.trajectory = ClampTrajectory(
            terms.position,
            terms.rotation,
            hold_s=e.hold_s,
            speed=e.speed,
            target_z=e.target_z,
            max_accel=e.max_accel,
        )
        self.controller.reset(terms, state.dq)
        self._event(
            "start",
            "experiment started",
            pattern=cfg.control.pattern,
            start_position=_vec(terms.position),
            q=_vec(state.q),
        )
        # the first command: what the controller wants at the held pose, written before torque on
        out = self.controller.step(terms, state.dq, self.trajectory.sample(0.0))
        amps, saturated = s.arm_profile.torque_to_current(out.tau)
        # the loop's checks of a command before it is written (a NaN from the model is a safety
        # stop with torque still off, not a bus that refuses the write)
        self.supervisor.check_command(0.0, state, out, amps, saturated)
        enabling = s.clock.now()
        s.bus.start_current_control(amps)  # a held arm: a torque-off window of a few ms
        self.controller.reset(terms, state.dq)
        self._t0 = s.clock.now()
        if s.recorder is not None:
            s.recorder.start_clock(unix_time_ns())
        self._last_state_at = self._t0
        self._last_state = state
        #: the last BusLateError since the newest valid state: the bus answers, too late
        self._late_reply: BusLateError | None = None
        self._torque_enable_s = self._t0 - enabling

    def _tick(self, tick: int, deadline: float) -> bool:
        s = self.s
        t = deadline - self._t0
        self._last_tick = tick
        state: ArmState | None = None
        out: ControlOutput | None = None
        amps = saturated = None
        sample = None
        error: Exception | None = None
        sensor_error: Exception | None = None
        try:
            # the timing policy: the run stops once the newest valid state is too old, whether
            # the bus stopped answering or the host froze (before or inside this read)
            try:
                state = s.bus.read_state()
            except TRANSIENT_BUS_ERRORS as exc:
                now = s.clock.now()
                if isinstance(exc, BusLateError) and (
                        exc.stale_s is None or exc.stale_s < self.supervisor.max_state_age):
                    # it answers: a late bus, not a silent one. An answer staler than the
                    # state-age limit is no sign of life the stop could use: that bus counts
                    # as silent (the reaction then does not hang on whether one arrived first)
                    self._late_reply = exc
                self.supervisor.check_state_age(now - self._t0, now - self._last_state_at,
                                                late=self._late_reply)
                raise
            read_at = s.clock.now()
            self.supervisor.check_state_age(
                read_at - self._t0, read_at - self._last_state_at, bus_answers=True)
            self._last_state_at = read_at
            self._last_state = state
            self._late_reply = None
            self.supervisor.check_state(t, state)  # a bad state never reaches the model
            if s.sensor is not None:
                # read before the control step: the force cap needs it. The read never waits:
                # None means no record arrived since the previous tick (the sensor keeps its own
                # rate); the supervisor bounds how old the newest may get
                try:
                    sample = s.sensor.read_newest()
                except TransportError as exc:  # a garbled record, or the sensor's port went away
                    sensor_error = exc
                if sample is not None:
                    # over the interval since the previous sample (longer after a skip or a miss)
                    gap = tick - self._last_sample_tick if self._last_sample_tick >= 0 else 1
                    self.L_meas += sample.force * (self.period * gap)  # its own array
                    self._last_sample_tick = tick
                    self.last_sample = sample
            terms = s.model.terms(state.q, state.dq)
            command = self.trajectory.sample(t)
            # the real interval since the control blocks last ran (ticks skipped or without state)
            dt = (self.period * (tick - self._last_control_tick) if self._last_control_tick >= 0
                  else self.period)
            measured = sample
            if measured is None and tick - self._last_sample_tick <= HELD_SAMPLE_PERIODS:
                measured = self.last_sample  # not due yet: the newest record still stands
            out = self.controller.step(
                terms,
                state.dq,
                command,
                f_measured=measured.force if measured is not None else None,
                dt=dt,
            )
            self._last_control_tick = tick
            amps, saturated = s.arm_profile.torque_to_current(out.tau)
            self.supervisor.check_command(t, state, out, amps, saturated)
            s.bus.write_currents(amps)
            self._last_output = out
        except CraneHilError as exc:
            error = exc
        if state is not None and out is not None:
            row = self._record_tick(t, tick, state, out.tau, amps, saturated, out, sample)
        else:
            row = self._record_tick(t, tick, state, None, None, None, None, sample)
        # raises SafetyFault when a condition trips; a failure below its streak bound (a single
        # late sensor record) is tolerated: the controller does not need the sensor, and a failed
        # bus read never reached the write, so no stale command went out
        self.supervisor.observe_tick(t, tick, state, out, amps, saturated, sample, error,
                                     sensor_error, row)
        return True

    def _on_timing(self, timing: TickTiming) -> None:
        rec = self.s.recorder
        if rec is not None:
            rows.put_timing(rec.rows, timing)
            rec.commit(idle_until=timing.deadline + self.period)

    # ---------------------------------------------------------------------------------------------
    def _reaction_ticks(self) -> int:
        return int(round(self.s.supervisor_config.reaction_hold_s / self.period))

    def _backoff_ticks(self) -> int:
        """Ticks the controlled stop's back-off may add to the recording."""
        stop = self.s.config.stop
        return int(round((stop.backoff_m / stop.backoff_speed + 0.1) / self.period)) + 1

    def _record_tick(
        self,
        t: float,
        tick: int,
        state: ArmState | None,
        tau: np.ndarray | None,
        amps: np.ndarray | None,
        saturated: np.ndarray | None,
        out: ControlOutput | None,
        sample: WrenchSample | None,
    ) -> int | None:
        """The one recording path of a tick, normal or reaction: copy what the tick has into one
        row of the recorder's preallocated store (no encoding here; see recording/rows.py).
        Returns the row's index in the store (None: the run does not record)."""
        rec = self.s.recorder
        if rec is None:
            return None
        store = rec.rows
        rows.put_tick(store.next_row(t, tick), state, tau, amps, saturated, out, sample, self.L_meas)
        if out is not None and out.reshaping_active and not self._reshaping_reported:
            self._reshaping_reported = True
            self._event("reshaping-started", "the momentum limit was reached", L_hat=_vec(out.L_hat))
        return store.count - 1

    def _event(self, kind: str, message: str, at: float | None = None, **data: Any) -> None:
        """Record an event now, or at clock time ``at``; in the start-up, once t = 0 is known."""
        rec = self.s.recorder
        if rec is None:
            return
        if at is None:
            at = self.s.clock.now()
        if self._startup_events is not None:
            self._startup_events.append((at, kind, message, data))
            return
        rec.event(at - self._t0, kind, message, **data)

    def _react(self, reaction: Reaction | None) -> bool:
        """Carry out a hold or release reaction for ``reaction_hold_s`` (the controlled stop
        follows in ``_end_state``). Its ticks are recorded like any other. It needs no force
        sensor: a sensor that fails (the fault that started it, often) is simply not recorded.
        A failure of the bus or non-finite values end it at once; returns False then."""
        if reaction in (None, Reaction.TORQUE_OFF):
            return reaction is None
        s = self.s
        clock = s.clock
        ticks = self._reaction_ticks()
        start = clock.now()
        try:
            # after a host freeze the Bus Watchdog may have tripped: the motors went limp and
            # refuse goal currents, and the arm falls. Current control restarts (torque off,
            # the trip cleared, this reaction's first goal, torque on) and the hold reaction's
            # damping stops the fall; then the stop hands the arm to the servos at rest
            if s.bus.poll_watchdog():
                state = read_state(s.bus)
                reaction = Reaction.HOLD
                terms = s.model.terms(state.q, state.dq)
                amps, _ = s.arm_profile.torque_to_current(reaction_torque(reaction, terms, state.dq))
                s.bus.restart_current_control(amps)
                self._event("watchdog-restart", "a Bus Watchdog had tripped (the arm went limp): "
                            "current control restarted, the hold reaction damps the arm")
            failures = 0
            sensor = s.sensor
            for k in range(ticks):
                clock.sleep_until(start + (k + 1) * self.period)
                try:
                    state = s.bus.read_state()
                    failures = 0
                    self._last_state, self._last_state_at = state, clock.now()
                except TransportError:  # a late reply: this tick writes nothing
                    failures += 1
                    if failures >= STOP_READ_ATTEMPTS:
                        raise
                    continue
                sample = None
                if sensor is not None:
                    try:
                        sample = sensor.read_newest()
                    except SensorTimeoutError:
                        # it did not answer within its timeout: the rest of the reaction does
                        # without it (a stepped run's read would wait that long on every tick)
                        sensor = None
                    except TransportError:  # a garbled record: the reaction does not need it
                        pass
                if sample is not None:
                    self.L_meas = self.L_meas + sample.force * self.period
                    self.last_sample = sample
                terms = s.model.terms(state.q, state.dq)
                tau = reaction_torque(reaction, terms, state.dq)
                amps, saturated = s.arm_profile.torque_to_current(tau)
                if not (np.all(np.isfinite(amps)) and np.all(np.isfinite(state.q))):
                    raise SafetyFault(f"non-finite values during the {reaction} reaction")
                s.bus.write_currents(amps)
                self._record_tick(
                    clock.now() - self._t0,
                    self._last_tick + 1 + k,
                    state,
                    tau,
                    amps,
                    saturated,
                    None,
                    sample,
                )
                if s.recorder is not None:  # the writer may work until the next reaction tick
                    s.recorder.commit(idle_until=start + (k + 2) * self.period)
                self.reaction_ticks = k + 1
        except TransportError as exc:  # the bus stopped answering: the hand-over may still work
            self._event("fault", f"reaction {reaction} cut short: {exc}")
        except CraneHilError as exc:
            self._event("fault", f"reaction {reaction} aborted: {exc}",
                        reaction=Reaction.TORQUE_OFF, category=CATEGORY_0)
            return False
        return True

    def _contact_force(self) -> np.ndarray | None:
        """The force the robot last exerted on the contact, N (3,): the sensor's last sample if
        it is recent (within 0.1 s), else the observer's last estimate F̂, else None."""
        s = self.s
        sample = self.last_sample
        if sample is not None and s.clock.now() - sample.t < 0.1:
            return np.asarray(sample.force)
        if self._last_output is not None:
            return np.asarray(self._last_output.F_hat)[:3]
        return None

    def _end_state(self, category: int) -> None:
        """Category 2: the controlled stop (back off, then hold); category 0: nothing here (the
        bus's close() cuts the torque). A controlled stop that fails falls back to category 0."""
        s = self.s
        if category != CATEGORY_2 and s.bus.is_open and s.bus.held:
            # a previous stop left the arm held and the start-up ended before taking it over
            # (Ctrl-C while the servos carry it to the start posture, say): it stays held, its
            # goal where it is now, so an interrupted move stops there
            with contextlib.suppress(CraneHilError), s.bus.patient():  # else close() leaves it
                state = read_state(s.bus)                                # as it was: held
                s.bus.hold_position(hold_for(s.model, s.arm_profile, s.config.stop, state.q))
            self.stop_report = StopReport(CATEGORY_2, "held", limp_joints=limp_joint_names(s.bus))
            self._event("stop-category", "category 2: the arm stays held by the servos' position "
                        f"control{_except(self.stop_report)}", category=2,
                        limp_joints=list(self.stop_report.limp_joints))
            return
        if category != CATEGORY_2 and not self.started and not any(s.bus.torque_enabled):
            # the start-up ended before any torque came on: the arm is as the run found it
            self.stop_report = StopReport(CATEGORY_0, "untouched")
            self._event("stop-category", "no stop needed: torque never came on, the arm is as the "
                        "run found it (torque off)", category=0)
            return
        if category != CATEGORY_2 or not s.bus.is_open:
            self.stop_report = StopReport(CATEGORY_0, "limp")
            self._event("stop-category", "category 0: torque off, the arm falls", category=0)
            return
        tick = [self._last_tick + 1 + self.reaction_ticks]

        def record(state: ArmState, tau: np.ndarray, amps: np.ndarray) -> None:
            tick[0] += 1
            self._record_tick(s.clock.now() - self._t0, tick[0], state, tau, amps,
                              np.zeros(len(amps), dtype=bool), None, None)
            if s.recorder is not None:
                s.recorder.commit()

        stop = ControlledStop(s.bus, s.model, s.arm_profile, s.clock, self.period,
                              s.config.stop, record=record, last_state=self._last_state,
                              last_state_at=self._last_state_at,
                              silent_max_age=SILENT_GOAL_STATE_AGES * self.supervisor.max_state_age,
                              found=self._stop_found)
        try:
            self.stop_report = stop.run(self._contact_force())
        except CraneHilError as exc:
            self.stop_report = StopReport(CATEGORY_0, "limp", error=str(exc))
            self._event("fault", f"controlled stop failed: {exc}; torque off",
                        reaction=Reaction.TORQUE_OFF, category=CATEGORY_0)
            return
        r = self.stop_report
        message = (f"category 2: {'held where it stood' if r.silent_joints else 'backed off, held'} "
                   f"by the servos' position control{_except(r)}")
        if r.silent_joints and r.backoff_m > 0:
            message += (f"; then the joints that answer backed the tool off {r.backoff_m * 1e3:.0f} mm "
                        "by their servos, the silent ones kept at their goal")
        self._event("stop-category", message, category=2, backoff_m=r.backoff_m, switch_s=r.switch_s,
                    limp_joints=list(r.limp_joints), silent_joints=list(r.silent_joints),
                    left_alone=list(r.left_alone))

    def _shutdown(self) -> None:
        """Close the bus (a held arm stays held; any other gets goal current 0 and torque off)
        and the sensor; ``self.stopped_cleanly`` says whether the bus confirmed it (if not, the
        Bus Watchdog is what stops the motors)."""
        s = self.s
        self.stopped_cleanly = True
        for device in (s.bus, s.sensor):
            if device is None:
                continue
            try:
                device.close()
            except Exception as exc:  # closing must go on for the other device
                if device is s.bus:
                    self.stopped_cleanly = False
                self._event("fault", f"closing {device.name} failed: {exc}")
                continue
            if device is s.bus and not s.bus.close_confirmed:  # replies lost, or the port gone
                self.stopped_cleanly = False
                self.close_writes_sent = s.bus.close_writes_sent
                self._event("fault", f"closing {device.name}: the motors did not confirm the stop; "
                            + (TORQUE_OFF_SENT if self.close_writes_sent else
                               "their Bus Watchdog stops them"))

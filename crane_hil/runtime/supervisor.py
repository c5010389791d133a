"""The safety supervisor between the loop and the transports: detection only.

It watches every tick and decides when the run must stop and with which reaction
(:mod:`crane_hil.runtime.reactions`: what the motors get, and its IEC 60204-1 stop category).
Timing is judged in physical time (:mod:`crane_hil.runtime.timing`): a tick without a fresh arm
state is tolerated until the newest valid state is older than ``max_state_age`` (in contact, also
than the blind-impulse bound); the other checks act on the tick that sees them. Every threshold is
a key of the
[safety] section (:class:`~crane_hil.config.schema.SafetyConfig`: default, allowed values and
reason). The states follow ros2_control's lifecycle in spirit:
initialising -> ready -> running -> faulted (a check tripped) -> stopped.

Like libfranka's ControlException log, the last ``history_ticks`` ticks (state and command) are kept
(:class:`~crane_hil.runtime.fault_log.FaultLog`) and written into the recording with the fault.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from operator import le
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from crane_hil.config.schema import SafetyConfig
from crane_hil.control.pipeline import ControlOutput
from crane_hil.errors import (
    BusCorruptError,
    BusLateError,
    BusTimeoutError,
    MotorHardwareError,
    SafetyFault,
    TransportError,
    WatchdogTrippedError,
)
from crane_hil.profiles.motors import ArmProfile
from crane_hil.runtime.fault_log import FaultLog
from crane_hil.runtime.loop import TickTiming
from crane_hil.runtime.reactions import Reaction
from crane_hil.runtime.timing import DEFAULT_WATCHDOG_S, resolve_max_state_age, state_age_limit
from crane_hil.transport.base import ArmState, WrenchSample

if TYPE_CHECKING:
    from crane_hil.model.robot import RobotModel

HOLD, RELEASE, TORQUE_OFF = Reaction.HOLD, Reaction.RELEASE, Reaction.TORQUE_OFF

#: logical "all"/"any" of a small array: the ufunc reductions that ndarray.all/any reach through a
#: Python-level wrapper, called directly (a third of the cost; the per-tick checks make ~20)
_all, _any = np.logical_and.reduce, np.logical_or.reduce

#: read failures a later tick may recover from: the run goes on until the state is too old. Any
#: other TransportError (the port gone, a watchdog trip, a hardware error) stops at once. A late
#: reply (BusLateError: too late for the period, or the answer to an earlier request) is such a
#: stale state; replies late for ``max_state_age`` on end stop the run (check_state_age)
TRANSIENT_BUS_ERRORS = (BusTimeoutError, BusCorruptError, BusLateError)


class State(enum.Enum):
    INITIALISING = "initialising"
    READY = "ready"
    RUNNING = "running"
    FAULTED = "faulted"
    STOPPED = "stopped"


#: the state every tick's checks set (a module constant: the class attribute lookup costs more)
_RUNNING = State.RUNNING


class TickSnapshot(NamedTuple):
    """What one tick saw and did; any field may be None when the tick failed before it."""

    t: float
    tick: int
    state: ArmState | None
    output: ControlOutput | None
    current: np.ndarray | None
    saturated: np.ndarray | None
    sensor: WrenchSample | None
    timing: TickTiming | None
    error: Exception | None = None
    sensor_error: Exception | None = None


@dataclass
class Supervisor:
    """Watches ticks; raises :class:`SafetyFault` with ``reaction`` set when a condition trips."""

    config: SafetyConfig
    arm_profile: ArmProfile
    period: float
    model: RobotModel
    #: whether the run reads a force sensor; without one (a real arm without --ft-port) there is
    #: no record to be late, and the force cap uses F̂ throughout
    has_sensor: bool = True
    state: State = State.INITIALISING
    reaction: Reaction | None = None
    detected_at: float | None = None
    fault_kind: str | None = None
    #: the last trip was a bus that stopped answering (see _trip)
    bus_silent: bool = False
    fault_log: FaultLog = field(init=False)

    def __post_init__(self) -> None:
        self.fault_log = FaultLog(self.config.history_ticks)
        self._sensor_ok_t: float | None = None  # tick time of the newest good force record
        self._sensor_force = 0.0  # N, its |F|
        #: N, |F| of the newest force sample (|F̂| of the newest output without a sensor): the
        #: contact force the state-age bound of :meth:`check_state_age` uses by default
        self.present_force = 0.0
        self.stale_samples = 0
        self._saturated_streak = 0  # ticks in a row with a goal current at its limit
        self.stale_ticks = 0
        # seconds. The session resolves "auto" and checks a number against the watchdog it
        # arms (safety_config); a config not from a session: "auto" at the default 100 ms, a
        # number checked against the period only (the watchdog is the session's to know)
        age = self.config.max_state_age
        self.max_state_age = resolve_max_state_age(age, self.period,
                                                   DEFAULT_WATCHDOG_S if age == "auto" else 0.0)
        self._q_low = np.asarray(self.model.q_lower) + math.radians(self.config.joint_limit_margin_deg)
        self._q_high = np.asarray(self.model.q_upper) - math.radians(self.config.joint_limit_margin_deg)
        self._dq_max = np.asarray(self.model.velocity_limit) * self.config.velocity_limit_scale
        # the quick path's bounds as Python floats (7-long comparisons are faster on lists)
        self._q_low_list, self._q_high_list = self._q_low.tolist(), self._q_high.tolist()
        self._dq_max_list = self._dq_max.tolist()
        self._frozen_streak = 0  # records in a row identical to the one before
        self._last_sample_t: float | None = None
        self._last_sample: WrenchSample | None = None
        self._box_low = np.asarray(self.config.workspace_min_m, dtype=float)
        self._box_high = np.asarray(self.config.workspace_max_m, dtype=float)
        self._box = tuple(zip(self._box_low.tolist(), self._box_high.tolist(), strict=True))
        self._box_finite = bool(_all(np.isfinite(self._box_low)) and _all(np.isfinite(self._box_high)))
        # below this squared distance (1e-9 relative under the limit) the retreat is clear
        self._retreat_clear_sq = (self.config.max_retreat_m * (1.0 - 1e-9)) ** 2
        self._last_raw: tuple[int, ...] | None = None
        # a read-only reading that passed is not checked again (a backend that reports the same
        # constant reading every tick, like the simulated bus, hands over the same array)
        self._checked_voltage: np.ndarray | None = None
        self._checked_temperature: np.ndarray | None = None
        self.state = State.READY

    # -- what the experiment calls ---------------------------------------------------------------
    def check_command(
        self, t: float, state: ArmState, output: ControlOutput, current: np.ndarray,
        saturated: np.ndarray,
    ) -> None:
        """Checks that must run *before* the command is written (a bad command is never sent)."""
        self.state = _RUNNING
        tau, current = np.asarray(output.tau), np.asarray(current)
        # one sum for both: finite exactly when every entry is (or it overflowed: then the
        # entry-wise checks decide)
        if not math.isfinite(sum(tau.tolist()) + sum(current.tolist())) and not (
            _all(np.isfinite(tau)) and _all(np.isfinite(current))
        ):
            self._trip(t, "non-finite command (NaN/inf in the model output or torque)", TORQUE_OFF)
        x_rsp = np.asarray(output.x_rsp)
        x0, x1, x2 = x_rsp.tolist()
        (l0, h0), (l1, h1), (l2, h2) = self._box
        # inside a finite box implies finite; the entry-wise check only when outside
        inside = l0 <= x0 <= h0 and l1 <= x1 <= h1 and l2 <= x2 <= h2
        if not (inside and self._box_finite) and not _all(np.isfinite(x_rsp)):
            self._trip(t, "non-finite reshaped command", TORQUE_OFF)
        c0, c1, c2 = np.asarray(output.x_cmd).tolist()
        d0, d1, d2 = x0 - c0, x1 - c1, x2 - c2
        # the retreat on Python floats is within a few ulp of the array form: well inside the
        # limit it decides alone; near it (or NaN) the array form below decides, as before
        if not d0 * d0 + d1 * d1 + d2 * d2 < self._retreat_clear_sq:
            self._check_retreat(t, x_rsp, output.x_cmd)
        low, high = self._box_low, self._box_high
        if not inside:
            self._trip(
                t,
                f"reshaped command {np.round(x_rsp * 1e3, 1).tolist()} mm outside the "
                f"workspace box {low.tolist()}..{high.tolist()} m",
                HOLD,
            )

    def _check_retreat(self, t: float, x_rsp: np.ndarray, x_cmd) -> None:
        away = x_rsp - np.asarray(x_cmd)
        retreat = math.sqrt(away.dot(away))  # np.linalg.norm's sqrt(x.x), without its wrapper
        if retreat > self.config.max_retreat_m:
            self._trip(
                t,
                f"reshaped command {retreat * 1e3:.0f} mm away from the command "
                f"(limit {self.config.max_retreat_m * 1e3:.0f} mm)",
                HOLD,
            )

    def observe(self, snap: TickSnapshot) -> None:
        """Called once per tick after it ran (also when it failed); raises SafetyFault."""
        self.observe_tick(snap.t, snap.tick, snap.state, snap.output, snap.current, snap.saturated,
                          snap.sensor, snap.error, snap.sensor_error)

    def observe_tick(
        self,
        t: float,
        tick: int,
        state: ArmState | None,
        output: ControlOutput | None,
        current: np.ndarray | None,
        saturated: np.ndarray | None,
        sensor: WrenchSample | None,
        error: Exception | None = None,
        sensor_error: Exception | None = None,
        recorded_row: int | None = None,
    ) -> None:
        """:meth:`observe` of the tick's values as they are (the loop's call: no snapshot is
        built); the fields of :class:`TickSnapshot`, its ``timing`` left out (no check needs it).
        ``recorded_row``: where the tick went in the fault log's row store (:attr:`FaultLog.rows
        <crane_hil.runtime.fault_log.FaultLog.rows>`), if the run records."""
        cfg = self.config
        self.fault_log.add(t, tick, state, output, current, sensor, error, recorded_row)
        if error is not None:
            if not isinstance(error, (TransportError, SafetyFault)):
                raise error
            if isinstance(error, SafetyFault):
                raise error
            if isinstance(error, TRANSIENT_BUS_ERRORS):
                self.stale_ticks += 1  # nothing was written; check_state_age bounds how long
            elif isinstance(error, MotorHardwareError):
                # the servo cut its own torque; the bus answers for the others: they hold the
                # arm (the stop leaves the faulted motor as it is, torque off, for a reboot)
                self._trip(t, f"motor hardware error ({error})", HOLD)
            elif isinstance(error, WatchdogTrippedError):
                # the host was silent past the watchdog and the arm went limp, but the bus
                # answers: the hold reaction restarts current control and damps the falling
                # arm, then the stop hands it to the servos
                self._trip(t, f"arm bus: {error}", HOLD)
            else:
                self._trip(t, f"arm bus failure: {error}", TORQUE_OFF, bus_silent=True)
        if saturated is not None:
            if True not in np.asarray(saturated).tolist():
                self._saturated_streak = 0
            else:
                self._saturated_streak += 1
                if self._saturated_streak >= cfg.saturation_streak:
                    joints = [f"J{i + 1}" for i in np.flatnonzero(saturated)]
                    self._trip(
                        t,
                        f"goal current saturated for {cfg.saturation_streak} ticks on {', '.join(joints)}",
                        RELEASE,
                    )
        if self.has_sensor:
            # a tick whose arm read failed never read the sensor: how long that may go on is the
            # state age's rule (check_state_age), not a sensor fault's
            if not isinstance(error, TRANSIENT_BUS_ERRORS):
                self._check_sensor(t, sensor, sensor_error)
        elif output is not None:
            f_hat = output.F_hat[:3]  # |F̂| as np.linalg.norm's sqrt(F.F), without its wrapper
            self.present_force = math.sqrt(f_hat.dot(f_hat))

    def check_state_age(
        self, t: float, age: float, force_n: float | None = None, bus_answers: bool = False,
        late: BusLateError | None = None,
    ) -> None:
        """The timing policy's stop: ``age`` (s) is how old the newest valid arm state is, on the
        loop's clock; ``force_n`` (N) the present contact force (0 without contact; default
        :attr:`present_force`, from the ticks observed). With ``bus_answers`` (a fresh state came
        in after a blind interval: the host froze) the reaction is a release; while the bus does
        not answer, torque off. ``late``: the tick's read got a reply, too late to use (the
        bus answers, slowly): a release too, and the message names the likely cause."""
        cfg = self.config
        if force_n is None:
            force_n = self.present_force
        limit = state_age_limit(self.max_state_age, cfg.max_blind_impulse, force_n)
        if age > limit:
            why = (f"safety.max_state_age {self.max_state_age * 1e3:.1f} ms"
                   if limit >= self.max_state_age else
                   f"{cfg.max_blind_impulse:g} N*s at the present {force_n:.1f} N")
            if late is not None:
                self._trip(t, f"newest valid arm state is {age * 1e3:.1f} ms old (limit "
                              f"{limit * 1e3:.1f} ms: {why}): the bus answers too late to "
                              f"control ({late})", RELEASE)
                return
            self._trip(t, f"newest valid arm state is {age * 1e3:.1f} ms old (limit "
                          f"{limit * 1e3:.1f} ms: {why}); the Bus Watchdog may have stopped the "
                          "motors", RELEASE if bus_answers else TORQUE_OFF,
                       bus_silent=not bus_answers)

    def finish(self) -> None:
        self.state = State.STOPPED

    # -- internals -------------------------------------------------------------------------------
    def check_state(self, t: float, st: ArmState) -> None:
        """Checks on a fresh read, before the model sees it: NaN, hardware errors, joint limits,
        joint speed, supply voltage, temperature."""
        cfg = self.config
        self.state = _RUNNING
        # the common case in a few operations: q inside its band and |dq| <= dq_max (the rule
        # below; false for NaN), finite currents, no hardware error, readings already checked;
        # anything else goes through every rule below, in order, for its verdict and its message
        q, dq = st.q.tolist(), st.dq.tolist()
        if (
            all(map(le, self._q_low_list, q))
            and all(map(le, q, self._q_high_list))
            and all(map(le, map(abs, dq), self._dq_max_list))
            and math.isfinite(sum(st.current.tolist()))  # _finite's common case
            and not any(st.hardware_error)
            and st.input_voltage is self._checked_voltage
            and st.temperature is self._checked_temperature
        ):
            return
        if not (_all(np.isfinite(st.q)) and _all(np.isfinite(st.dq)) and _all(np.isfinite(st.current))):
            self._trip(t, "non-finite joint state (NaN/inf)", TORQUE_OFF)
        if any(st.hardware_error):
            errors = [(i, b) for i, b in enumerate(st.hardware_error) if b]
            text = ", ".join(f"J{i + 1}: 0x{b:02X}" for i, b in errors)
            # the servo has cut its own torque (shutdown) but the bus answers for the others: a
            # controlled stop holds the healthy joints; the faulted one waits for its reboot
            self._trip(t, f"motor hardware error ({text})", HOLD)
        outside = (st.q < self._q_low) | (st.q > self._q_high)
        if _any(outside):
            j = int(np.flatnonzero(outside)[0])
            self._trip(
                t,
                f"J{j + 1} at {math.degrees(st.q[j]):.1f} deg is within "
                f"{cfg.joint_limit_margin_deg:.1f} deg of its limit",
                HOLD,
            )
        too_fast = np.abs(st.dq) > self._dq_max
        if _any(too_fast):
            j = int(np.flatnonzero(too_fast)[0])
            self._trip(
                t, f"J{j + 1} at {st.dq[j]:.2f} rad/s exceeds {self._dq_max[j]:.2f} rad/s", HOLD
            )
        voltage, temperature = st.input_voltage, st.temperature
        if voltage is not self._checked_voltage:
            v = _finite_readings(voltage)
            if v.size and (v.min() < cfg.voltage_range_v[0] or v.max() > cfg.voltage_range_v[1]):
                self._trip(
                    t,
                    f"input voltage {v.min():.1f}..{v.max():.1f} V outside "
                    f"{cfg.voltage_range_v[0]}..{cfg.voltage_range_v[1]} V",
                    HOLD,  # the bus works: a controlled stop (category 2)
                )
            self._checked_voltage = _if_read_only(voltage)
        if temperature is not self._checked_temperature:
            temp = _finite_readings(temperature)
            if temp.size and temp.max() > cfg.max_temperature_c:
                self._trip(
                    t,
                    f"motor temperature {temp.max():.0f} degC above {cfg.max_temperature_c:.0f} degC",
                    HOLD,  # the bus works: a controlled stop (category 2)
                )
            self._checked_temperature = _if_read_only(temperature)

    def _check_sensor(self, t: float, sample: WrenchSample | None, error: Exception | None) -> None:
        cfg = self.config
        failed = error is not None
        stale = False
        if sample is not None:
            if not (
                math.isfinite(sum(sample.force.tolist()) + sum(sample.torque.tolist()))
                or (_finite(sample.force) and _finite(sample.torque))
            ):
                self._trip(t, "non-finite force sensor sample", RELEASE)
            if True in sample.saturated:
                axes = [
                    n
                    for n, s in zip(
                        ("Fx", "Fy", "Fz", "Mx", "My", "Mz"), sample.saturated, strict=True
                    )
                    if s
                ]
                self._trip(t, f"force sensor saturated on {', '.join(axes)}", RELEASE)
            # the drivers never return a record twice (a read waits, at most its deadline of
            # two periods, for a newer one); a sample no newer than the last one is stale
            # (the same record again, or an older one; two records read at one instant of
            # simulated time, as after a skipped deadline, are both new)
            if self._last_sample_t is not None and (
                sample is self._last_sample or sample.t < self._last_sample_t
            ):
                stale = True
            # every new record's force counts, stale or not (np.linalg.norm's sqrt(F.F); ndarray.dot
            # is the same BLAS dot as @ for vectors, at less cost)
            self.present_force = force = math.sqrt(sample.force.dot(sample.force))
            self._last_sample_t = sample.t
            self._last_sample = sample
            if sample.raw:
                same = sample.raw == self._last_raw
                self._last_raw = sample.raw
                self._frozen_streak = self._frozen_streak + 1 if same else 0
                if same and self._frozen_streak >= cfg.sensor_frozen_ticks:
                    self._trip(
                        t,
                        f"force sensor frozen: {cfg.sensor_frozen_ticks} identical "
                        "records in a row",
                        RELEASE,
                    )
        # the timing policy for the force too: a late or missing record is ridden out (the force
        # cap falls back to F̂) until the newest good one is older than the state-age limit
        if sample is not None and not (failed or stale):
            self._sensor_ok_t = t
            self._sensor_force = force
            return
        self.stale_samples += 1
        if self._sensor_ok_t is None:
            self._sensor_ok_t = t - self.period  # the tare's records came just before
        age = t - self._sensor_ok_t
        limit = state_age_limit(self.max_state_age, cfg.max_blind_impulse, self._sensor_force)
        if age > limit + 1e-9:
            why = error if failed else "no new record since the previous tick"
            self._trip(t, f"force sensor stale or silent for {age * 1e3:.1f} ms (limit "
                               f"{limit * 1e3:.1f} ms): {why}", RELEASE)

    def _trip(self, t: float, message: str, reaction: Reaction, bus_silent: bool = False) -> None:
        """Fault: raise SafetyFault with ``reaction``. ``bus_silent``: the cause is a bus that
        stopped answering (no valid state, a failed transaction), nothing the arm did: the
        run's stop then asks the bus once more before it cuts the power (:attr:`bus_silent`)."""
        if self.state is State.FAULTED:
            return
        self.state = State.FAULTED
        self.bus_silent = bus_silent
        self.reaction = reaction
        self.detected_at = t
        self.fault_kind = message
        unless = " unless the bus answers again (then the stop holds the arm)" if bus_silent else ""
        raise SafetyFault(f"{message} at t = {t:.3f} s; reaction: {reaction}{unless}")


def _finite(values: np.ndarray) -> bool:
    """Every entry finite: the sum is finite exactly then (NaN and inf carry through), unless it
    overflows; only then the entry-wise check decides."""
    return math.isfinite(sum(values.tolist())) or bool(_all(np.isfinite(values)))


def _if_read_only(values: np.ndarray) -> np.ndarray | None:
    return None if values.flags.writeable else values


def _finite_readings(values: np.ndarray) -> np.ndarray:
    """The finite entries of a per-joint reading (NaN where a joint was not read this tick); the
    whole array, without indexing, in the common case that every entry is finite."""
    if math.isfinite(values.min()) and math.isfinite(values.max()):
        return values
    return values[np.isfinite(values)] if not np.isnan(values).all() else values[:0]

"""The CRANE-X7's seven Dynamixel motors (IDs 2..8) on a pseudo-terminal, backed by a plant.

:class:`DynamixelBusEmulator` opens a pty (``os.openpty``; the slave fd stays open so the master
never reads EIO when a client closes its port, facts sec. 3.7), puts it in raw mode and serves
Protocol 2.0 from one thread: Ping (unicast and broadcast), Read, Write, Reboot, Sync Read, Fast
Sync Read, Sync Write, Bulk Read, Fast Bulk Read, Bulk Write. Register semantics live in
:class:`~crane_hil.emulator.dxl_motor.DxlMotor`.

Answers first: against wall time a read (Ping, Read, Sync/Bulk Read) is answered from the present
values the motors have, and the physics catches up after the reply has gone out; between packets
the thread wakes at every physics step that falls due, so those values are never more than one
physics step (1 ms) old and no reply waits for physics or for the ground-truth log (which is
written by a thread of its own). Writes catch the physics up first, so a new goal current acts
from the instant it arrived. Reply latency (packet read to status written) is measured;
:meth:`DynamixelBusEmulator.reply_latency` gives p50/p99/max, reported with the ``stop`` event.

Physics: each motor's effective goal current times the joint's torque constant (the arm profile's
Kt) is the plant's joint torque, held until it changes (0 with torque off). The plant is advanced
either against wall time (default: before every packet is handled and every ``period`` while idle,
``plant.advance_to(elapsed)``) or in lock-step (``lockstep=True``: each Sync Write of Goal Current
advances it by exactly ``period`` and nothing else does).

Against wall time the plant stays at rest at ``q0`` until the first Torque Enable = 1 any motor
accepts (``hold_until_torque=True``, the default): the arm is held at the start posture, as an
operator's hand or a stand would hold a real one, instead of falling while the driver sets up.
That moment starts the *run clock* (:meth:`DynamixelBusEmulator.run_time`): plant time, the
ground-truth log and fault times (``at=``) all count from it. After it the physics never stops,
whatever the motors do (an arm whose torque goes off falls).

The emulator clock (Realtime Tick, Bus Watchdog) is wall time since ``start()`` or, in lock-step,
the plant's time; so in lock-step the watchdog trips only once the plant moves without the driver:
while every motor holds a position (after a stop) each idle period, and each read of the present
position, steps the plant by one period.

Wire time (``wire_time=True``): a packet occupies the bus for 10 bits per byte at ``baud``; each
status packet waits for the request (and the previous reply) plus the motor's Return Delay Time
(2 us per LSB), and is written to the pty when its last byte would have arrived.

Faults (:class:`~crane_hil.emulator.faults.Fault`, from ``faults=`` or
:meth:`DynamixelBusEmulator.inject` at run time; kinds and the text form in
:mod:`crane_hil.emulator.faults`): reply faults, motor faults (``hwerror``, ``voltage``), the port
going away (``disconnect``), and force-sensor faults, which are handed to ``sensor_faults`` (a
callable) when they fire.

Ground truth: with ``truth=`` (a :class:`TruthSink`, e.g. :class:`~crane_hil.emulator.truth.
TruthLog`) the plant and motor state are sampled every ``truth_period`` of plant time from the run
start, and events (start, faults, watchdog trips, stop) are reported with their run-clock time.
"""

from __future__ import annotations

import array
import collections
import errno
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from crane_hil.emulator import protocol2 as p2
from crane_hil.emulator.dxl_motor import DxlMotor
from crane_hil.emulator.faults import (
    FAULT_FORMS,
    FAULT_KINDS,
    REPLY_KINDS,
    SENSOR_KINDS,
    WRITE_KINDS,
    Fault,
    parse_fault,
)
from crane_hil.emulator.server import PtyServer
from crane_hil.emulator.truth import TruthSample
from crane_hil.model.postures import START_POSTURE_DEG
from crane_hil.profiles.motors import ArmProfile, load_arm_profile
from crane_hil.recording.log import unix_time_ns
from crane_hil.sim.interface import Plant
from crane_hil.sim.servo import POSITION_MODES, SERVO_PERIOD_S, Drive

#: a watchdog trips once the silence exceeds its timeout: checked this long after it, s
WATCHDOG_MARGIN_S = 1e-4
__all__ = ["FAULT_FORMS", "FAULT_KINDS", "DynamixelBusEmulator", "Fault", "parse_fault"]


class TruthSink(Protocol):
    """Where the ground truth goes (:class:`~crane_hil.emulator.truth.TruthLog` is one)."""

    def on_sample(self, sample: TruthSample) -> None: ...

    def on_event(self, t: float, kind: str, message: str, data: dict[str, Any]) -> None: ...

    def on_run_start(self, zero_ns: int) -> None:
        """The run's clock starts (t = 0, the first torque enable) at Unix time ``zero_ns``."""


class DynamixelBusEmulator(PtyServer):
    """Seven emulated motors on a pty. ``start()`` returns the slave path for the client.

    plant: the physics (a :class:`~crane_hil.sim.interface.Plant`); it is reset to ``q0`` (rad,
    default :data:`START_POSTURE_DEG`) on ``start()`` unless ``reset_plant=False``.
    profile: arm profile name or object; stuff_replies: byte-stuff status packets as real motors
    do; wire_time / baud: emulate the wire; lockstep / period: see the module docstring;
    hold_until_torque: keep the plant at rest until the first torque enable (wall-time mode).
    truth / truth_period: ground-truth sink and its sampling period (s of plant time; default
    ``period``); sensor_faults: called with each ``ft-*`` fault when it fires.
    ``events`` keeps every reported event as (t, kind, message, data), t on the run clock.
    """

    thread_name = "dxl-bus-emulator"
    raw_master = True

    def __init__(self, plant: Plant, profile: str | ArmProfile = "crane_x7",
                 stuff_replies: bool = True, wire_time: bool = False, baud: int = 3_000_000,
                 lockstep: bool = False, period: float = 0.002, faults: tuple[Fault, ...] = (),
                 q0: np.ndarray | None = None, reset_plant: bool = True,
                 hold_until_torque: bool = True, truth: TruthSink | None = None,
                 truth_period: float | None = None,
                 sensor_faults: Callable[[Fault], None] | None = None) -> None:
        super().__init__()
        self.plant = plant
        self.arm = load_arm_profile(profile) if isinstance(profile, str) else profile
        self.stuff_replies = stuff_replies
        self.wire_time = wire_time
        self.baud = baud
        self.lockstep = lockstep
        self.period = float(period)
        self.q0 = np.radians(START_POSTURE_DEG) if q0 is None else np.asarray(q0, dtype=float)
        self.reset_plant = reset_plant
        self.hold_until_torque = hold_until_torque
        self.truth = truth
        self.truth_period = float(truth_period or period)
        self.sensor_faults = sensor_faults
        self.motors: dict[int, DxlMotor] = {
            j.dxl_id: DxlMotor(j.motor, j.dxl_id, drive=_drive(j)) for j in self.arm.joints
        }
        self._index = {j.dxl_id: i for i, j in enumerate(self.arm.joints)}
        self._joint_motors = [self.motors[j.dxl_id] for j in self.arm.joints]
        self._counts: list[int] = [0] * self.arm.n_joints
        self._faults: list[Fault] = list(faults)
        # the RAM the motors refresh when read: Realtime Tick ... Present Temperature
        table = self.arm.joints[0].motor.registers
        self._present_area = (table["realtime_tick"].address, table["present_temperature"].end)
        self._faults_lock = threading.Lock()
        self.ticks = 0
        self.write_log: collections.deque[tuple[float, int, int, bytes]] = collections.deque(
            maxlen=20000)
        self.events: collections.deque[tuple[float, str, str, dict]] = collections.deque(
            maxlen=1000)
        self.stats = collections.Counter()
        self._t0 = 0.0
        self._plant_t0 = 0.0
        self._run_origin: float | None = None   # emulator clock at the first torque enable
        self._truth_t0 = 0.0                    # plant time at the first torque enable
        self._next_sample = 0
        self._impulse0 = np.zeros(3)
        self._last_instruction_at = 0.0
        self._tripped: set[int] = set()
        self._disconnected = False
        self._bus_free_at = 0.0
        self._torques = np.zeros(self.arm.n_joints)
        self.error: BaseException | None = None
        self._latency = array.array("d")  # s from a request's arrival to its reply written
        self._arrived = 0.0

    # -- lifecycle (start/stop: PtyServer) -------------------------------------------------

    @property
    def disconnected(self) -> bool:
        """True once a ``disconnect`` fault closed the pty."""
        return self._disconnected

    def _before_serving(self) -> None:
        """Reset the plant and the motors' clocks (``start()`` then serves on the pty)."""
        with self.plant.lock:
            if self.reset_plant:
                self.plant.reset(self.q0)
            self.plant.apply_joint_torques(np.zeros(self.arm.n_joints))
            self._plant_t0 = self.plant.time
        self._t0 = time.monotonic()
        now = self.now()
        self._last_instruction_at = now
        for motor in self.motors.values():
            motor.last_instruction_at = now
            motor.tick_origin = now
        self._refresh_present(now)

    def _after_serving(self) -> None:
        if self.lockstep and self._run_origin is not None:
            # in lock-step the plant (and the truth) stands still between Goal Current writes:
            # one more sample records the motors as the driver left them
            self._sample_due(self.plant.time)
        self._emit("stop", "emulator stopped", ticks=self.ticks,  # to the truth sink
                   reply_latency_us=self.reply_latency())

    def reply_latency(self) -> dict[str, float | int]:
        """Reply latency so far, µs (p50, p99, max) over ``n`` replies: from the moment the
        request's bytes were read to its status packet written."""
        if not self._latency:
            return {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0}
        values = np.frombuffer(self._latency, dtype=float) * 1e6
        p50, p99 = np.percentile(values, [50, 99])
        return {"n": int(values.size), "p50": round(float(p50), 1), "p99": round(float(p99), 1),
                "max": round(float(values.max()), 1)}

    # -- clocks and physics ------------------------------------------------------------------
    def now(self) -> float:
        """Emulator clock, s: wall time since start, or plant time in lock-step mode."""
        if self.lockstep:
            return self.plant.time - self._plant_t0
        return time.monotonic() - self._t0

    def run_time(self) -> float | None:
        """Run clock, s: since the first torque enable the emulator accepted (None before)."""
        if self._run_origin is None:
            return None
        return self.now() - self._run_origin

    def _start_run(self, now: float) -> None:
        """The first Torque Enable = 1: start the run clock (and the physics, if held)."""
        self._run_origin = now
        with self.plant.lock:
            self._truth_t0 = self.plant.time
        self._next_sample = 0
        if self.truth is not None:
            self.truth.on_run_start(unix_time_ns())
        self._emit("start", "first torque enable: the run clock starts", at=now, ticks=self.ticks)
        self._sample_due(self._truth_t0)

    def _advance_wall(self, at: float) -> None:
        """Advance the plant to emulator-clock time ``at`` (wall-time mode; no-op in lock-step
        and, with ``hold_until_torque``, before the run starts)."""
        if self.lockstep:
            return
        if self._run_origin is None:
            if self.hold_until_torque:
                return
            target = self._plant_t0 + at
        else:
            target = self._truth_t0 + at - self._run_origin
        self._advance_plant(target)

    def _catch_up(self) -> float:
        """Advance the plant to now; a Bus Watchdog that expired since the last instruction trips
        on the way, at its deadline (in the physics and in the events too), however late this
        thread got to run. Returns now (emulator clock)."""
        now = self.now()
        while True:
            timeouts = [t for m in self._joint_motors if (t := m.watchdog_timeout_s) is not None]
            if not timeouts:
                break
            deadline = self._last_instruction_at + min(timeouts) + WATCHDOG_MARGIN_S
            if deadline > now:
                break
            self._advance_wall(deadline)
            for motor in self._joint_motors:
                motor.update_clock(deadline)
            self._check_watchdogs(self._last_instruction_at, deadline)
            self._update_torques()
        self._advance_wall(now)
        return now

    def _advance_plant(self, target: float) -> None:
        """Step the plant to ``target`` (plant time, s), sampling the truth on the way."""
        with self.plant.lock:
            if self.truth is not None and self._run_origin is not None:
                while True:
                    at = self._truth_t0 + self._next_sample * self.truth_period
                    if at > target + 1e-9:
                        break
                    self.plant.advance_to(at)
                    self._sample_due(at)
            self.plant.advance_to(target)

    def _sample_due(self, at: float) -> None:
        """Hand the truth sink sample number ``_next_sample`` (plant time ``at``)."""
        if self.truth is None:
            return
        arm, motors = self.arm, self._joint_motors
        with self.plant.lock:
            q, dq = self.plant.joint_positions(), self.plant.joint_velocities()
            force, impulse = self.plant.contact_force(), self.plant.contact_impulse()
        if self._next_sample == 0:
            self._impulse0 = impulse
        self.truth.on_sample(TruthSample(
            t=self._next_sample * self.truth_period, tick=self._next_sample, q=q, dq=dq,
            current=arm.counts_to_current([m.effective_goal_current() for m in motors]),
            goal_current=arm.counts_to_current([m.value("goal_current") for m in motors]),
            torque_enabled=tuple(m.torque_on for m in motors),
            watchdog_tripped=tuple(m.watchdog_tripped for m in motors),
            operating_mode=tuple(m.operating_mode for m in motors),
            hardware_error=tuple(m.hardware_error for m in motors),
            force=force, impulse=impulse - self._impulse0))
        self._next_sample += 1

    def _refresh_present(self, now: float) -> None:
        with self.plant.lock:
            q = self.plant.joint_positions()
            dq = self.plant.joint_velocities()
        pos = self.arm.q_to_counts(q)
        vel = self.arm.dq_to_counts(dq)
        for dxl_id, motor in self.motors.items():
            i = self._index[dxl_id]
            motor.set_present(pos[i], vel[i], now)

    def _update_torques(self) -> None:
        """Hand the plant the motors' torques: held currents in current mode; the servos' own
        position loop, run by the plant every servo period, while any motor holds a position."""
        if any(motor.holds_position for motor in self._joint_motors):
            if self.plant.torque_law is None:
                with self.plant.lock:
                    self.plant.set_torque_law(self._servo_torques, SERVO_PERIOD_S)
            return
        if self.plant.torque_law is not None:
            with self.plant.lock:
                self.plant.set_torque_law(None)
            self._counts = None  # re-apply the held currents below
        counts = [motor.effective_goal_current() for motor in self._joint_motors]
        if counts == self._counts:
            return
        self._counts = counts
        tau = self.arm.current_to_torque(self.arm.counts_to_current(np.array(counts)))
        if not np.array_equal(tau, self._torques):
            self._torques = tau
            with self.plant.lock:
                self.plant.apply_joint_torques(tau)

    def _servo_torques(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The plant's torque law while a motor holds a position: joint torques, N*m (7,).
        Scalar Python floats: this runs every servo period."""
        tau = [0.0] * self.arm.n_joints
        for i, (joint, motor, qi, dqi) in enumerate(zip(self.arm.joints, self._joint_motors,
                                                         q.tolist(), dq.tolist(), strict=True)):
            d = joint.direction
            if motor.holds_position:
                counts = d * qi / joint.motor.position_unit_rad + joint.zero_count
                tau[i] = d * motor.servo.torque(motor.position_registers(), counts, d * dqi)
            else:
                tau[i] = _current_torque(joint, motor.effective_goal_current())
        self._torques = np.array(tau)
        return self._torques

    @property
    def joint_torques(self) -> np.ndarray:
        """The torque the motors currently apply to the plant, N*m, (7,)."""
        return self._torques.copy()

    # -- events ------------------------------------------------------------------------------
    def _emit(self, kind: str, message: str, at: float | None = None, **data: Any) -> None:
        """Report an event; ``at``: when it happened (emulator clock; default now)."""
        origin = self._run_origin
        t = 0.0 if origin is None else max(0.0, (self.now() if at is None else at) - origin)
        self.events.append((t, kind, message, data))
        if self.truth is not None:
            self.truth.on_event(t, kind, message, data)

    def _check_watchdogs(self, last_instruction: float, now: float) -> None:
        """Report motors whose Bus Watchdog tripped since the last check (an ``/events`` entry
        with the run-clock time of the trip and of the last instruction packet before it)."""
        tripped = {i for i, m in self.motors.items() if m.watchdog_tripped}
        new = sorted(tripped - self._tripped)
        self._tripped = tripped
        if not new:
            return
        origin = self._run_origin if self._run_origin is not None else 0.0
        limp = [i for i in new if self.motors[i].operating_mode not in POSITION_MODES]
        what = ("goal current 0, the joints go limp" if len(limp) == len(new) else
                "the position loops brake and hold" if not limp else
                f"ID(s) {limp} limp (current mode), the others hold")
        self._emit("watchdog", f"Bus Watchdog tripped on ID(s) {new}: {what}", at=now,
                   ids=new, last_instruction_t=last_instruction - origin,
                   silent_s=now - last_instruction)

    def _physics_due_in(self, now: float) -> float:
        """Seconds until the next physics step falls due on the wall clock (inf in lock-step or
        while the plant is held before the run)."""
        if self.lockstep or self._run_origin is None:
            return float("inf")
        ahead = self.plant.time + self.plant.timestep - self._truth_t0
        return max(0.0, ahead - (now - self._run_origin))

    def _watchdog_wake(self, now: float) -> float:
        """Seconds until the earliest armed watchdog would trip or the next physics step falls
        due (``period`` if none is sooner)."""
        wait = min(self.period, self._physics_due_in(now))
        for motor in self.motors.values():
            timeout = motor.watchdog_timeout_s
            if timeout is not None:
                due = self._last_instruction_at + timeout + WATCHDOG_MARGIN_S - now
                wait = min(wait, max(due, 0.0))
        return wait

    # -- faults ------------------------------------------------------------------------------
    def inject(self, kind: str | Fault, **options) -> Fault:
        """Add a fault at run time: ``inject("drop", dxl_id=3, count=5)`` or a :class:`Fault`."""
        fault = kind if isinstance(kind, Fault) else Fault(kind, **options)
        with self._faults_lock:
            self._faults.append(fault)
        return fault

    def clear_faults(self) -> None:
        with self._faults_lock:
            self._faults.clear()

    def _apply_timed_faults(self, now: float) -> None:
        """Fire the faults that are due: motor, port and sensor faults act once and are removed;
        reply faults are announced once and then wait for replies to consume them."""
        run_t = self.run_time()
        with self._faults_lock:
            due = [f for f in self._faults if not f.announced and f.due(run_t, self.ticks)]
            for fault in due:
                fault.announced = True
                if fault.kind not in REPLY_KINDS + WRITE_KINDS:
                    self._faults.remove(fault)
        for fault in due:
            self._fire(fault)

    def _fire(self, fault: Fault) -> None:
        if fault.kind == "hwerror":
            motor = self.motors.get(fault.dxl_id)  # type: ignore[arg-type]
            if motor is not None:
                motor.raise_hardware_error(fault.bits, persist=fault.persist)
            self.stats["hwerror_injected"] += 1
        elif fault.kind == "voltage":
            for dxl_id, motor in self.motors.items():
                if fault.dxl_id in (None, dxl_id):
                    motor.set_input_voltage(fault.volts)
        elif fault.kind == "disconnect":
            self._disconnected = True
            self._close_endpoint()
        elif fault.kind in SENSOR_KINDS and self.sensor_faults is not None:
            self.sensor_faults(fault)
        self._emit("fault", f"fault injected: {fault.describe()}", fault=fault.describe())

    def _misses_write(self, dxl_id: int) -> bool:
        """Whether motor ``dxl_id`` misses this write (a due ``deaf`` fault: every every-th)."""
        run_t = self.run_time()
        with self._faults_lock:
            for fault in self._faults:
                if fault.kind == "deaf" and fault.dxl_id == dxl_id and fault.due(run_t, self.ticks):
                    fault.heard += 1
                    if fault.heard % fault.every == 0:
                        self.stats["writes_missed"] += 1
                        return True
        return False

    def _take_reply_fault(self, ids: list[int], now: float) -> tuple[bool, bool, float]:
        """(drop, corrupt, delay_s) for a reply carrying data of ``ids``; consumes counts."""
        drop = corrupt = False
        delay = 0.0
        run_t = self.run_time()
        first = []  # faults that take effect before the packet handling announced them
        with self._faults_lock:
            for fault in list(self._faults):
                if fault.kind not in REPLY_KINDS or not fault.due(run_t, self.ticks):
                    continue
                if not fault.announced:
                    fault.announced = True
                    first.append(fault)
                if fault.dxl_id is not None and fault.dxl_id not in ids:
                    continue
                if fault.kind == "drop":
                    drop = True
                elif fault.kind == "corrupt":
                    corrupt = True
                else:
                    delay = max(delay, fault.ms / 1000.0)
                fault.count -= 1
                if fault.count <= 0:
                    self._faults.remove(fault)
        for fault in first:  # its event says when it took effect (a delay's sleep comes after)
            self._fire(fault)
        return drop, corrupt, delay

    # -- serving -----------------------------------------------------------------------------
    def _serve(self) -> None:
        parser = p2.PacketParser()
        try:
            while not self._stop.is_set():
                if self._disconnected:
                    self._stop.wait(self._watchdog_wake(self.now()))
                    self._idle()
                    continue
                ready, _, _ = select.select([self._master], [], [],
                                            self._watchdog_wake(self.now()))
                now_wall = time.monotonic()
                if not ready:
                    self._idle()
                    continue
                try:
                    data = os.read(self._master, 4096)  # type: ignore[arg-type]
                except OSError as exc:
                    if exc.errno == errno.EIO:  # no slave open (cannot happen: we keep one)
                        time.sleep(self.period)
                        continue
                    raise
                self.stats["rx_bytes"] += len(data)
                for packet in parser.feed(data):
                    self._handle(packet, now_wall)
                    if self._disconnected:
                        break
                self.stats["crc_errors"] = parser.crc_errors
        except BaseException as exc:  # keep the failure for the owner: never die silently
            self.error = exc
            raise

    def _all_held(self) -> bool:
        """The run has started and every motor's own position loop drives its joint."""
        return self._run_origin is not None and all(m.holds_position for m in self._joint_motors)

    def _idle(self) -> None:
        if self.lockstep and self._all_held():
            # the servos' own position loops need no host: in lock-step, while every motor holds
            # a position (after a stop), each idle period steps the plant by one period, so the
            # held arm's physics (and its watchdog, on plant time) go on without the driver
            self._advance_plant(self.plant.time + self.period)
        now = self._catch_up()
        self._apply_timed_faults(now)
        for motor in self.motors.values():
            motor.update_clock(now)
        self._check_watchdogs(self._last_instruction_at, now)
        self._update_torques()

    def _watchdog_due(self, now: float) -> bool:
        """An armed Bus Watchdog has expired since the last instruction (not yet handled)."""
        for motor in self._joint_motors:
            timeout = motor.watchdog_timeout_s
            if timeout is not None and self._last_instruction_at + timeout + WATCHDOG_MARGIN_S <= now:
                return True
        return False

    def _handle(self, packet: p2.Packet, arrived: float) -> None:
        self.stats["packets"] += 1
        if not packet.crc_ok:
            return  # a device ignores a packet with a bad CRC (choice; see facts sec. 2.4)
        self._arrived = arrived
        answer_first = (packet.instruction in _READS and not self.lockstep
                        and not self._watchdog_due(self.now()))
        now = self.now() if answer_first else self._catch_up()
        self._apply_timed_faults(now)
        if self._disconnected:
            return
        for motor in self.motors.values():
            motor.heard_instruction(now)
        self._check_watchdogs(self._last_instruction_at, now)
        self._last_instruction_at = now
        request_bytes = len(packet.body) + 9
        if self.wire_time:
            start = max(arrived, self._bus_free_at)
            self._bus_free_at = start + request_bytes * 10.0 / self.baud
        inst, params, dxl_id = packet.instruction, packet.params, packet.dxl_id
        broadcast = dxl_id == p2.BROADCAST_ID
        handler = {
            p2.PING: self._ping, p2.READ: self._read, p2.WRITE: self._write,
            p2.REBOOT: self._reboot, p2.SYNC_READ: self._sync_read,
            p2.FAST_SYNC_READ: self._sync_read, p2.SYNC_WRITE: self._sync_write,
            p2.BULK_READ: self._bulk_read, p2.FAST_BULK_READ: self._bulk_read,
            p2.BULK_WRITE: self._bulk_write,
        }.get(inst)
        if handler is None:
            motor = self.motors.get(dxl_id)
            if motor is not None and motor.status_return_level == 2:
                self._send([(dxl_id, p2.build_status(dxl_id, motor.error_byte(p2.ERR_INSTRUCTION),
                                                     stuff=self.stuff_replies))], now)
            return
        handler(inst, dxl_id, params, broadcast, now)
        self._update_torques()
        if answer_first:
            self._catch_up()  # the reply is out: now the physics

    def _refresh_if_present(self, address: int, length: int, now: float) -> None:
        low, high = self._present_area
        if address < high and address + length > low:
            self._refresh_present(now)

    # instruction handlers: (inst, id, params, broadcast, now)
    def _ping(self, inst, dxl_id, params, broadcast, now) -> None:
        ids = sorted(self.motors) if broadcast else [dxl_id]
        replies = []
        for i in ids:
            motor = self.motors.get(i)
            if motor is None:
                continue
            model = motor.value("model_number")
            body = bytes((model & 0xFF, model >> 8, motor.value("firmware_version")))
            replies.append((i, p2.build_status(i, motor.error_byte(), body, self.stuff_replies)))
        self._send(replies, now)

    def _read(self, inst, dxl_id, params, broadcast, now) -> None:
        motor = self.motors.get(dxl_id)
        if broadcast or motor is None or motor.status_return_level < 1 or len(params) != 4:
            return
        address, length = _word(params, 0), _word(params, 2)
        self._step_if_position_read(address, length)
        self._refresh_if_present(address, length, now)
        error, data = motor.read(address, length)
        self._send([(dxl_id, p2.build_status(dxl_id, error, data, self.stuff_replies))], now)

    def _write(self, inst, dxl_id, params, broadcast, now) -> None:
        if len(params) < 3:
            return
        address, data = _word(params, 0), params[2:]
        targets = sorted(self.motors) if broadcast else [dxl_id]
        for i in targets:
            motor = self.motors.get(i)
            if motor is None:
                continue
            error = self._write_motor(motor, address, data, now)
            if error is not None and not broadcast and motor.status_return_level == 2:
                self._send([(i, p2.build_status(i, error, b"", self.stuff_replies))], now)

    def _write_motor(self, motor: DxlMotor, address: int, data: bytes, now: float) -> int | None:
        """The motor takes the write: its error byte; None if it never heard it."""
        if self._misses_write(motor.dxl_id):
            return None
        error = motor.write(address, data)
        self.write_log.append((now, motor.dxl_id, address, bytes(data)))
        if self._run_origin is None and motor.torque_on:
            self._start_run(now)
        return error

    def _reboot(self, inst, dxl_id, params, broadcast, now) -> None:
        targets = sorted(self.motors) if broadcast else [dxl_id]
        for i in targets:
            motor = self.motors.get(i)
            if motor is None:
                continue
            if not broadcast and motor.status_return_level == 2:
                self._send([(i, p2.build_status(i, motor.error_byte(), b"", self.stuff_replies))],
                           now)
            motor.reboot(now)
            self.write_log.append((now, i, -1, b"reboot"))

    def _step_if_position_read(self, address: int, length: int) -> None:
        """Stepped mode with the servos in charge (a held arm, moved or watched by polling): each
        read of the present position, a group's or one motor's, steps the plant one period, as a
        Goal Current write does."""
        position = self.arm.registers.present_position.address
        if self.lockstep and address <= position < address + length and self._all_held():
            self._advance_plant(self.plant.time + self.period)

    def _sync_read(self, inst, dxl_id, params, broadcast, now) -> None:
        if not broadcast or len(params) < 5:
            return
        address, length = _word(params, 0), _word(params, 2)
        ids = list(params[4:])
        self._step_if_position_read(address, length)
        self._refresh_if_present(address, length, now)
        blocks = [self._block(i, address, length) for i in ids]
        self._send_blocks(inst == p2.FAST_SYNC_READ, blocks, now)

    def _bulk_read(self, inst, dxl_id, params, broadcast, now) -> None:
        if not broadcast or len(params) % 5:
            return
        blocks = []
        for k in range(0, len(params), 5):
            i, address, length = params[k], _word(params, k + 1), _word(params, k + 3)
            self._refresh_if_present(address, length, now)
            blocks.append(self._block(i, address, length))
        self._send_blocks(inst == p2.FAST_BULK_READ, blocks, now)

    def _block(self, dxl_id: int, address: int, length: int) -> tuple[int, int, bytes] | None:
        """One motor's part of a group read: (id, error, data), or None if it does not answer."""
        motor = self.motors.get(dxl_id)
        if motor is None or motor.status_return_level < 1:
            return None
        error, data = motor.read(address, length)
        return dxl_id, error, data if data else bytes(length)

    def _send_blocks(self, fast: bool, blocks: list, now: float) -> None:
        if fast:
            # one chained packet; a missing device breaks the chain, so nobody answers (choice)
            if blocks and all(b is not None for b in blocks):
                packet = p2.build_fast_sync_status([(i, e, d) for i, e, d in blocks],
                                                   stuff=self.stuff_replies)
                self._send([(None, packet, [b[0] for b in blocks])], now)
            return
        self._send([(i, p2.build_status(i, e, d, self.stuff_replies))
                    for i, e, d in filter(None, blocks)], now)

    def _sync_write(self, inst, dxl_id, params, broadcast, now) -> None:
        if not broadcast or len(params) < 4:
            return
        address, length = _word(params, 0), _word(params, 2)
        step = length + 1
        items = params[4:]
        for k in range(0, len(items) - length, step):
            motor = self.motors.get(items[k])
            if motor is not None:
                self._write_motor(motor, address, items[k + 1:k + step], now)
        if address <= self.arm.registers.goal_current.address < address + length:
            self.ticks += 1
            if self.lockstep:
                self._update_torques()
                self._advance_plant(self.plant.time + self.period)

    def _bulk_write(self, inst, dxl_id, params, broadcast, now) -> None:
        k = 0
        while broadcast and k + 5 <= len(params):
            i, address, length = params[k], _word(params, k + 1), _word(params, k + 3)
            data = params[k + 5:k + 5 + length]
            motor = self.motors.get(i)
            if motor is not None and len(data) == length:
                self._write_motor(motor, address, data, now)
            k += 5 + length

    # -- output ------------------------------------------------------------------------------
    def _send(self, replies: list, now: float) -> None:
        """Write status packets in order; ``replies`` = [(id, packet) or (None, packet, ids)]."""
        self._update_torques()  # a write's effect is in the physics before its status goes out
        for reply in replies:
            ids = [reply[0]] if reply[0] is not None else reply[2]
            packet = reply[1]
            drop, corrupt, delay = self._take_reply_fault(ids, now)
            if self.wire_time:
                rdt = max(self.motors[i].return_delay_s for i in ids)
                done = self._bus_free_at + rdt + len(packet) * 10.0 / self.baud
                self._bus_free_at = done
                _wait_until(done)
            if delay:
                time.sleep(delay)
            if drop:
                self.stats["dropped"] += 1
                continue
            if corrupt:
                packet = packet[:-1] + bytes(((packet[-1] ^ 0xFF),))
                self.stats["corrupted"] += 1
            self._write_out(packet)

    def _write_out(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)  # type: ignore[arg-type]
            except BlockingIOError:
                time.sleep(0.0001)
                continue
            view = view[n:]
        self.stats["replies"] += 1
        self._latency.append(time.monotonic() - self._arrived)
        if len(self._latency) > 4_000_000:  # about an hour at 1 kHz: keep the newest half
            del self._latency[:2_000_000]


#: instructions that only read: answered before the physics catches up
_READS = frozenset((p2.PING, p2.READ, p2.SYNC_READ, p2.FAST_SYNC_READ, p2.BULK_READ,
                    p2.FAST_BULK_READ))


def _drive(joint):
    """The joint's motor drive for the position modes (None if its profile has no [drive])."""
    try:
        return Drive.of(joint.motor, joint.torque_constant)
    except ValueError:
        return None


def _current_torque(joint, counts: int) -> float:
    """Joint torque, N*m, of a current-mode motor driving ``counts`` of current."""
    return joint.direction * counts * joint.motor.current_unit_a * joint.torque_constant


def _word(data: bytes, at: int) -> int:
    return data[at] | (data[at + 1] << 8)


def _wait_until(deadline: float) -> None:
    """Sleep to ``deadline`` (time.monotonic), spinning the last 0.2 ms for precision."""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        if remaining > 0.0003:
            time.sleep(remaining - 0.0002)

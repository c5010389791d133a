"""The CRANE-X7's seven Dynamixel motors (IDs 2..8) on a pseudo-terminal, backed by a plant.

:class:`DynamixelBusEmulator` opens a pty (``os.openpty``; the slave fd stays open so the master
never reads EIO when a client closes its port, facts sec. 3.7), puts it in raw mode and serves
Protocol 2.0 from one thread: Ping (unicast and broadcast), Read, Write, Reboot, Sync Read, Fast
Sync Read, Sync Write, Bulk Read, Fast Bulk Read, Bulk Write. Register semantics live in
:class:`~crane_hil.emulator.dxl_motor.DxlMotor`.

Physics: each motor's effective goal current times the joint's torque constant (the arm profile's
Kt) is the plant's joint torque, held until it changes (0 with torque off). The plant is advanced
either against wall time (default: before every packet is handled and every ``period`` while idle,
``plant.advance_to(elapsed)``) or in lock-step (``lockstep=True``: each Sync Write of Goal Current
advances it by exactly ``period`` and nothing else does). The emulator clock (Realtime Tick, Bus
Watchdog, fault times) is wall time since ``start()`` or, in lock-step, the plant's time; so in
lock-step the watchdog never trips.

Wire time (``wire_time=True``): a packet occupies the bus for 10 bits per byte at ``baud``; each
status packet waits for the request (and the previous reply) plus the motor's Return Delay Time
(2 us per LSB), and is written to the pty when its last byte would have arrived.

Faults (:class:`Fault`, from ``faults=`` or :meth:`DynamixelBusEmulator.inject` at run time):
``drop`` the next N replies, ``corrupt`` the CRC of the next N replies, ``delay`` the next N
replies by X ms, ``hwerror`` latch Hardware Error bits on an ID; each fires at a time (``at``, s on
the emulator clock) or tick (``tick``, number of Goal Current Sync Writes), or at once. See
:func:`parse_fault` for the text form the CLI takes.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import math
import os
import re
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from crane_hil.emulator import protocol2 as p2
from crane_hil.emulator.dxl_motor import DxlMotor
from crane_hil.errors import ConfigError
from crane_hil.profiles.motors import ArmProfile, load_arm_profile
from crane_hil.sim.interface import Plant

#: the article's start posture (SPEC sec. 4), degrees, J1..J7
START_POSTURE_DEG = (0.0, -20.0, 0.0, -90.0, 0.0, -70.0, 0.0)
GOAL_CURRENT_ADDRESS = 102
FAULT_KINDS = ("drop", "corrupt", "delay", "hwerror")
FAULT_FORMS = ("drop:id=3,at=2.5,count=5", "corrupt:id=4,at=1.0[,count=N]",
               "delay:ms=10,at=3[,id=N][,count=N]", "hwerror:id=5,bits=0x20,at=4")


@dataclass
class Fault:
    """One injected fault.

    kind: "drop", "corrupt", "delay" or "hwerror"; dxl_id: the motor it concerns (None = any reply,
    not allowed for hwerror); count: replies affected (drop/corrupt/delay; ``math.inf`` = all from
    then on); ms: delay; bits: Hardware Error Status bits; at / tick: when it becomes active
    (emulator clock s / Goal Current Sync Write count); neither = at once.
    """

    kind: str
    dxl_id: int | None = None
    count: float = 1
    ms: float = 0.0
    bits: int = 0
    at: float | None = None
    tick: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            allowed = ", ".join(FAULT_KINDS)
            raise ConfigError(f"unknown fault kind {self.kind!r}; allowed: {allowed}")
        if self.kind == "hwerror" and (self.dxl_id is None or not 0 < self.bits <= 0xFF):
            raise ConfigError("a hwerror fault needs id=N and bits=0x01..0xFF")
        if self.kind == "delay" and self.ms <= 0:
            raise ConfigError("a delay fault needs ms > 0")
        if self.count <= 0:
            raise ConfigError("fault count must be >= 1 (or 'all')")

    def due(self, now: float, tick: int) -> bool:
        if self.at is not None and now < self.at:
            return False
        return not (self.tick is not None and tick < self.tick)


def parse_fault(spec: str) -> Fault:
    """Parse ``kind:key=value,...`` (see :data:`FAULT_FORMS`); ConfigError lists the forms."""
    allowed = "; ".join(FAULT_FORMS)
    m = re.fullmatch(r"\s*(\w+)\s*:\s*(.*)", spec)
    if not m or m.group(1) not in FAULT_KINDS:
        raise ConfigError(f"bad fault {spec!r}; allowed forms: {allowed}")
    kind, rest = m.group(1), m.group(2)
    keys = {"id": int, "at": float, "tick": int, "count": float, "ms": float, "bits": int}
    args: dict[str, object] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in keys:
            raise ConfigError(f"bad fault {spec!r}: {item!r}; allowed forms: {allowed}")
        try:
            if key == "count" and value.strip() == "all":
                args[key] = math.inf
            else:
                args[key] = int(value, 0) if keys[key] is int else float(value)
        except ValueError:
            raise ConfigError(f"bad fault {spec!r}: {item!r} is not a number; "
                              f"allowed forms: {allowed}") from None
    if "id" in args:
        args["dxl_id"] = args.pop("id")
    try:
        return Fault(kind, **args)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise ConfigError(f"bad fault {spec!r}: {exc}; allowed forms: {allowed}") from None


class DynamixelBusEmulator:
    """Seven emulated motors on a pty. ``start()`` returns the slave path for the client.

    plant: the physics (a :class:`~crane_hil.sim.interface.Plant`); it is reset to ``q0`` (rad,
    default :data:`START_POSTURE_DEG`) on ``start()`` unless ``reset_plant=False``.
    profile: arm profile name or object; stuff_replies: byte-stuff status packets as real motors
    do; wire_time / baud: emulate the wire; lockstep / period: see the module docstring.
    """

    def __init__(self, plant: Plant, profile: str | ArmProfile = "crane_x7",
                 stuff_replies: bool = True, wire_time: bool = False, baud: int = 3_000_000,
                 lockstep: bool = False, period: float = 0.002, faults: tuple[Fault, ...] = (),
                 q0: np.ndarray | None = None, reset_plant: bool = True) -> None:
        self.plant = plant
        self.arm = load_arm_profile(profile) if isinstance(profile, str) else profile
        self.stuff_replies = stuff_replies
        self.wire_time = wire_time
        self.baud = baud
        self.lockstep = lockstep
        self.period = float(period)
        self.q0 = np.radians(START_POSTURE_DEG) if q0 is None else np.asarray(q0, dtype=float)
        self.reset_plant = reset_plant
        self.motors: dict[int, DxlMotor] = {
            j.dxl_id: DxlMotor(j.motor, j.dxl_id) for j in self.arm.joints
        }
        self._index = {j.dxl_id: i for i, j in enumerate(self.arm.joints)}
        self._faults: list[Fault] = list(faults)
        self._faults_lock = threading.Lock()
        self.ticks = 0
        self.write_log: collections.deque[tuple[float, int, int, bytes]] = collections.deque(
            maxlen=20000)
        self.stats = collections.Counter()
        self._master: int | None = None
        self._slave: int | None = None
        self._path: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = 0.0
        self._bus_free_at = 0.0
        self._torques = np.zeros(self.arm.n_joints)
        self.error: BaseException | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def path(self) -> str | None:
        return self._path

    def start(self) -> str:
        """Open the pty, reset the plant, start serving; returns the slave path ("/dev/pts/N")."""
        if self._thread is not None:
            return self._path  # type: ignore[return-value]
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        tty.setraw(master, termios.TCSANOW)
        self._master, self._slave = master, slave
        self._path = os.ttyname(slave)
        with self.plant.lock:
            if self.reset_plant:
                self.plant.reset(self.q0)
            self.plant.apply_joint_torques(np.zeros(self.arm.n_joints))
            self._plant_t0 = self.plant.time
        self._t0 = time.monotonic()
        now = self.now()
        for motor in self.motors.values():
            motor.last_instruction_at = now
            motor.tick_origin = now
        self._refresh_present(now)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="dxl-bus-emulator", daemon=True)
        self._thread.start()
        return self._path

    def stop(self) -> None:
        """Stop serving and close the pty. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def __enter__(self) -> DynamixelBusEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- clock and physics -------------------------------------------------------------------
    def now(self) -> float:
        """Emulator clock, s: wall time since start, or plant time in lock-step mode."""
        if self.lockstep:
            return self.plant.time - self._plant_t0
        return time.monotonic() - self._t0

    def _advance_wall(self) -> None:
        if not self.lockstep:
            with self.plant.lock:
                self.plant.advance_to(self._plant_t0 + time.monotonic() - self._t0)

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
        counts = np.array([self.motors[j.dxl_id].effective_goal_current() for j in self.arm.joints])
        tau = self.arm.current_to_torque(self.arm.counts_to_current(counts))
        if not np.array_equal(tau, self._torques):
            self._torques = tau
            with self.plant.lock:
                self.plant.apply_joint_torques(tau)

    @property
    def joint_torques(self) -> np.ndarray:
        """The torque the motors currently apply to the plant, N*m, (7,)."""
        return self._torques.copy()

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

    def _apply_hw_faults(self, now: float) -> None:
        with self._faults_lock:
            due = [f for f in self._faults if f.kind == "hwerror" and f.due(now, self.ticks)]
            for fault in due:
                motor = self.motors.get(fault.dxl_id)  # type: ignore[arg-type]
                if motor is not None:
                    motor.raise_hardware_error(fault.bits)
                self._faults.remove(fault)
                self.stats["hwerror_injected"] += 1

    def _take_reply_fault(self, ids: list[int], now: float) -> tuple[bool, bool, float]:
        """(drop, corrupt, delay_s) for a reply carrying data of ``ids``; consumes counts."""
        drop = corrupt = False
        delay = 0.0
        with self._faults_lock:
            for fault in list(self._faults):
                if fault.kind == "hwerror" or not fault.due(now, self.ticks):
                    continue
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
        return drop, corrupt, delay

    # -- serving -----------------------------------------------------------------------------
    def _serve(self) -> None:
        parser = p2.PacketParser()
        master = self._master
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([master], [], [], self.period)
                now_wall = time.monotonic()
                if not ready:
                    self._idle()
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError as exc:
                    if exc.errno == errno.EIO:  # no slave open (cannot happen: we keep one)
                        time.sleep(self.period)
                        continue
                    raise
                self.stats["rx_bytes"] += len(data)
                for packet in parser.feed(data):
                    self._handle(packet, now_wall)
                self.stats["crc_errors"] = parser.crc_errors
        except BaseException as exc:  # keep the failure for the owner: never die silently
            self.error = exc
            raise

    def _idle(self) -> None:
        self._advance_wall()
        now = self.now()
        self._apply_hw_faults(now)
        for motor in self.motors.values():
            motor.update_clock(now)
        self._update_torques()

    def _handle(self, packet: p2.Packet, arrived: float) -> None:
        self.stats["packets"] += 1
        if not packet.crc_ok:
            return  # a device ignores a packet with a bad CRC (choice; see facts sec. 2.4)
        self._advance_wall()
        now = self.now()
        self._apply_hw_faults(now)
        for motor in self.motors.values():
            motor.heard_instruction(now)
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

    def _refresh_if_present(self, address: int, length: int, now: float) -> None:
        if address < 147 and address + length > 120:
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
            if not broadcast and motor.status_return_level == 2:
                self._send([(i, p2.build_status(i, error, b"", self.stuff_replies))], now)

    def _write_motor(self, motor: DxlMotor, address: int, data: bytes, now: float) -> int:
        error = motor.write(address, data)
        self.write_log.append((now, motor.dxl_id, address, bytes(data)))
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

    def _sync_read(self, inst, dxl_id, params, broadcast, now) -> None:
        if not broadcast or len(params) < 5:
            return
        address, length = _word(params, 0), _word(params, 2)
        ids = list(params[4:])
        self._refresh_if_present(address, length, now)
        blocks = []
        for i in ids:
            motor = self.motors.get(i)
            if motor is None or motor.status_return_level < 1:
                blocks.append(None)
                continue
            error, data = motor.read(address, length)
            blocks.append((i, error, data if data else bytes(length)))
        self._send_blocks(inst == p2.FAST_SYNC_READ, blocks, now)

    def _bulk_read(self, inst, dxl_id, params, broadcast, now) -> None:
        if not broadcast or len(params) % 5:
            return
        blocks = []
        for k in range(0, len(params), 5):
            i, address, length = params[k], _word(params, k + 1), _word(params, k + 3)
            self._refresh_if_present(address, length, now)
            motor = self.motors.get(i)
            if motor is None or motor.status_return_level < 1:
                blocks.append(None)
                continue
            error, data = motor.read(address, length)
            blocks.append((i, error, data if data else bytes(length)))
        self._send_blocks(inst == p2.FAST_BULK_READ, blocks, now)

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
        if address <= GOAL_CURRENT_ADDRESS < address + length:
            self.ticks += 1
            if self.lockstep:
                self._update_torques()
                with self.plant.lock:
                    self.plant.advance_to(self.plant.time + self.period)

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

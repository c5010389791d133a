"""The real arm bus: seven Dynamixel X motors in current mode over Protocol 2.0 with dynamixel-sdk.

Per tick :class:`DynamixelArmBus` costs the bus exactly one Sync Write of Goal Current (102, 2
bytes, all seven motors) and one group read of Present Current/Velocity/Position (126..135, 10
bytes): a Fast Sync Read where the firmware answers one at ``open()``, else a Sync Read. Every
``error_poll_period`` one small extra group read of the same kind is added, round robin: torque
enable ... hardware error status (64..70), input voltage + temperature (144..146), 64..70 again,
bus watchdog (98); so Hardware Error Status is read at least every 2 x error_poll_period (40 ms
by default), and the Alert bit of every status packet (kept here, unlike GroupSyncRead, which
drops the error bytes) triggers an immediate read of it.

dynamixel-sdk 4.1.0 quirks handled here (facts/dynamixel-x-series.md sec. 0, 3):

* timeouts: the SDK's packet timeout is ``bytes x byte_time + 2 x LATENCY_TIMER + 2`` ms with the
  module constant ``LATENCY_TIMER = 16``, i.e. 34 ms per missing reply.
  :class:`BoundedPortHandler` (a PortHandler subclass) overrides ``setPacketTimeout`` with
  per-instance values: the port's real USB latency (FTDI ``latency_timer`` for ttyUSB ports, 0
  otherwise) and a margin (``timeout_margin_ms`` in the loop, ``config_timeout_ms`` for set-up
  transactions). The module constant is not touched, so other PortHandlers are unaffected. The
  loop margin defaults to 1 ms on a serial port, where the motors answer within their wire time,
  and to two control periods on a pseudo-terminal, whose far end is a process (an emulator) that
  the operating system may not schedule for a few milliseconds (:func:`loop_margin_ms`);
* the SDK spins on the port while it waits for a reply; :class:`BoundedPortHandler` blocks in
  ``select`` instead, so the wait leaves the CPU to the device (or anything else);
* the SDK computes the packet CRC one byte per turn of a Python loop and rewrites every outgoing
  packet through a 1024-entry list to stuff it: the driver's packet handler
  (:class:`~crane_hil.transport.dynamixel.protocol.FastPacketHandler`) puts the same bytes on the
  wire sooner, so a whole bus cycle of the driver costs less CPU than the bare SDK's
  (0.77-0.96 of it, ``tools/bench_bus.py``);
* Fast Sync Read replies are un-stuffed here (the SDK does not), so stuffed replies decode;
* GroupSyncRead discards error bytes and returns unsigned values: the group read is done with the
  packet handler's ``syncReadTx`` / ``readRx`` / ``rxPacket`` so each motor's error byte is kept,
  and the 10 bytes are decoded as int16/int32/int32;
* a failed read is retried while another attempt fits in the period (at most
  :data:`MAX_READ_ATTEMPTS`); a tick whose reads all failed is left
  to the timing policy (crane_hil.runtime.timing: the run goes on until the state is too old); after a
  failed ``read_state`` ``write_currents`` raises :class:`StaleStateError` until a read succeeds.

End of a run: :meth:`DynamixelArmBus.hold_position` hands the arm to the servos' current-based
position control (:mod:`crane_hil.transport.dynamixel.modes`), and ``close()`` then leaves it held
with the Bus Watchdog armed; ``open()`` finds such an arm held and keeps it so (watchdog cleared and
re-armed), and :meth:`DynamixelArmBus.start_current_control` switches it back to current mode.
A motor in hardware error is left out of the hand-over (torque off until a reboot; ``limp_joints``
names it), and ``open()`` refuses, before any write, while one reports a hardware error.
The port is locked (``flock``) while open: a second process gets a one-line "busy" error.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import select
import struct
import termios
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import dynamixel_sdk as sdk
import numpy as np
import serial

from crane_hil.errors import (
    BusCorruptError,
    BusLateError,
    BusTimeoutError,
    ConfigError,
    MotorHardwareError,
    MotorModelMismatchError,
    PortError,
    TransportError,
    WatchdogTrippedError,
)
from crane_hil.profiles.motors import ArmProfile, load_arm_profile, motor_by_model_number
from crane_hil.profiles.registers import Register
from crane_hil.transport.base import ArmBus, ArmState, MotorReading, MotorStatus, PositionHold
from crane_hil.transport.dynamixel.freshness import ReplyClock
from crane_hil.transport.dynamixel.modes import READ_ATTEMPTS as SETUP_ATTEMPTS
from crane_hil.transport.dynamixel.modes import ModeSwitcher
from crane_hil.transport.dynamixel.protocol import FastPacketHandler
from crane_hil.transport.dynamixel.reboot import ANSWER_WITHIN_S, RebootOutcome, reboot_motor

log = logging.getLogger(__name__)

#: what a failing port raises through dynamixel-sdk (which has no exception classes of its own):
#: pyserial's errors, OS errors, and termios.error (pyserial's tcflush/tcgetattr on a vanished pty),
#: which is no OSError
TRANSPORT_FAILURES = (serial.SerialException, OSError, termios.error)
_ALERT = 0x80
_STUFFED = b"\xff\xff\xfd\xfd"
#: attempts of one state read within a tick; on a real port one attempt already fills most of a 2 ms
#: period, so the second fits only after an early failure (a bad CRC)
MAX_READ_ATTEMPTS = 2
#: Sync Writes of Torque Enable = 1 that :meth:`DynamixelArmBus.enable_torque` sends while the read
#: back shows a healthy motor still off (a request lost on the wire); each read back is tried
#: :data:`~crane_hil.transport.dynamixel.modes.READ_ATTEMPTS` times
TORQUE_ON_ATTEMPTS = 3
#: the least time a state reply may take, s; otherwise one control period (the loop reads,
#: computes and writes within a period, so a bus whose answer takes longer cannot carry the
#: loop's rate). At 1 kHz on a pseudo-terminal the emulator's own scheduling takes up to about
#: 1 ms; 2 ms keeps those replies. README "Timing policy"
MIN_REPLY_S = 0.002
#: a stop transaction on a bus that has answered late first waits for the line to be silent
#: this long, ms: longer than a late reply lags behind the one before it (tens of ms)
QUIET_MS = 40.0
#: ... but no longer than this, ms; a line that never goes quiet fails the transaction
DRAIN_BUDGET_MS = 2000.0
#: timeout margin of a stop transaction on a bus that has answered late, ms: a Sync Read's seven
#: status packets may each come tens of ms late (the stop has no period to keep)
LATE_MARGIN_MS = 200.0
#: how the driver may wait for a status packet (BoundedPortHandler): "block" sleeps in select
#: until bytes arrive, "spin" polls the port as dynamixel-sdk does
BUS_WAITS = ("block", "spin")
#: transaction results of the driver's own, beside dynamixel-sdk's COMM_* codes (all > -9000)
COMM_LATE, COMM_STALE = -9001, -9002
#: what a late bus most likely is, for the messages
LATE_CAUSE = ("the bus answers, but late: a slow adapter? The U2D2's USB latency timer must be "
              "1 ms, not the default 16 (cat /sys/bus/usb-serial/devices/ttyUSB*/latency_timer)")
SDK_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
             1152000, 2000000, 2500000, 3000000, 3500000, 4000000)


# -- port --------------------------------------------------------------------------------------

class BoundedPortHandler(sdk.PortHandler):
    """A dynamixel-sdk PortHandler whose packet timeout is set per instance, and which waits for
    bytes instead of spinning.

    timeout (ms) = expected bytes x byte time + 2 x latency_ms + margin_ms, instead of the SDK's
    fixed ``2 x LATENCY_TIMER + 2`` = 34 ms.

    The SDK polls ``readPort`` in a loop on a port opened with ``timeout=0``, which keeps one core
    at 100 % for as long as a reply takes (facts sec. 0 item 5). Here ``readPort`` blocks in
    ``select`` until bytes arrive or the packet's deadline passes; the SDK's loop and its timeout
    logic are unchanged, it just runs once per arrival instead of millions of times. On a machine
    where the device is a process too (an emulator on a pty) the spin starved it of the CPU.

    Spinning only through the first 0.5 ms of each reply, then blocking, was tried and measured
    (1 kHz pattern III against ``crane-hil emulate``, alternating in the same minutes): 545-551
    deadlines skipped of 8001 against 225-318 blocking from the start, and the emulator's reply
    p99 750-950 us against 510-550 us. A spinning vCPU here takes the host's time from the one the
    emulator runs on. Back-to-back cycles alone do come out faster with the spin.

    ``spin=True`` (``loop.bus_wait = "spin"``) waits as the SDK does: ``readPort`` returns at once
    with what has arrived, and the SDK's loop polls. A reply is taken as soon as it is there,
    without the wake-up of a sleeping CPU, for a core kept busy while waiting: for a loop on a
    core of its own, the device not a process on the same host (README "Bus").
    """

    def __init__(self, port_name: str, latency_ms: float = 0.0, margin_ms: float = 1.0,
                 spin: bool = False) -> None:
        super().__init__(port_name)
        self.latency_ms = latency_ms
        self.margin_ms = margin_ms
        self.spin = spin

    def readPort(self, length):  # noqa: N802 - SDK API
        fd = getattr(self.ser, "fd", None)
        if fd is None:  # not a POSIX serial port (a pyserial URL handler): its own read, polled
            return self.ser.read(length)
        data = _read_now(fd, length)
        if data or self.spin:
            return data
        remaining_ms = self.packet_timeout - self.getTimeSinceStart()
        if remaining_ms > 0 and select.select([fd], [], [], remaining_ms / 1000.0 + 5e-5)[0]:
            data = _read_now(fd, length, ready=True)
        return data

    def setPacketTimeout(self, packet_length):  # noqa: N802 - SDK API
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms
                               + self.margin_ms)

    def timeout_ms(self, packet_length: int) -> float:
        return self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + self.margin_ms

    def drain(self, quiet_ms: float, budget_ms: float) -> tuple[bool, int]:
        """Read and discard what arrives until the line has been silent for ``quiet_ms``, for at
        most ``budget_ms``; returns (went quiet, bytes discarded). What arrives then is late
        replies to requests that timed out: a transaction after the drain gets its own."""
        self.clearPort()
        fd = getattr(self.ser, "fd", None)
        quiet_s = quiet_ms / 1000.0
        deadline = time.monotonic() + budget_ms / 1000.0
        discarded = 0
        while True:
            wait_s = min(quiet_s, deadline - time.monotonic())
            if wait_s <= 0:
                return False, discarded
            if fd is None:  # no descriptor to wait on (a pyserial URL handler): poll
                time.sleep(wait_s)
                data = self.ser.read(4096)
            else:
                ready = select.select([fd], [], [], wait_s)[0]
                data = _read_now(fd, 4096, ready=True) if ready else b""
            if not data:
                return wait_s >= quiet_s, discarded
            discarded += len(data)

    @contextlib.contextmanager
    def margin(self, margin_ms: float):
        saved = self.margin_ms
        self.margin_ms = margin_ms
        try:
            yield
        finally:
            self.margin_ms = saved


def _read_now(fd: int, length: int, ready: bool = False) -> bytes:
    """Up to ``length`` bytes that have arrived on pyserial's descriptor (non-blocking, VMIN 0:
    b"" when none has), as ``Serial.read`` with timeout 0 does, without its per-call set-up (a
    third of a bus cycle's own Python time). ``ready``: select said the port is readable, so
    nothing to read is a vanished device, as pyserial reports it."""
    try:
        data = os.read(fd, length)
    except BlockingIOError:
        data = b""
    if not data and ready:
        raise serial.SerialException("device reports readiness to read but returned no data "
                                     "(device disconnected or multiple access on port?)")
    return data


def usb_latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer (ms) of a ``ttyUSB`` port from sysfs, or None if not applicable."""
    name = Path(os.path.realpath(port)).name
    if not name.startswith("ttyUSB"):
        return None
    path = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


#: loop-transaction timeout margin on a serial port, ms: real motors answer within their wire time
SERIAL_MARGIN_MS = 1.0
#: loop-transaction timeout margin on a pseudo-terminal, in control periods (see loop_margin_ms)
PTY_MARGIN_PERIODS = 2.0
#: major device numbers of Unix98 pty slaves (Linux Documentation/admin-guide/devices.txt)
_PTY_SLAVE_MAJORS = range(136, 144)


def _first_reason(exc: BaseException, port: str) -> str:
    """An error's text once: a write to every motor repeats the same reason per motor, each
    prefixed with the port."""
    reasons = dict.fromkeys(part.strip().removeprefix(f"{port}: ") for part in str(exc).split("; "))
    return "; ".join(reasons)


def is_pseudo_terminal(port: str) -> bool:
    """True if ``port`` is the slave end of a pseudo-terminal (``/dev/pts/N``): an emulator."""
    try:
        rdev = os.stat(port).st_rdev
    except (OSError, ValueError):
        return False
    return os.major(rdev) in _PTY_SLAVE_MAJORS or os.path.realpath(port).startswith("/dev/pts/")


def loop_margin_ms(port: str, period: float) -> float:
    """Default timeout margin of a loop transaction, ms: :data:`SERIAL_MARGIN_MS` on a serial
    port; :data:`PTY_MARGIN_PERIODS` control periods (at least 1 ms) on a pseudo-terminal, whose
    far end is a process sharing the CPU: its reply comes when the scheduler runs it, after
    0.4 ms typically but a few ms now and then on a busy machine (measured on 2 cores, emulator
    and driver as two processes: p99 0.9 ms, max 3-6 ms). A reply that late is still worth
    waiting for: the tick runs late, which the loop and the supervisor count and bound, while a
    timeout stops the run."""
    if is_pseudo_terminal(port):
        return max(SERIAL_MARGIN_MS, PTY_MARGIN_PERIODS * period * 1000.0)
    return SERIAL_MARGIN_MS


def check_latency_timer(port: str) -> int | None:
    """Warn (one line, with the fix) when a ttyUSB port's latency timer is above 1 ms."""
    latency = usb_latency_timer_ms(port)
    if latency is not None and latency > 1:
        name = Path(os.path.realpath(port)).name
        warnings.warn(
            f"{port}: USB latency_timer is {latency} ms, every read waits for it; fix: "
            f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/latency_timer",
            stacklevel=3,
        )
    return latency


def open_port(port: str, baud: int, latency_ms: float | None,
              margin_ms: float, spin: bool = False) -> BoundedPortHandler:
    """Open ``port`` at ``baud`` with dynamixel-sdk; PortError / ConfigError name what is wrong.
    ``spin``: wait for replies by polling (see :class:`BoundedPortHandler`)."""
    if baud not in SDK_BAUDS:
        raise ConfigError(f"baud {baud} is not one dynamixel-sdk accepts; allowed: "
                          f"{', '.join(map(str, SDK_BAUDS))}")
    if latency_ms is None:
        latency_ms = float(check_latency_timer(port) or 0)
    handler = BoundedPortHandler(port, latency_ms=latency_ms, margin_ms=margin_ms, spin=spin)
    handler.baudrate = baud
    try:
        handler.openPort()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PortError(f"cannot open port {port}: {_reason(exc)}") from None
    try:  # one user of the arm at a time (pyserial's exclusive=True takes the same lock)
        fcntl.flock(handler.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handler.closePort()
        raise PortError(f"port {port} is busy: another process (a crane-hil run?) has it "
                        f"open") from None
    except (OSError, AttributeError, ValueError):
        pass  # a port that cannot be locked is used unlocked, as before
    return handler


def _reason(exc: BaseException) -> str:
    text = getattr(exc, "strerror", None) or str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def _only_replies_lost(exc: BaseException) -> bool:
    """True if ``exc`` (from :meth:`DynamixelArmBus._write_all`, strict=False: every motor's
    failure joined) says only status packets were lost or garbled: the writes went out."""
    text = str(exc)
    lost = ("There is no status packet", "Incorrect status packet")
    return all(any(x in part for x in lost) for part in text.split("; ") if part.strip())


def _comm_error(port: str, what: str, ph, comm: int) -> TransportError:
    text = ph.getTxRxResult(comm)
    if comm == sdk.COMM_RX_TIMEOUT:
        return BusTimeoutError(f"{port}: {what}: {text}")
    if comm == sdk.COMM_RX_CORRUPT:
        return BusCorruptError(f"{port}: {what}: {text}")
    return PortError(f"{port}: {what}: {text}")


# -- the bus -----------------------------------------------------------------------------------

class DynamixelArmBus(ArmBus):
    """CRANE-X7 arm over a U2D2 (or the emulator's pty).

    port: serial device; baud: bps (3 Mbps default, the CRANE-X7's); profile: arm profile name or
    object; watchdog_ms: Bus Watchdog armed at open (20 ms units, 0 = off); period: the loop
    period, s, bounding read retries; fast_sync_read: "auto" (probe at open), True, False;
    error_poll_period: s between error-poll transactions; latency_ms: USB latency assumed in
    timeouts (None = read it for ttyUSB ports, else 0); timeout_margin_ms: added to each loop
    transaction's wire time (None: 1 ms, or one period on a pseudo-terminal, see
    :func:`loop_margin_ms`); config_timeout_ms: margin for set-up transactions (open/close/torque);
    clock: time source of ArmState.t (s); check_replies: judge every state reply by its Realtime
    Tick and its round trip (:meth:`_judge`); False only against an emulator in lock-step, whose
    tick runs on plant time while replies take wall time (``run --lockstep``, tests).
    """

    name = "dynamixel"

    def __init__(self, port: str, baud: int = 3_000_000, profile: str | ArmProfile = "crane_x7",
                 watchdog_ms: int = 100, period: float = 0.002,
                 fast_sync_read: bool | str = "auto", error_poll_period: float = 0.02,
                 latency_ms: float | None = None, timeout_margin_ms: float | None = None,
                 config_timeout_ms: float = 50.0,
                 clock: Callable[[], float] = time.monotonic, check_replies: bool = True,
                 wait: str = "block") -> None:
        if fast_sync_read not in ("auto", True, False):
            raise ConfigError(f"fast_sync_read={fast_sync_read!r}; allowed: 'auto', True, False")
        if wait not in BUS_WAITS:
            raise ConfigError(f"wait={wait!r}; allowed: {', '.join(map(repr, BUS_WAITS))}")
        #: how a reply is waited for: "block" (in select) or "spin" (see BoundedPortHandler)
        self.wait = wait
        self.port_name = port
        self.baud = baud
        self.arm = load_arm_profile(profile) if isinstance(profile, str) else profile
        self.watchdog_ms = watchdog_ms
        self.period = float(period)
        self.fast_sync_read_option = fast_sync_read
        self.error_poll_period = float(error_poll_period)
        self.latency_ms = latency_ms
        self.timeout_margin_ms = timeout_margin_ms
        self.config_timeout_ms = config_timeout_ms
        self.clock = clock
        self.check_replies = check_replies
        self._ids = list(self.arm.ids)
        self._port: BoundedPortHandler | None = None
        self._ph = FastPacketHandler()
        self._opened = False
        self._stale = False
        self._fatal: TransportError | None = None
        self._fast = False
        self._firmware: dict[int, int] = {}
        self._hw_error = [0] * len(self._ids)
        self._alert_pending = False
        self._poll_index = 0
        self._next_poll = 0.0
        self._poll_failures = 0
        self._torque_enabled = (False,) * len(self._ids)
        self.watchdog_values = (0,) * len(self._ids)
        self.held = False
        self._attached = False
        self.modes = ModeSwitcher(self)
        self.stats = {"reads": 0, "read_retries": 0, "read_failures": 0, "writes": 0, "polls": 0,
                      "poll_failures": 0, "late_replies": 0, "stale_replies": 0, "drained_bytes": 0,
                      "hold_resends": 0}
        #: the longest a state reply may take in the loop, s (see MIN_REPLY_S)
        self.max_reply_s = max(self.period, MIN_REPLY_S)
        self._reply_clock = ReplyClock(len(self._ids))
        self._patient = False  # inside patient(): a stop's transactions
        self._late_seen = False  # a reply came late or answered an earlier request
        self._in_flight = False  # the last transaction failed: its reply may still come
        self._stale_s = 0.0  # how stale the last answer to an earlier request was, s
        # per-tick constants. The goal current is converted in scalar Python math (cheaper than
        # numpy for 7 values with a range check each), the state by two numpy operations on the
        # (3, 7) counts; both bit-identical to ArmProfile's counts_to_* / current_to_counts
        # (direction is +-1, so d * (c - z) * u == (c - z) * (d u) exactly)
        arm, n = self.arm, len(self._ids)
        self._shape = (n,)
        self._ids_tuple = tuple(self._ids)
        self._dir = tuple(arm.directions.tolist())
        self._cur_unit = tuple(arm.current_units.tolist())
        # rows: position, velocity, current
        self._count_zeros = np.array([arm.zero_counts, np.zeros(n), np.zeros(n)], dtype=float)
        self._count_units = np.array([arm.directions * arm.position_units,
                                      arm.directions * arm.velocity_units,
                                      arm.directions * arm.current_units])
        # the registers, resolved once from the profiles: the per-tick state read (current,
        # velocity, position), the goal, and the error polls in round-robin order
        regs = arm.registers
        self._regs = regs
        self._state = regs.timed_state
        self._goal = regs.goal_current
        if self._goal.size != 2:  # write_currents packs two bytes per motor
            raise ConfigError(f"{self.arm.name}: goal_current is {self._goal.size} bytes, the driver "
                              "writes 2")
        self._polls = (regs.status, regs.supply, regs.status, regs.watchdog)
        self._goal_consts = tuple(zip(self._ids, self._dir, self._cur_unit,
                                      arm.current_limit_counts.tolist(), strict=True))
        self._nan = np.full(n, np.nan)  # read-only: every state without a poll shares it
        self._nan.setflags(write=False)
        # Fast Sync Read reply after its 8-byte header: per ID ERR ID DATA CRC(2), DATA = TICK
        # (4 bytes skipped) CUR VEL POS
        self._fast_state = struct.Struct("<" + ("BB" + self._state.format + "H") * n)
        self._fast_state_len = 8 + n * (self._state.length + 4)

    # -- properties --------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._opened

    @property
    def where(self) -> str:
        return f"arm bus on {self.port_name}"

    @property
    def firmware_versions(self) -> dict[int, int]:
        """Firmware Version (6) per Dynamixel ID, read at open."""
        return dict(self._firmware)

    @property
    def torque_enabled(self) -> tuple[bool, ...]:
        """Torque Enable per joint as last written (a Torque Enable = 1 counts from when it was
        sent, before its read back), or read back by the error poll."""
        return self._torque_enabled

    @property
    def uses_fast_sync_read(self) -> bool:
        return self._fast

    # -- lifecycle ---------------------------------------------------------------------------
    def _connect(self) -> None:
        """Connect, check models, refuse a motor in hardware error, safe start (see module
        docstring). Torque stays off."""
        margin = self.timeout_margin_ms
        if margin is None:
            margin = loop_margin_ms(self.port_name, self.period)
        self._port = open_port(self.port_name, self.baud, self.latency_ms, margin,
                               spin=self.wait == "spin")
        self._reply_clock.reset()  # the motors may have been power-cycled since the last open
        self._late_seen = self._in_flight = False
        self.silent_joints = ()
        try:
            with self._port.margin(self.config_timeout_ms):
                self._check_models()
                self._refuse_hardware_errors()
                self._safe_start()
                self._fast = self._probe_fast_sync_read()
        except BaseException:
            self._release()
            raise
        self._opened = True
        self._stale = False
        self._fatal = None
        self._next_poll = 0.0

    def attach(self) -> None:
        """Connect and check every motor's model, changing nothing on the motors (for ``park``);
        ``held`` says whether a previous stop left the arm held. A motor that does not answer
        its ping while others do is named in :attr:`silent_joints` (``status()`` shows the
        others); none answering raises. ``close()`` then releases the port with no writes unless
        a method here changed the arm's state."""
        if self.is_open:
            return
        self._port = open_port(self.port_name, self.baud, self.latency_ms, self.config_timeout_ms,
                               spin=self.wait == "spin")
        try:
            with self._port.margin(self.config_timeout_ms):
                self.silent_joints = self._check_models(allow_silent=True)
                self.held = self.modes.is_held()
        except BaseException:
            self._release()
            raise
        self._attached = True
        self._opened = True

    def _check_models(self, allow_silent: bool = False) -> tuple[int, ...]:
        """Ping every motor and check its model (and read its firmware version). A motor that
        does not answer raises, unless ``allow_silent`` and another one answers: then the joints
        (indices) that did not answer are returned."""
        silent, failure = [], None
        for i, joint in enumerate(self.arm.joints):
            for _ in range(SETUP_ATTEMPTS):  # set-up: a late reply is worth another try
                model, comm, _ = self._guard(self._ph.ping, joint.dxl_id)
                if comm == sdk.COMM_SUCCESS:
                    break
            if comm != sdk.COMM_SUCCESS:
                failure = _comm_error(self.port_name, f"motor ID {joint.dxl_id} ({joint.name}) "
                                      f"does not answer ping", self._ph, comm)
                if not allow_silent:
                    raise failure
                silent.append(i)
                continue
            if model != joint.motor.model_number:
                found = motor_by_model_number(model)
                raise MotorModelMismatchError(
                    f"{self.port_name}: ID {joint.dxl_id} ({joint.name}): expected model "
                    f"{joint.motor.model_number} ({joint.motor.name}), found {model} "
                    f"({found.name if found else 'unknown model'})")
            self._firmware[joint.dxl_id] = self._read(joint.dxl_id, self._regs.firmware_version)
        if len(silent) == len(self.arm.joints):
            raise failure
        return tuple(silent)

    def _refuse_hardware_errors(self) -> None:
        """A motor in hardware error refuses torque until it is rebooted, and the safe start's
        torque-off writes would drop what a previous stop left held: refuse to open before any
        write, leaving the arm as it is."""
        errors = [(j, self._read(j.dxl_id, self._regs.hardware_error_status)) for j in self.arm.joints]
        faulted = ", ".join(f"{j.name} (ID {j.dxl_id}): 0x{e:02X}" for j, e in errors if e)
        if faulted:
            raise MotorHardwareError(
                f"{self.port_name}: hardware error on {faulted}: the motor needs a reboot (support "
                "the arm, then crane-hil park reboot --port P, or power-cycle the servos) before a "
                "run; nothing was changed on the arm (crane-hil park status --port P shows it)")

    def _safe_start(self) -> None:
        """Torque off, watchdog cleared, RDT, mode 0 (current), goal current 0 *after* the mode
        change (which resets it to Current Limit), watchdog armed. Torque stays off.

        An arm that a previous stop left held (every motor torque-on in a position mode) is left
        held instead: only its watchdog is cleared (a trip makes goals read-only) and re-armed."""
        self.held = self.modes.is_held()
        if self.held:
            self.modes.clear_watchdog()
            self.modes.arm_watchdog()
            self._torque_enabled = (True,) * len(self._ids)
            for i, joint in enumerate(self.arm.joints):
                self._hw_error[i] = self._read(joint.dxl_id, self._regs.hardware_error_status)
            return
        self._write_all(self._regs.torque_enable, 0)
        self._write_all(self._regs.bus_watchdog, 0)
        for joint in self.arm.joints:
            if self._read(joint.dxl_id, self._regs.return_delay_time) != self.arm.return_delay_time:
                try:
                    self._write(joint.dxl_id, self._regs.return_delay_time,
                                self.arm.return_delay_time)
                except TransportError as exc:
                    warnings.warn(f"{self.port_name}: cannot set Return Delay Time of ID "
                                  f"{joint.dxl_id}: {exc}", stacklevel=3)
        self._write_all(self._regs.operating_mode, 0)
        self._write_all(self._regs.goal_current, 0)
        if self.watchdog_ms:
            from crane_hil.profiles.motors import watchdog_counts

            self._write_all(self._regs.bus_watchdog, watchdog_counts(self.watchdog_ms))
        for i, joint in enumerate(self.arm.joints):
            self._hw_error[i] = self._read(joint.dxl_id, self._regs.hardware_error_status)
            if self._hw_error[i]:
                warnings.warn(f"{self.port_name}: ID {joint.dxl_id} ({joint.name}) reports "
                              f"hardware error 0x{self._hw_error[i]:02X}; torque cannot come on "
                              f"until it is rebooted", stacklevel=3)

    def _probe_fast_sync_read(self) -> bool:
        if self.fast_sync_read_option is False:
            return False
        self._patient = True  # set-up: no period to keep; the first reply starts the ReplyClock
        try:
            comm, _ = self._transact_state(fast=True)
        finally:
            self._patient = False
        if comm == sdk.COMM_SUCCESS:
            return True
        if self.fast_sync_read_option is True:
            raise _comm_error(self.port_name, "Fast Sync Read probe", self._ph, comm)
        log.info("%s: Fast Sync Read not answered (%s); using Sync Read", self.port_name,
                 self._ph.getTxRxResult(comm))
        return False

    def _disconnect(self) -> None:
        """Goal current 0, torque off, watchdog cleared, port released; a held arm is left held
        (watchdog armed), an attached one as it was. Never raises: a step the motors do not
        confirm (the port has gone) is one warning line, and ``close_confirmed`` is False."""
        if self._port is None:
            self._opened = False
            return
        self._port.is_using = False  # a transaction cut short (Ctrl-C) must not block these
        self.close_confirmed = self.close_writes_sent = True
        if self.held or self._attached:
            self._attached = False
            self._release()
            return
        failed: dict[str, list[str]] = {}  # reason -> the steps it failed
        try:
            with self._port.margin(self.config_timeout_ms):
                steps = (
                    ("goal current 0",
                     lambda: self._sync_write_goal(np.zeros(len(self._ids), dtype=np.int64))),
                    ("torque off", lambda: self._write_all(self._regs.torque_enable, 0, strict=False)),
                    ("watchdog cleared", lambda: self._write_all(self._regs.bus_watchdog, 0, strict=False)),
                )
                for what, step in steps:
                    try:
                        step()
                    except Exception as exc:  # the device may be gone: keep going, never raise
                        failed.setdefault(_first_reason(exc, self.port_name), []).append(what)
                        # a lost or garbled status packet: the write itself went out
                        if what == "torque off" and not _only_replies_lost(exc):
                            self.close_writes_sent = False
        finally:
            self._release()
        if failed:
            self.close_confirmed = False
            reasons = "; ".join(f"{', '.join(what)}: {reason}" for reason, what in failed.items())
            outcome = ("the torque-off writes were sent, their replies lost: the arm is most likely "
                       "limp" if self.close_writes_sent else
                       "their Bus Watchdog stops them within its time")
            log.warning("%s: close: the motors did not confirm the stop (%s); %s", self.port_name,
                        reasons, outcome)

    def _release(self) -> None:
        port, self._port = self._port, None
        self._opened = False
        if port is not None and port.is_open:
            with contextlib.suppress(Exception):
                port.closePort()

    # -- torque ------------------------------------------------------------------------------
    def enable_torque(self) -> None:
        """Torque on for every motor at once: one Sync Write of Torque Enable = 1, then read
        back (torque enable, hardware error), as the mode switches do.

        One broadcast packet, not a write per motor: no joint hangs limp while another already
        carries the arm, and there is no status packet to lose. The read back is retried (a late
        or corrupt reply); a healthy motor that is still off gets the write again (Torque Enable
        = 1 twice is harmless), up to :data:`TORQUE_ON_ATTEMPTS` writes. Every motor counts as
        torque on (:attr:`torque_enabled`) from the first write: a stop must treat them as
        carrying the arm even if the read back fails. A motor in hardware error refuses torque:
        MotorHardwareError names it (the others are on)."""
        self._require_open()
        if self._fatal is not None:
            raise self._fatal
        n = len(self._ids)
        with self._port.margin(self.config_timeout_ms):
            for _ in range(TORQUE_ON_ATTEMPTS):
                self._torque_enabled = (True,) * n
                self.modes.sync_write("torque_enable", [1] * n)
                on = self.modes.sync_read("torque_enable")
                if all(on):
                    return
                errors = self.modes.sync_read("hardware_error_status")
                faulted = [(j, e) for j, e in zip(self.arm.joints, errors, strict=True) if e]
                if faulted:
                    self._hw_error = list(errors)
                    raise MotorHardwareError(
                        f"{self.port_name}: torque cannot come on: hardware error on "
                        + ", ".join(f"{j.name} (ID {j.dxl_id}): 0x{e:02X}" for j, e in faulted)
                        + "; the motor needs a reboot (crane-hil park reboot)")
        off = [j.name for j, t in zip(self.arm.joints, on, strict=True) if not t]
        raise TransportError(f"{self.port_name}: torque did not come on on {', '.join(off)} after "
                             f"{TORQUE_ON_ATTEMPTS} Sync Writes of Torque Enable (read back off)")

    def disable_torque(self) -> None:
        """Torque Enable = 0 to every motor, also past one whose write fails (a silent motor may
        still take it: its reply is what is lost); then the failures, if any, as one error."""
        self._require_open()
        failure = None
        with self._port.margin(self.config_timeout_ms):
            try:
                self._write_all(self._regs.torque_enable, 0, strict=False)
            except TransportError as exc:
                failure = exc
            if self.held:  # leave it as a fresh start would: watchdog off (a Sync Write)
                self.modes.clear_watchdog()
        self._torque_enabled = (False,) * len(self._ids)
        self.held = False
        if failure is not None:
            raise failure

    # -- operating modes ---------------------------------------------------------------------
    def hold_position(self, hold: PositionHold) -> None:
        self._require_open()
        with self.patient():
            self.modes.hold(hold)
        self.held = True
        self._fatal = None  # a tripped watchdog was cleared
        # a motor in hardware error was left out: torque off, as its servo put it
        self.limp_joints = tuple(self.modes.left_out)
        for i, error in zip(self.modes.left_out, self.modes.left_out_errors, strict=True):
            self._hw_error[i] = error
        # a silent motor is as it was sent (torque on) or as it was left (torque on, in current
        # control): nothing switched it off
        self.silent_joints = tuple(sorted((*hold.unconfirmed, *hold.left_alone)))
        self._torque_enabled = tuple(i not in self.limp_joints for i in range(len(self._ids)))

    def start_current_control(self, current: np.ndarray) -> None:
        self._require_open()
        if not self.held:
            super().start_current_control(current)
            return
        with self._port.margin(self.config_timeout_ms):
            self.modes.to_current(current)
        self.held = False
        self.silent_joints = ()  # every motor took the switch (to_current reads all seven)
        self._fatal = None
        self._stale = False
        self._torque_enabled = (True,) * len(self._ids)

    def restart_current_control(self, current: np.ndarray) -> None:
        self._require_open()
        self._port.is_using = False
        with self._port.margin(self.config_timeout_ms):
            self.modes.to_current(current)  # torque off, watchdog cleared, the goal, torque on
        self._fatal = None
        self._stale = False
        self._torque_enabled = (True,) * len(self._ids)

    def status(self) -> list[MotorStatus]:
        self._require_open()
        with self._port.margin(self.config_timeout_ms):
            return self.modes.status()

    def reboot(self, dxl_id: int, answer_within_s: float = ANSWER_WITHIN_S) -> RebootOutcome:
        """REBOOT motor ``dxl_id`` alone and wait until it answers again
        (:mod:`crane_hil.transport.dynamixel.reboot`): its RAM is back at power-on values,
        torque off. Only for a motor in hardware error, whose torque is off already: a motor
        that reports none is refused (ConfigError) before anything is written, since its reboot
        would drop the joint it may hold."""
        self._require_open()
        if dxl_id not in self._ids:
            raise ConfigError(f"{self.port_name}: ID {dxl_id} is no motor of the arm; IDs: "
                              f"{', '.join(map(str, self._ids))}")
        i = self._ids.index(dxl_id)
        with self._port.margin(self.config_timeout_ms):
            if not self._read(dxl_id, self._regs.hardware_error_status):
                raise ConfigError(f"{self.port_name}: ID {dxl_id} ({self.arm.joints[i].name}) reports "
                                  "no hardware error: a reboot would switch its torque off and drop "
                                  "the joint it holds; nothing was sent")
            outcome = reboot_motor(self, dxl_id, answer_within_s)
        self._reply_clock.reset()  # its Realtime Tick starts again from 0
        if outcome.answered:
            self._hw_error[i] = outcome.hardware_error
        self._torque_enabled = tuple(t and j != i for j, t in enumerate(self._torque_enabled))
        return outcome

    # -- per tick ----------------------------------------------------------------------------
    def write_currents(self, current: np.ndarray) -> None:
        """One Sync Write of Goal Current (A, (7,), clamped at each Current Limit)."""
        self._require_open()
        if self._fatal is not None:
            raise self._fatal
        if self.held:
            raise TransportError(f"{self.port_name}: the arm is held in position mode; "
                                 f"start_current_control() first")
        self._require_fresh_state()
        amps = np.asarray(current, dtype=float)
        if amps.shape != self._shape:
            raise ValueError(f"current must be {len(self._ids)} finite values in A, got {amps!r}")
        # ArmProfile.current_to_counts in scalar form: rint (round half to even, as round()),
        # clip at +-Current Limit counts; then the Sync Write parameters ID, LO, HI per motor
        param: list[int] = []
        try:
            for (dxl_id, d, unit, limit), a in zip(self._goal_consts, amps.tolist(), strict=True):
                c = round(d * a / unit)  # NaN: ValueError; inf (or a / unit overflows): Overflow
                if c > limit:
                    c = limit
                elif c < -limit:
                    c = -limit
                c &= 0xFFFF
                param += (dxl_id, c & 0xFF, c >> 8)
        except (ValueError, OverflowError):
            param = None
        if param is None:  # not finite, or so large that a / unit overflows: the numpy path
            if not np.all(np.isfinite(amps)):
                raise ValueError(f"current must be {len(self._ids)} finite values in A, got "
                                 f"{amps!r}")
            self._sync_write_goal(self.arm.current_to_counts(amps))
        else:
            self._send_goal(param)
        self.stats["writes"] += 1

    @property
    def watchdog_tripped(self) -> bool:
        """A poll found a motor's Bus Watchdog tripped (the arm limp in current control): goal
        writes are refused until the hand-over to position control clears it. The state reads
        go on: the motors answer, and the stop needs the posture to hold."""
        return self._fatal is not None

    def poll_watchdog(self) -> bool:
        """Read every motor's Bus Watchdog now; True if one has tripped (see
        :attr:`watchdog_tripped`). A stop after a host freeze asks before it writes: the
        round-robin poll of the loop may not come round to it for a few ticks."""
        self._require_open()
        if self._fatal is None and not self.held:
            with self.patient():
                values = self.modes.sync_read("bus_watchdog")
            tripped = [i for i, v in zip(self._ids, values, strict=True) if v < 0]
            if tripped:
                self._trip(tripped)
        return self._fatal is not None

    def _trip(self, ids: list[int]) -> WatchdogTrippedError:
        self._fatal = WatchdogTrippedError(
            f"{self.port_name}: Bus Watchdog tripped on ID(s) {ids}: the host was silent longer "
            f"than {self.watchdog_ms} ms and the arm went limp; goal writes are ignored until the "
            f"hand-over to position control")
        return self._fatal

    def read_motor(self, joint: int) -> MotorReading:
        """A plain Read of the state block (Realtime Tick ... Present Position) of the motor of
        joint ``joint`` alone. Inside :meth:`patient` it first lets late replies go by, as the
        group read does; the SDK takes only a status packet of that motor's ID. Its Alert bit
        makes the driver read that motor's Hardware Error Status."""
        self._require_open()
        dxl_id, block = self._ids[joint], self._state
        if self._patient:
            self._settle()
        data, comm, error = self._guard(self._ph.readTxRx, dxl_id, block.address, block.length)
        if comm == sdk.COMM_SUCCESS and len(data) != block.length:  # short: corrupt, no crash
            comm = sdk.COMM_RX_CORRUPT
        self._in_flight = comm != sdk.COMM_SUCCESS
        if comm != sdk.COMM_SUCCESS:
            raise _comm_error(self.port_name, f"read of ID {dxl_id} ({self.arm.joints[joint].name}) "
                              "alone", self._ph, comm)
        _, cur, vel, pos = block.decode(data)
        if error & _ALERT and not self._hw_error[joint]:
            self._hw_error[joint] = self._read(dxl_id, self._regs.hardware_error_status)
        zeros, units = self._count_zeros[:, joint], self._count_units[:, joint]
        return MotorReading(q=float((pos - zeros[0]) * units[0]), dq=float(vel * units[1]),
                            current=float(cur * units[2]), hardware_error=self._hw_error[joint])

    def read_state(self) -> ArmState:
        """One group read of current/velocity/position (plus an error poll when due).

        A reply is taken only if it answers this request (its Realtime Tick is not older than
        the request: :mod:`~crane_hil.transport.dynamixel.freshness`) and, in the loop, came
        within :attr:`max_reply_s`; otherwise the read fails with BusLateError, a stale state
        for the timing policy. Inside :meth:`patient` (a stop) a fresh reply is taken however
        late it came within the stop's timeout."""
        self._require_open()
        t_start = time.perf_counter()
        attempts = 0
        while True:
            attempts += 1
            if self._patient:
                self._settle()
            comm, result = self._transact_state(self._fast)
            if comm == sdk.COMM_SUCCESS:
                self._in_flight = False  # replies come in order: none of an earlier one is due
                break
            self._in_flight = True
            elapsed_ms = (time.perf_counter() - t_start) * 1000.0
            retry_ms = self._port.timeout_ms((11 + self._state.length) * len(self._ids))
            if (attempts >= MAX_READ_ATTEMPTS or elapsed_ms + retry_ms > self.period * 1000.0
                    or self._patient):
                self._stale = True
                self.stats["read_failures"] += 1
                what = (f"{'fast ' if self._fast else ''}sync read of IDs {self._ids} failed after "
                        f"{attempts} attempt(s), {elapsed_ms:.1f} ms")
                if comm in (COMM_LATE, COMM_STALE):
                    raise BusLateError(f"{self.port_name}: {what}: {result}; {LATE_CAUSE}",
                                       self._stale_s if comm == COMM_STALE else None)
                raise _comm_error(self.port_name, what, self._ph, comm)
            self.stats["read_retries"] += 1
        t = self.clock()
        self._stale = False
        self.stats["reads"] += 1
        cur, vel, pos, errors = result
        if max(errors) & _ALERT:  # error bytes are < 256: some has bit 7 iff the largest has
            hw_error = self._hw_error
            for i, err in enumerate(errors):
                if err & _ALERT and not hw_error[i]:
                    self._alert_pending = True
        voltage = temperature = self._nan
        now = t  # the poll schedule runs on the bus's clock (simulated in the stepped mode)
        if self._alert_pending or now >= self._next_poll:
            polled = self._poll(now)
            if polled is not None:
                voltage, temperature = polled
        # ArmProfile.counts_to_q / _dq / _current at once, into one fresh (3, 7) array whose rows
        # the state takes: this driver is the boundary that built them (7 finite floats each,
        # from integer counts), so ArmState.trusted skips the copies and checks
        counts = np.array((pos, vel, cur), dtype=float)
        counts -= self._count_zeros
        counts *= self._count_units
        q, dq, current = counts
        return ArmState.trusted(t, q, dq, current, tuple(self._hw_error), voltage, temperature)

    def _poll(self, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The error-poll transaction due at ``now`` (the bus's clock); returns (voltage,
        temperature) when it read them, else None."""
        regs = self._regs
        block = regs.status if self._alert_pending else self._polls[self._poll_index]
        if not self._alert_pending:
            self._poll_index = (self._poll_index + 1) % len(self._polls)
        comm, rows = self._sync_read(block.address, block.length, fast=self._fast)
        self._next_poll = now + self.error_poll_period
        self.stats["polls"] += 1
        if comm != sdk.COMM_SUCCESS:
            # the tick's state read succeeded; a lost poll is retried on the next tick
            self._in_flight = True
            self.stats["poll_failures"] += 1
            self._next_poll = now
            return None
        self._alert_pending = False
        values = [block.decode(r) for r, _ in rows]
        if block is regs.status:  # (torque enable, hardware error status) per motor
            self._torque_enabled = tuple(bool(v[0]) for v in values)
            self._hw_error = [v[1] for v in values]
        elif block is regs.supply:  # (input voltage, temperature) counts per motor
            voltage = np.array([v[0] for v in values], dtype=float) * self.arm.input_voltage_units
            temperature = np.array([v[1] for v in values], dtype=float) * self.arm.temperature_units
            return voltage, temperature
        else:  # Bus Watchdog, signed: -1 once tripped
            self.watchdog_values = tuple(v[0] for v in values)
            tripped = [self._ids[i] for i, v in enumerate(self.watchdog_values) if v < 0]
            if tripped and not self.held and self._fatal is None:  # held, a trip only brakes
                raise self._trip(tripped)  # once: the tick that found it fails; reads go on
        return None

    # -- transactions ------------------------------------------------------------------------
    def _transact_state(self, fast: bool):
        """The state group read; returns (comm, (current, velocity, position, errors) counts
        per ID), or (comm, None) on a failed transaction, or (COMM_LATE | COMM_STALE, why) for a
        reply that came too late or answers an earlier request (:meth:`_judge`)."""
        block = self._state
        t_send = time.monotonic()
        if not fast:
            comm, rows = self._sync_read(block.address, block.length, False)
            t_recv = time.monotonic()
            if comm != sdk.COMM_SUCCESS:
                return comm, None
            decode = block.decode
            values = [decode(r) for r, _ in rows]
            verdict = self._judge(t_send, t_recv, [v[0] for v in values])
            if verdict is not None:
                return verdict
            return comm, ([v[1] for v in values], [v[2] for v in values],
                          [v[3] for v in values], [e for _, e in rows])
        # _sync_read(block.address, block.length, True) with the reply decoded in one unpack
        ph = self._ph
        comm = self._guard(ph.syncReadTx, block.address, block.length, self._ids, len(self._ids),
                           True)
        if comm != sdk.COMM_SUCCESS:
            return comm, None
        stale = None  # the verdict on a late answer to an earlier request, read before this one's
        while True:
            packet, comm = self._guard(ph.rxPacket, True)
            t_recv = time.monotonic()
            if comm != sdk.COMM_SUCCESS:
                return stale or (comm, None)  # no answer of its own: late, if a late one came
            if packet[4] != sdk.BROADCAST_ID:
                return sdk.COMM_RX_CORRUPT, None
            raw = bytes(packet)
            if _STUFFED in raw:  # the SDK does not un-stuff fast replies
                raw = bytes(ph.removeStuffing(packet))
            if len(raw) < self._fast_state_len:
                return sdk.COMM_RX_CORRUPT, None
            v = self._fast_state.unpack_from(raw, 8)  # per ID: ERR ID TICK CUR VEL POS CRC
            if v[1::7] != self._ids_tuple:
                return sdk.COMM_RX_CORRUPT, None
            # one status packet for all seven motors, composed as the request passes along the
            # chain: the first motor's tick dates it (an answer to an earlier request is old in
            # every motor's data); a third of the cost of judging all seven, every tick
            verdict = self._judge(t_send, t_recv, v[2:3])
            if verdict is None:
                return comm, (v[3::7], v[4::7], v[5::7], v[0::7])
            if verdict[0] != COMM_STALE:
                return verdict
            stale = verdict
            # the late answer to an earlier request: this request's own answer is behind it
            # (replies come in order), so the wait goes on for it until the same deadline
            # (rxPacket times out against the deadline the request set). A new request instead
            # would flush that answer with the port and start over, and at 1 kHz one late reply
            # then cost a run of ticks each refusing the answer to the one before

    def _judge(self, t_send: float, t_recv: float, ticks) -> tuple[int, str] | None:
        """None if a state reply sent at ``t_send`` and received at ``t_recv`` (s, monotonic)
        with Realtime Tick ``ticks`` answers its request in time, else (COMM_STALE | COMM_LATE,
        why). In the loop a fresh reply must come within :attr:`max_reply_s`; in a stop
        (:meth:`patient`) within the transaction's timeout."""
        if not self.check_replies:
            return None
        stale_ms = self._reply_clock.stale_by_ms(t_send * 1000.0, t_recv * 1000.0, ticks)
        if stale_ms > 0:
            self._stale_s = stale_ms / 1000.0
            self.stats["stale_replies"] += 1
            self._late_seen = True
            return COMM_STALE, (f"a reply taken {stale_ms:.0f} ms or more before its request was "
                                f"sent (the late answer to an earlier request)")
        took = t_recv - t_send
        if took > self.max_reply_s and not self._patient:
            self.stats["late_replies"] += 1
            self._late_seen = True
            return COMM_LATE, (f"the reply took {took * 1e3:.1f} ms, more than the "
                               f"{self.max_reply_s * 1e3:.1f} ms a state read may take in the "
                               f"loop (one control period)")
        return None

    @contextlib.contextmanager
    def patient(self):
        """The transactions of a stop: no control period to keep, so a reply may come late. On
        a bus that has answered late (or with the answer to an earlier request), each
        transaction first waits for the line to go quiet (:meth:`_settle`) and then waits up to
        :data:`LATE_MARGIN_MS` for its reply; otherwise with the set-up timeout."""
        self._require_open()
        saved = self._patient
        self._patient = True
        self._port.is_using = False  # a transaction cut short (Ctrl-C) must not block these
        try:
            with self._port.margin(self.config_timeout_ms):
                yield
        finally:
            self._patient = saved

    def _settle(self) -> None:
        """Before a patient transaction: after a failed one, discard what arrives until the
        line has been silent for :data:`QUIET_MS` (the late replies to requests that timed out;
        after a success none is due: replies come in order); on a bus that has answered late,
        wait up to :data:`LATE_MARGIN_MS` for the answer. BusLateError if the line does not go
        quiet within :data:`DRAIN_BUDGET_MS`."""
        if not self._patient:
            return
        if self._late_seen:
            self._port.margin_ms = max(self._port.margin_ms, LATE_MARGIN_MS)
        if not self._in_flight:
            return
        # through _guard: a port that has gone (termios/OSError in its flush) is a PortError
        quiet, discarded = self._guard(type(self._port).drain, QUIET_MS, DRAIN_BUDGET_MS)
        self.stats["drained_bytes"] += discarded
        if discarded:
            self._late_seen = True
            self._port.margin_ms = max(self._port.margin_ms, LATE_MARGIN_MS)
        if not quiet:
            raise BusLateError(f"{self.port_name}: the line did not go quiet for {QUIET_MS:g} ms "
                               f"within {DRAIN_BUDGET_MS / 1000:g} s ({discarded} bytes of late "
                               f"replies discarded); {LATE_CAUSE}")

    def _sync_read(self, address: int, length: int, fast: bool, ids: list[int] | None = None):
        """Sync Read (or Fast Sync Read) of ``ids`` (default all); returns (comm, [(data, error)
        per ID])."""
        ids = self._ids if ids is None else ids
        ph, n = self._ph, len(ids)
        comm = self._guard(ph.syncReadTx, address, length, ids, n, fast)
        if comm != sdk.COMM_SUCCESS:
            return comm, None
        if not fast:
            rows = []
            for dxl_id in ids:
                data, comm, error = self._guard(ph.readRx, dxl_id, length)
                if comm != sdk.COMM_SUCCESS:
                    return comm, None
                if len(data) != length:  # a short status packet: corrupt, not a crash in decode
                    return sdk.COMM_RX_CORRUPT, None
                rows.append((data, error))
            return comm, rows
        packet, comm = self._guard(ph.rxPacket, True)
        if comm != sdk.COMM_SUCCESS:
            return comm, None
        if packet[4] != sdk.BROADCAST_ID:
            return sdk.COMM_RX_CORRUPT, None
        if _STUFFED in bytes(packet):  # the SDK does not un-stuff fast replies
            packet = ph.removeStuffing(packet)
        rows, block = [], length + 4  # ERR ID DATA CRC
        base = 8
        if len(packet) < base + n * block:
            return sdk.COMM_RX_CORRUPT, None
        for k, dxl_id in enumerate(ids):
            at = base + k * block
            if packet[at + 1] != dxl_id:
                return sdk.COMM_RX_CORRUPT, None
            rows.append((packet[at + 2:at + 2 + length], packet[at]))
        return comm, rows

    def _sync_write_goal(self, counts: np.ndarray) -> None:
        param: list[int] = []
        for dxl_id, c in zip(self._ids, counts, strict=True):
            raw = int(c) & 0xFFFF
            param += (dxl_id, raw & 0xFF, raw >> 8)
        self._send_goal(param)

    def _send_goal(self, param: list[int]) -> None:
        """The Sync Write of Goal Current; ``param``: ID, LO, HI per motor."""
        goal = self._goal
        comm = self._guard(self._ph.syncWriteTxOnly, goal.address, goal.size, param, len(param))
        if comm != sdk.COMM_SUCCESS:
            raise _comm_error(self.port_name, "sync write of Goal Current", self._ph, comm)

    def _guard(self, fn, *args):
        """Call an SDK function on the port; a transport failure (:data:`TRANSPORT_FAILURES`: a
        vanished device, a closed port) becomes PortError with the original as its cause.

        Whatever escapes the SDK (also Ctrl-C in the middle of a transaction) leaves its
        ``is_using`` flag set, and the SDK then refuses every later transaction with
        COMM_PORT_BUSY: close() could no longer switch the torque off. The flag is cleared here.
        """
        try:
            return fn(self._port, *args)
        except BaseException as exc:
            if self._port is not None:
                self._port.is_using = False
            if isinstance(exc, TRANSPORT_FAILURES):
                raise PortError(f"{self.port_name}: port failed: {_reason(exc)}") from exc
            raise  # anything else (TypeError, AttributeError, ...) is a bug: not a port problem

    def _read(self, dxl_id: int, reg: Register) -> int:
        name = reg.name
        data, comm, error = self._guard(self._ph.readTxRx, dxl_id, reg.address, reg.size)
        if comm != sdk.COMM_SUCCESS:
            raise _comm_error(self.port_name, f"read {name} of ID {dxl_id}", self._ph, comm)
        self._check_error(dxl_id, f"read {name}", error)
        return reg.to_signed(int.from_bytes(bytes(data), "little"))

    def _write(self, dxl_id: int, reg: Register, value: int) -> None:
        name = reg.name
        data = list(reg.to_unsigned(int(value)).to_bytes(reg.size, "little"))
        comm, error = self._guard(self._ph.writeTxRx, dxl_id, reg.address, reg.size, data)
        if comm != sdk.COMM_SUCCESS:
            raise _comm_error(self.port_name, f"write {name}={value} to ID {dxl_id}", self._ph,
                              comm)
        # an Alert fails a torque-on (a motor in hardware error refuses it), not a torque-off
        self._check_error(dxl_id, f"write {name}={value}", error,
                          alert_ok=reg is not self._regs.torque_enable or not value)

    def _write_all(self, reg: Register, value: int, strict: bool = True) -> None:
        failures = []
        for dxl_id in self._ids:
            try:
                self._write(dxl_id, reg, value)
            except TransportError as exc:
                if strict:
                    raise
                failures.append(str(exc))
        if failures:
            raise TransportError("; ".join(failures))

    def _check_error(self, dxl_id: int, what: str, error: int, alert_ok: bool = True) -> None:
        if error & _ALERT and not alert_ok:
            raise MotorHardwareError(f"{self.port_name}: ID {dxl_id}: {what}: hardware error "
                                     f"(Alert); read Hardware Error Status (70) and reboot "
                                     f"(crane-hil park reboot)")
        if error & 0x7F:
            text = self._ph.getRxPacketError(error & 0x7F)
            raise TransportError(f"{self.port_name}: ID {dxl_id}: {what}: {text} "
                                 f"(0x{error & 0x7F:02X})")

    def _comm_failure(self, what: str, comm: int) -> TransportError:
        return _comm_error(self.port_name, what, self._ph, comm)

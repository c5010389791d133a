"""The two transport contracts the loop talks to: an arm bus and a force sensor.

Every backend (simulated, Dynamixel over dynamixel-sdk, DynPick over serial or CAN) implements one of
these. The loop cannot tell them apart. SI units only: raw counts and register addresses never leave a
backend.

Lifecycle (all backends):

* ``open()`` connects and leaves the device *safe*: arm torque off with goal current 0, except an arm
  that a previous stop left *held* by the servos' own position control: that one stays held
  (``held`` is True) until :meth:`ArmBus.start_current_control` takes it over;
* ``close()`` leaves it safe again and releases the port: an arm that :meth:`ArmBus.hold_position`
  handed to the servos stays held (torque on, Bus Watchdog armed), any other gets goal current 0,
  torque off and its watchdog cleared; it is idempotent and never raises for a device that is
  already gone;
* both are context managers (``with bus:`` opens and closes).

The shared logic lives here, as python-can's ``BusABC`` keeps it: ``open()``/``close()`` are
idempotent and call the backend's ``_connect()``/``_disconnect()``; ``_require_open()``, the
refusal to write after a failed read (``_require_fresh_state()``, with the backend setting
``_stale``) and the tare's argument check are written once.
"""

from __future__ import annotations

import abc
import contextlib
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from crane_hil.errors import ConfigError, PortError, StaleStateError, TransportError

N_JOINTS = 7


def _frozen(array, shape: tuple[int, ...], name: str) -> np.ndarray:
    out = np.array(array, dtype=float, copy=True)
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class ArmState:
    """One read of the arm.

    t: timestamp of the read, s, on the clock the loop runs on (simulated or monotonic).
    q: joint angles, rad, (7,), J1..J7, zero at the profile's zero count.
    dq: joint velocities, rad/s, (7,).
    current: present currents, A, (7,).
    hardware_error: Hardware Error Status per joint (bit field, 0 = fine), (7,) ints; for the
        simulated bus the bits an injected fault sets.
    input_voltage: V per joint, or NaN where not read this tick.
    temperature: degC per joint, or NaN where not read this tick.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    current: np.ndarray
    hardware_error: tuple[int, ...] = (0,) * N_JOINTS
    input_voltage: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, np.nan))
    temperature: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, np.nan))

    def __post_init__(self) -> None:
        for name in ("q", "dq", "current", "input_voltage", "temperature"):
            object.__setattr__(self, name, _frozen(getattr(self, name), (N_JOINTS,), name))
        if len(self.hardware_error) != N_JOINTS:
            raise ValueError(f"hardware_error must have {N_JOINTS} entries")
        object.__setattr__(self, "hardware_error", tuple(int(b) for b in self.hardware_error))

    @classmethod
    def trusted(
        cls,
        t: float,
        q: np.ndarray,
        dq: np.ndarray,
        current: np.ndarray,
        hardware_error: tuple[int, ...],
        input_voltage: np.ndarray,
        temperature: np.ndarray,
    ) -> ArmState:
        """A state from a backend that already holds its values in the checked form: float64
        arrays of shape (7,) that nobody writes to afterwards (fresh each read, or read-only
        constants), and a tuple of 7 ints. No copy and no check (the backend is the boundary
        that validated its units once); the arrays are made read-only."""
        for value in (q, dq, current, input_voltage, temperature):
            if value.flags.writeable:
                value.flags.writeable = False
        return cls.read_only(t, q, dq, current, hardware_error, input_voltage, temperature)

    @classmethod
    def read_only(
        cls,
        t: float,
        q: np.ndarray,
        dq: np.ndarray,
        current: np.ndarray,
        hardware_error: tuple[int, ...],
        input_voltage: np.ndarray,
        temperature: np.ndarray,
    ) -> ArmState:
        """:meth:`trusted` for a backend whose arrays are read-only already (the simulated bus:
        its readings are read-only constants, its joints a read-only array): not even a flag is
        looked at."""
        state = object.__new__(cls)
        # a frozen dataclass's fields live in its __dict__: set there, instead of seven
        # object.__setattr__ calls
        fields = state.__dict__
        fields["t"] = t
        fields["q"] = q
        fields["dq"] = dq
        fields["current"] = current
        fields["hardware_error"] = hardware_error
        fields["input_voltage"] = input_voltage
        fields["temperature"] = temperature
        return state


@dataclass(frozen=True)
class WrenchSample:
    """One force-sensor sample, already tared and rotated into the robot base frame.

    t: host timestamp, s (monotonic clock, or simulated time for the simulated sensor).
    force: N, (3,): the force the robot exerts on the environment, base frame
        (pressing down gives negative z, the article's [8] convention).
    torque: N*m, (3,), base frame, about the sensor origin.
    saturated: per axis (Fx Fy Fz Mx My Mz), True where the raw count sits at a saturation threshold.
    raw: the raw counts of the record, (6,) ints (for diagnosis; offset not removed).
    """

    t: float
    force: np.ndarray
    torque: np.ndarray
    saturated: tuple[bool, ...] = (False,) * 6
    raw: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "force", _frozen(self.force, (3,), "force"))
        object.__setattr__(self, "torque", _frozen(self.torque, (3,), "torque"))
        if len(self.saturated) != 6:
            raise ValueError("saturated must have 6 entries")

    @classmethod
    def trusted(
        cls,
        t: float,
        force: np.ndarray,
        torque: np.ndarray,
        saturated: tuple[bool, ...],
        raw: tuple[int, ...],
    ) -> WrenchSample:
        """A sample from converter code that already made fresh float64 (3,) arrays and a tuple of
        6 bools: no copy, no check; the arrays are made read-only."""
        if force.flags.writeable:
            force.setflags(write=False)
        if torque.flags.writeable:
            torque.setflags(write=False)
        return cls.read_only(t, force, torque, saturated, raw)

    @classmethod
    def read_only(
        cls,
        t: float,
        force: np.ndarray,
        torque: np.ndarray,
        saturated: tuple[bool, ...],
        raw: tuple[int, ...],
    ) -> WrenchSample:
        """:meth:`trusted` for converter code whose arrays are read-only already (the halves of
        one read-only wrench array): not even a flag is looked at."""
        sample = object.__new__(cls)
        fields = sample.__dict__  # a frozen dataclass's fields live in its __dict__
        fields["t"] = t
        fields["force"] = force
        fields["torque"] = torque
        fields["saturated"] = saturated
        fields["raw"] = raw
        return sample


@dataclass(frozen=True)
class PositionHold:
    """How the servos' own position control is to hold the arm (current-based position control,
    Operating Mode 5): the end state of a controlled stop (IEC 60204-1 category 2).

    q: the posture to hold, rad (7,).
    current_limit: Goal Current per joint, A (7,): in mode 5 the most current the position loop may
        use, so Kt x this bounds the torque each joint can put on a person pushing it away.
    p_gain, i_gain, d_gain: Position P/I/D Gain (registers 84/82/80) in the servo's own units
        (KPP = P/128, KPI = I/65536, KPD = D/16 per control period); they are the numbers a
        Dynamixel user tunes, and no SI form of them is published for mode 5.
    profile_velocity: how fast the servos move their goal to ``q``, rad/s (0 = at once: the goal
        is the present posture, or a few degrees from it).
    torque: the torque the hold must supply at ``q`` (its gravity load), N*m (7,), or None. The
        goal is then set past ``q`` by torque / stiffness of the proportional loop, so the servo
        delivers that torque at ``q`` instead of sagging until the error does (droop
        compensation; as good as the torque constant and the gain's unit).
    unconfirmed: joints (indices, J1 = 0) whose motors do not answer (a stop's read found them
        silent): their entry of ``q`` is their posture in the last good state, and they get the
        same writes as the others, but nothing of theirs is read back (the hold is sent, not
        confirmed).
    left_alone: joints whose motors do not answer and that get nothing at all (no posture recent
        enough to hold them at): their entry of ``q`` is not used, and they keep whatever they
        were doing (no torque off either). At least one joint must be neither.
    """

    q: np.ndarray
    current_limit: np.ndarray
    p_gain: int
    i_gain: int
    d_gain: int
    profile_velocity: float = 0.0
    torque: np.ndarray | None = None
    unconfirmed: tuple[int, ...] = ()
    left_alone: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _frozen(self.q, (N_JOINTS,), "q"))
        object.__setattr__(
            self, "current_limit", _frozen(self.current_limit, (N_JOINTS,), "current_limit")
        )
        if not (np.isfinite(self.q).all() and (self.current_limit >= 0).all()):
            raise ValueError("q must be finite and current_limit >= 0 A")
        for name in ("p_gain", "i_gain", "d_gain"):
            if not 0 <= int(getattr(self, name)) <= 16383:
                raise ValueError(f"{name} must be 0..16383 (servo units)")
        if not (np.isfinite(self.profile_velocity) and self.profile_velocity >= 0):
            raise ValueError("profile_velocity must be >= 0 rad/s")
        if self.torque is not None:
            object.__setattr__(self, "torque", _frozen(self.torque, (N_JOINTS,), "torque"))
            if not np.isfinite(self.torque).all():
                raise ValueError("torque must be finite")
        for name in ("unconfirmed", "left_alone"):
            joints = tuple(int(i) for i in getattr(self, name))
            if any(not 0 <= i < N_JOINTS for i in joints):
                raise ValueError(f"{name} must be joint indices 0..{N_JOINTS - 1}, got {joints}")
            object.__setattr__(self, name, joints)
        silent = set(self.unconfirmed) | set(self.left_alone)
        if set(self.unconfirmed) & set(self.left_alone) or len(silent) == N_JOINTS:
            raise ValueError("unconfirmed and left_alone must not share a joint, and one joint at "
                             "least must answer")

    @property
    def answering(self) -> tuple[int, ...]:
        """The joints whose motors answer: those the hold is read back from."""
        silent = set(self.unconfirmed) | set(self.left_alone)
        return tuple(i for i in range(N_JOINTS) if i not in silent)


@dataclass(frozen=True)
class MotorReading:
    """One motor read alone (:meth:`ArmBus.read_motor`): q, rad; dq, rad/s; current, A; its
    Hardware Error Status (0 = fine), as far as the bus knows it."""

    q: float
    dq: float
    current: float
    hardware_error: int = 0


@dataclass(frozen=True)
class MotorStatus:
    """One motor as ``status()`` reads it: joint name, Dynamixel ID (0 where none), Operating
    Mode (0 current, 3 position, 5 current-based position), torque on, q (rad), Bus Watchdog
    register (0 off, > 0 armed in 20 ms steps, -1 tripped), Hardware Error Status."""

    joint: str
    dxl_id: int
    operating_mode: int
    torque_enabled: bool
    q: float
    watchdog: int
    hardware_error: int


class Device(abc.ABC):
    """The lifecycle both contracts share: idempotent ``open()``/``close()`` around the backend's
    ``_connect()``/``_disconnect()``, ``is_open``, ``_require_open()``, a context manager."""

    #: backend name in the registry, e.g. "sim", "dynamixel", "dynpick-serial"
    name: str = "abstract"

    def open(self) -> None:
        """Connect and leave the device safe (an arm: torque off, goal current 0). Idempotent."""
        if not self.is_open:
            self._connect()

    def close(self) -> None:
        """Leave the device safe and release its port. Idempotent; never raises for a gone device."""
        if self.is_open:
            self._disconnect()

    @abc.abstractmethod
    def _connect(self) -> None:
        """The backend's open (called only while not open)."""

    @abc.abstractmethod
    def _disconnect(self) -> None:
        """The backend's close (called only while open); must not raise for a gone device."""

    @property
    @abc.abstractmethod
    def is_open(self) -> bool:
        """True between a successful ``open()`` and ``close()``."""

    @property
    @abc.abstractmethod
    def where(self) -> str:
        """How messages name the device (its port, for a real one)."""

    def _require_open(self) -> None:
        if not self.is_open:
            raise PortError(f"{self.where} is not open")

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ArmBus(Device):
    """The arm: seven current-controlled joints read and written once per tick in one batch.

    After a run, :meth:`hold_position` hands the arm to the servos' own position control, and the
    next run's :meth:`start_current_control` takes it back, each with a torque-off window of a
    few ms (Operating Mode is an EEPROM item: it can change only with torque off).
    """

    #: True from a failed read_state until a read succeeds; write_currents refuses meanwhile
    _stale: bool = False
    #: True while the servos' own position control holds the arm (set by hold_position, and by
    #: open() when it finds the arm held)
    held: bool = False
    #: a motor's Bus Watchdog tripped while the bus still answers (the arm went limp in current
    #: control): goal writes are refused until hold_position() hands the arm over
    watchdog_tripped: bool = False
    #: the joints (indices, J1 = 0) the last :meth:`hold_position` could not hold: their motors
    #: report a hardware error (the servo cut its own torque; only a reboot brings it back), so
    #: they are limp while the others hold
    limp_joints: tuple[int, ...] = ()
    #: the joints whose motors did not answer the last :meth:`hold_position` (its
    #: ``unconfirmed`` and ``left_alone``) or, for ``park``, the ping of ``attach()``; status()
    #: leaves them out
    silent_joints: tuple[int, ...] = ()
    #: False when the last close() could not confirm its writes (goal current 0, torque off): the
    #: device had gone, so the motors' Bus Watchdog is what stops them
    close_confirmed: bool = True
    #: with ``close_confirmed`` False: True if close() did send its torque-off writes and only
    #: their confirmation was lost (then the arm is most likely limp, and the Bus Watchdog has
    #: nothing to stop), False if the port failed before they went out
    close_writes_sent: bool = True

    def patient(self) -> contextlib.AbstractContextManager:
        """A context for a stop's transactions, which have no control period to keep: a bus
        whose replies may come late (the Dynamixel driver) waits longer for them, and for late
        replies to earlier requests to go by first. Others need nothing."""
        return contextlib.nullcontext()

    def poll_watchdog(self) -> bool:
        """Ask the motors now whether a Bus Watchdog tripped (:attr:`watchdog_tripped`); a bus
        without one answers False."""
        return self.watchdog_tripped

    def restart_current_control(self, current: np.ndarray) -> None:
        """After a watchdog trip (:meth:`poll_watchdog`): clear it with torque off, then current
        control with ``current`` (A, (7,)) as the first goal; no earlier goal acts again. Only a
        bus with a watchdog trips."""
        raise TransportError(f"{self.where}: has no Bus Watchdog to restart from")

    @property
    def where(self) -> str:
        """How messages name this bus (the port, for a real one)."""
        return f"{self.name} bus"

    def _require_fresh_state(self) -> None:
        """No command after a failed read: it would be computed from a stale state."""
        if self._stale:
            raise StaleStateError(f"{self.where}: refusing to write currents: the last read_state "
                                  "failed; a successful read must come first")

    @abc.abstractmethod
    def read_state(self) -> ArmState:
        """Read positions, velocities and currents of all joints in one transaction.

        Raises a :class:`~crane_hil.errors.TransportError` subclass (BusTimeoutError,
        BusCorruptError, PortError) when the read failed; never returns stale data.
        """

    @abc.abstractmethod
    def read_motor(self, joint: int) -> MotorReading:
        """Read the motor of joint ``joint`` (J1 = 0) alone, in a transaction of its own (the
        state registers of that one motor). For a stop whose group read failed: which motors
        still answer, and where they are. Raises a :class:`~crane_hil.errors.TransportError`
        subclass when that motor gives no valid reply; a success does not make the bus's state
        fresh (``write_currents`` still needs a :meth:`read_state`)."""

    @abc.abstractmethod
    def write_currents(self, current: np.ndarray) -> None:
        """Send goal currents (A, (7,)) to all joints at once. Values beyond a joint's current
        limit are clamped by the backend (as the servo would)."""

    @abc.abstractmethod
    def enable_torque(self) -> None:
        """Switch torque on for all joints (goal current must already be safe)."""

    @abc.abstractmethod
    def disable_torque(self) -> None:
        """Switch torque off for all joints."""

    @abc.abstractmethod
    def hold_position(self, hold: PositionHold) -> None:
        """Hand the arm to the servos' own position control: torque off -> Operating Mode 5 ->
        set again what the mode change reset (profile, gains, Goal Current) -> Goal Position ->
        torque on, as one burst so the torque-off window is a few ms; the Bus Watchdog stays
        armed. A motor that reports a hardware error is left as its servo put it (torque off)
        and named in :attr:`limp_joints`; a healthy motor that does not take the hold raises.
        Motors that do not answer (``hold.unconfirmed``, ``hold.left_alone``) are not read: the
        first get the same writes unconfirmed, the second nothing; both are named in
        :attr:`silent_joints`.
        Afterwards ``held`` is True and only :meth:`read_state`, :meth:`status`,
        :meth:`hold_position`, :meth:`start_current_control`, :meth:`disable_torque` and
        :meth:`close` apply (``write_currents`` raises)."""

    def start_current_control(self, current: np.ndarray) -> None:
        """Goal currents (A, (7,)) written, then torque on, in current mode. A held arm is
        switched back with the same few-ms torque-off window as :meth:`hold_position`, the goal
        currents written before its torque comes back on. This default suits a backend whose
        arm is never held; the backends override it."""
        self.write_currents(current)
        self.enable_torque()

    @abc.abstractmethod
    def status(self) -> list[MotorStatus]:
        """One :class:`MotorStatus` per joint, J1..J7, but those of :attr:`silent_joints` (set-up
        speed, not per tick)."""

    @property
    @abc.abstractmethod
    def torque_enabled(self) -> tuple[bool, ...]:
        """Torque Enable per joint, J1..J7, as last written or read back."""


class ForceSensor(Device):
    """A six-axis force/torque sensor."""

    @property
    def where(self) -> str:
        """How messages name this sensor (its port, for a real one)."""
        return f"{self.name} force sensor"

    @abc.abstractmethod
    def read(self) -> WrenchSample:
        """Return the newest complete sample, tared, in the base frame.

        Raises :class:`~crane_hil.errors.SensorTimeoutError` if none arrives within the deadline.
        """

    def read_newest(self) -> WrenchSample | None:
        """What the loop calls once per tick: the newest sample that arrived since the previous
        call, or None when none has yet, without waiting for one. A sensor that streams (or
        answers a pipelined request) at its own rate need not keep step with the loop; the
        supervisor judges how old the newest sample may be (the timing policy). This default
        suits a backend whose :meth:`read` always has a sample at once (the simulated one)."""
        return self.read()

    def tare(self, samples: int = 100) -> None:
        """Average ``samples`` readings at rest and subtract them from then on."""
        if samples < 1:
            raise ConfigError(f"tare needs at least 1 sample, got {samples}")
        self._tare(samples)

    @abc.abstractmethod
    def _tare(self, samples: int) -> None:
        """The backend's tare over ``samples`` (>= 1) readings."""


"""Simulated backends: the arm bus and the force sensor on a MuJoCo plant, peers of the real ones.

They behave like the devices where it matters to the controller:

* positions quantised to 4096 counts per turn, velocities to 0.229 rpm, currents to 2.69 mA, goal
  current clamped at each motor's current limit (all from the motor profiles, the same conversion
  code the Dynamixel driver uses);
* goal current becomes joint torque through the profile's torque constants (``true_torque_scale``
  lets the plant's real constant differ from the nominal one, as it does on hardware);
* torque off means zero motor torque; the gear friction lives in the MJCF model;
* the force sensor reports 14-bit counts around an offset near 8192 with noise, so it must be tared
  exactly like the DynPick.

* :meth:`SimArmBus.hold_position` runs the servos' own current-based position loop
  (:mod:`crane_hil.sim.servo`, the emulator's) as the plant's torque law, so a held arm holds in
  simulation as on the emulator; the switch is instantaneous here, and there is no Bus Watchdog
  (the simulated host and bus live and die together).

Both read the plant at the clock's current time: ``read_state`` advances the physics to
``clock.now()`` first, so in simulated time the loop's ``sleep_until`` is what lets time pass.
Injected faults (see :class:`SimFaults`) reproduce bus and sensor failures in-process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from crane_hil.clock import Clock
from crane_hil.errors import BusTimeoutError, MotorHardwareError, SensorTimeoutError, TransportError
from crane_hil.profiles.dynpick import DynPickProfile, load_dynpick_profile
from crane_hil.profiles.motors import ArmProfile, load_arm_profile
from crane_hil.sim.interface import Plant
from crane_hil.sim.servo import (
    CURRENT_BASED_POSITION_MODE,
    CURRENT_MODE,
    SERVO_PERIOD_S,
    Drive,
    PositionRegisters,
    PositionServo,
)
from crane_hil.transport.base import (
    N_JOINTS,
    ArmBus,
    ArmState,
    ForceSensor,
    MotorReading,
    MotorStatus,
    PositionHold,
    WrenchSample,
)
from crane_hil.transport.dynpick.protocol import WrenchConverter, record_counts


@dataclass
class SimFaults:
    """Faults the simulated devices inject, each active from its time (s, plant clock) on.

    bus_dead_from: every read/write raises BusTimeoutError (a cut cable, a dead U2D2).
    bus_drop_reads: (t, n): the first n read attempts at or after t get no reply (a read retries
        once within the period, like the Dynamixel driver, so n = 1 is absorbed and n = 2 fails).
    hardware_error: (t, joint index, bits): the joint reports the bits and its torque is cut.
    nan_state_from: reads return NaN positions (a corrupted decoder path).
    sensor_silent_from / sensor_frozen_from: the sensor stops answering / no new record arrives
        (the last one, with its old timestamp, stays the newest).
    sensor_saturate: (t, axis): that axis sits at the top of its range.
    input_voltage: (t, volts): every motor reports that input voltage.
    encoder_offset: (t, joint index, rad): that joint's reading jumps by the offset (a slipped or
        glitching encoder; the plant does not move).
    velocity_spike: (t, joint index, rad/s): that joint reports the velocity from t on.
    stall: (t, seconds): from t on every read takes that long (a stalled host or bus); needs a clock
        with ``advance`` (simulated time).
    freeze: (t, seconds): the first read at or after t takes that long, once (the host froze the
        process, as a VM or SIGSTOP does); needs a clock with ``advance``.
    weak_motors: (t, scale): from t on the motors make ``scale`` x the torque asked (brown-out).
    silent_motor: (t, joint index): from t on that motor's replies are lost while it still hears
        the bus (a damaged reply line): every group read fails, and so does a read of that motor
        alone; its writes still act.
    """

    bus_dead_from: float | None = None
    bus_drop_reads: tuple[float, int] | None = None
    hardware_error: tuple[float, int, int] | None = None
    nan_state_from: float | None = None
    sensor_silent_from: float | None = None
    sensor_frozen_from: float | None = None
    sensor_saturate: tuple[float, int] | None = None
    input_voltage: tuple[float, float] | None = None
    encoder_offset: tuple[float, int, float] | None = None
    velocity_spike: tuple[float, int, float] | None = None
    stall: tuple[float, float] | None = None
    freeze: tuple[float, float] | None = None
    weak_motors: tuple[float, float] | None = None
    silent_motor: tuple[float, int] | None = None
    _dropped: int = field(default=0, repr=False)
    _frozen: bool = field(default=False, repr=False)
    #: whether any fault field is set (kept by ``__setattr__``; not a dataclass field)
    armed = False

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, value)
        if name in _FAULT_FIELDS:
            # the per-tick reads look at this one flag; the fields only when a fault is set
            object.__setattr__(self, "armed", any(getattr(self, f, None) is not None for f in _FAULT_FIELDS))

    def drop_next_reads(self, n: int) -> None:
        """From now on, the next ``n`` read attempts get no reply."""
        self.bus_drop_reads = (-np.inf, int(n))
        self._dropped = 0

    def _drop(self, t: float) -> bool:
        if self.bus_drop_reads is None or t < self.bus_drop_reads[0]:
            return False
        if self._dropped >= self.bus_drop_reads[1]:
            return False
        self._dropped += 1
        return True

    @staticmethod
    def _on(start: float | None, t: float) -> bool:
        return start is not None and t >= start


#: the fault fields of :class:`SimFaults` (``armed`` is True while any of them is set)
_FAULT_FIELDS = frozenset(f.name for f in fields(SimFaults) if not f.name.startswith("_"))


class SimArmBus(ArmBus):
    """The CRANE-X7 bus on a :class:`~crane_hil.sim.interface.Plant`."""

    name = "sim"

    def __init__(
        self,
        plant: Plant,
        clock: Clock,
        profile: str | ArmProfile = "crane_x7",
        true_torque_scale: float | np.ndarray = 1.0,
        input_voltage: float = 12.0,
        temperature: float = 35.0,
        faults: SimFaults | None = None,
    ) -> None:
        self.plant = plant
        self.clock = clock
        self.profile = load_arm_profile(profile) if isinstance(profile, str) else profile
        self._kt_true = self.profile.torque_constants * np.asarray(true_torque_scale, dtype=float)
        self._voltage = float(input_voltage)
        self._temperature = float(temperature)
        self.faults = faults or SimFaults()
        self._opened = False
        self._torque_on = False
        self._goal_counts = np.zeros(N_JOINTS, dtype=np.int64)
        self._hw_error = [0] * N_JOINTS
        self._stale = False
        self._motor_currents = _constant(0.0)  # read-only; kept by _apply, the one place it changes
        self._voltage_reading = _constant(self._voltage)
        self._temperature_reading = _constant(self._temperature)
        self._mode = CURRENT_MODE
        self._servos = [PositionServo(Drive.of(j.motor, j.torque_constant)) for j in self.profile.joints]
        self._direction = self.profile.directions.tolist()
        self._pos_unit = self.profile.position_units.tolist()
        self._zero = self.profile.zero_counts.tolist()
        self._hold_registers: list[PositionRegisters] = []
        self._left_alone: frozenset[int] = frozenset()  # joints a hold left in current control
        # the plant's joints are copied here on each read (then quantised into a new array)
        self._joints = np.empty((2, N_JOINTS))
        self._q_raw, self._dq_raw = self._joints
        self._hw_error_tuple = tuple(self._hw_error)

    # -- lifecycle -------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._opened

    @property
    def torque_enabled(self) -> tuple[bool, ...]:
        """Torque Enable per joint: off for a motor in hardware error (its servo cut it)."""
        if not any(self._hw_error):
            return (self._torque_on,) * N_JOINTS
        return tuple(self._torque_on and not error for error in self._hw_error)

    @property
    def goal_currents(self) -> np.ndarray:
        """The Goal Current registers, A (7,) (what the motors apply once torque is on)."""
        return self.profile.counts_to_current(self._goal_counts)

    @property
    def operating_mode(self) -> int:
        """0 (current) or 5 (current-based position, while held)."""
        return self._mode

    @property
    def motor_currents(self) -> np.ndarray:
        """Current the motors drive now, A (7,): the goal (or, held, the position loop's output)
        while torque is on and no error, else 0."""
        if self.held:
            return self._held_currents()
        return self._motor_currents.copy()

    def _held_currents(self) -> np.ndarray:
        currents = np.array([servo.current_a for servo in self._servos])
        currents.flags.writeable = False
        return currents

    def _currents_now(self) -> np.ndarray:
        if not self._torque_on:
            return np.zeros(N_JOINTS)
        if not any(self._hw_error):
            return self.goal_currents
        return self.goal_currents * (np.asarray(self._hw_error) == 0)

    def _connect(self) -> None:
        """Torque off with goal current 0, unless the arm is held (it stays held)."""
        self.silent_joints = ()
        if not self.held:
            self._goal_counts[:] = 0
            self._torque_on = False
            self._apply()
        self._opened = True

    def _disconnect(self) -> None:
        """Goal current 0 and torque off; a held arm stays held."""
        if not self.held:
            self._goal_counts[:] = 0
            self._torque_on = False
            self._apply()
        self._opened = False
    def hold_position(self, hold: PositionHold) -> None:
        """The servos' position loop holds every joint whose motor reports no hardware error; a
        faulted one stays torque-off (its servo cut it; a reboot brings it back) and is named in
        ``limp_joints``. A joint of ``hold.unconfirmed`` is held like the others (a silent motor
        here still hears the bus); one of ``hold.left_alone`` keeps driving its Goal Current in
        current control."""
        self._require_open()
        if all(self._hw_error):
            raise TransportError("sim bus: cannot hold: every motor reports a hardware error")
        profile = self.profile
        with self.plant.lock:
            self.plant.advance_to(self.clock.now())
            q = self.plant.joint_positions()
        goal = profile.directions * hold.q / profile.position_units + profile.zero_counts
        if hold.torque is not None and hold.p_gain > 0:
            stiffness = np.array([j.motor.position_stiffness(hold.p_gain, j.torque_constant)
                                  for j in profile.joints])
            goal = goal + profile.directions * hold.torque / stiffness / profile.position_units
        present = profile.directions * q / profile.position_units + profile.zero_counts
        limit = np.rint(hold.current_limit / profile.current_units)
        limit = np.minimum(limit, profile.current_limit_counts)
        speed = np.rint(hold.profile_velocity / profile.velocity_units)
        self._hold_registers = [
            PositionRegisters(
                mode=CURRENT_BASED_POSITION_MODE, goal_position=float(goal[i]), p_gain=hold.p_gain,
                i_gain=hold.i_gain, d_gain=hold.d_gain, goal_current=int(limit[i]),
                goal_pwm=885, profile_velocity=int(speed[i]),
            )
            for i in range(N_JOINTS)
        ]
        for servo, counts in zip(self._servos, present, strict=True):
            servo.start(float(counts))
        self._mode = CURRENT_BASED_POSITION_MODE
        self._torque_on = True
        self.held = True
        self.limp_joints = tuple(i for i, error in enumerate(self._hw_error) if error)
        self.silent_joints = tuple(sorted((*hold.unconfirmed, *hold.left_alone)))
        self._left_alone = frozenset(hold.left_alone)
        with self.plant.lock:
            self.plant.set_torque_law(self._servo_torques, SERVO_PERIOD_S)

    def start_current_control(self, current: np.ndarray) -> None:
        self._require_open()
        if self.held:
            with self.plant.lock:
                self.plant.set_torque_law(None)
            self.held = False
            self._left_alone = frozenset()
            self.silent_joints = ()
            self._mode = CURRENT_MODE
            self._torque_on = False
        self.write_currents(current)
        self.enable_torque()

    def status(self) -> list[MotorStatus]:
        self._require_open()
        with self.plant.lock:
            self.plant.advance_to(self.clock.now())
            q = self.plant.joint_positions()
        return [
            MotorStatus(joint=j.name, dxl_id=j.dxl_id,
                        operating_mode=CURRENT_MODE if i in self._left_alone else self._mode,
                        torque_enabled=self._torque_on and not self._hw_error[i], q=float(q[i]),
                        watchdog=0,
                        hardware_error=self._hw_error[i])
            for i, j in enumerate(self.profile.joints) if i not in self.silent_joints
        ]

    def _servo_torques(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The plant's torque law while held: each joint's position loop, N*m (7,)."""
        offset = [0.0] * N_JOINTS
        glitch = self.faults.encoder_offset  # the servo reads its own (glitched) encoder too
        if glitch is not None and self.clock.now() >= glitch[0]:
            offset[glitch[1]] = glitch[2]
        tau = [0.0] * N_JOINTS
        for i, (servo, regs, qi, dqi) in enumerate(zip(self._servos, self._hold_registers,
                                                       q.tolist(), dq.tolist(), strict=True)):
            if i in self._left_alone:  # still in current control, on its last Goal Current
                if self._torque_on and not self._hw_error[i]:
                    tau[i] = float(self.goal_currents[i] * self._kt_true[i])
            elif self._torque_on and not self._hw_error[i]:
                d = self._direction[i]
                counts = d * (qi + offset[i]) / self._pos_unit[i] + self._zero[i]
                tau[i] = d * servo.torque(regs, counts, d * dqi)
        return np.array(tau)


    def enable_torque(self) -> None:
        """Torque on; a motor in hardware error refuses it (its servo keeps it off until a
        reboot) and MotorHardwareError names it, while the healthy ones are on, as on the
        Dynamixel bus: a stop must then hold them."""
        self._require_open()
        self._torque_on = True
        self._apply()
        faulted = [f"{j.name} (ID {j.dxl_id}): 0x{e:02X}"
                   for j, e in zip(self.profile.joints, self._hw_error, strict=True) if e]
        if faulted:
            raise MotorHardwareError(f"sim bus: torque cannot come on: hardware error on "
                                     f"{', '.join(faulted)} (reboot it first)")

    def disable_torque(self) -> None:
        self._require_open()
        if self.held:
            with self.plant.lock:
                self.plant.set_torque_law(None)
            self.held = False
            self._left_alone = frozenset()
        self._torque_on = False
        self._apply()

    # -- per tick --------------------------------------------------------------------------------
    def read_state(self) -> ArmState:
        if not self._opened:
            self._require_open()
        t = self.clock.now()
        faults = self.faults
        if faults.armed:
            t = self._faults_before_read(t)
        plant = self.plant
        with plant.lock:
            plant.advance_to(t)
            plant.read_joints(self._q_raw, self._dq_raw)
        if faults.armed:
            self._faults_on_joints(t)
        # a new read-only (2, 7) array each read: the state's q and dq are its rows
        joints = self.profile.quantise_joints(self._joints)
        joints.setflags(False)  # write=False, without the keyword's parsing
        self._stale = False
        # the backend is the boundary: its arrays are fresh float64 (7,) (currents and readings
        # read-only and replaced, never written), so the state takes them without a copy
        currents = self._held_currents() if self.held else self._motor_currents
        if faults.armed:
            q, voltage = joints[0], self._voltage_reading
            if faults.nan_state_from is not None and t >= faults.nan_state_from:
                q = np.full(N_JOINTS, np.nan)
            if faults.input_voltage is not None and t >= faults.input_voltage[0]:
                voltage = _constant(faults.input_voltage[1])
            return ArmState.trusted(float(t), q, joints[1], currents, self._hw_error_tuple, voltage,
                                    self._temperature_reading)
        # every array here is read-only: the joints' rows, the currents (_apply), the readings
        return ArmState.read_only(float(t), joints[0], joints[1], currents, self._hw_error_tuple,
                                  self._voltage_reading, self._temperature_reading)

    def _faults_before_read(self, t: float) -> float:
        """The injected faults that act before the reply: no reply (raises), or a read that
        takes clock time (returns the time after it)."""
        faults = self.faults
        if faults.bus_dead_from is not None and t >= faults.bus_dead_from:
            self._stale = True
            raise BusTimeoutError("sim bus: no status packet (injected: bus dead)")
        if faults.silent_motor is not None and t >= faults.silent_motor[0]:
            self._stale = True
            raise BusTimeoutError(f"sim bus: no status packet from J{faults.silent_motor[1] + 1} "
                                  "(injected: silent motor)")
        # the retry within the period is lost too
        if faults.bus_drop_reads is not None and faults._drop(t) and faults._drop(t):
            self._stale = True
            raise BusTimeoutError(
                "sim bus: no status packet, also on the retry (injected: dropped replies)"
            )
        if faults.stall is not None and t >= faults.stall[0] and hasattr(self.clock, "advance"):
            self.clock.advance(faults.stall[1])
            t = self.clock.now()
        if (faults.freeze is not None and not faults._frozen and t >= faults.freeze[0]
                and hasattr(self.clock, "advance")):
            faults._frozen = True
            self.clock.advance(faults.freeze[1])
            t = self.clock.now()
        return t

    def _faults_on_joints(self, t: float) -> None:
        """The injected faults on the raw joint readings and the motors' error bits."""
        faults = self.faults
        if faults.encoder_offset is not None and t >= faults.encoder_offset[0]:
            self._q_raw[faults.encoder_offset[1]] += faults.encoder_offset[2]
        if faults.velocity_spike is not None and t >= faults.velocity_spike[0]:
            self._dq_raw[faults.velocity_spike[1]] = faults.velocity_spike[2]
        if faults.hardware_error is not None and t >= faults.hardware_error[0]:
            _, joint, bits = faults.hardware_error
            if not self._hw_error[joint]:
                self._hw_error[joint] = int(bits)
                self._hw_error_tuple = tuple(self._hw_error)
                self._apply()  # a shutdown error cuts that motor's torque

    def read_motor(self, joint: int) -> MotorReading:
        """Joint ``joint`` alone, as :meth:`read_state` reads it (quantised, with the injected
        faults on the readings); a silent motor (``silent_motor``), a dead bus or a dropped reply
        (each attempt takes one of ``bus_drop_reads``) raises BusTimeoutError."""
        self._require_open()
        t = self.clock.now()
        faults = self.faults
        silent = faults.silent_motor
        if faults.bus_dead_from is not None and t >= faults.bus_dead_from:
            raise BusTimeoutError("sim bus: no status packet (injected: bus dead)")
        if silent is not None and t >= silent[0] and silent[1] == joint:
            raise BusTimeoutError(f"sim bus: no status packet from J{joint + 1} (injected: silent "
                                  "motor)")
        if faults.bus_drop_reads is not None and faults._drop(t):  # one attempt, one lost reply
            raise BusTimeoutError("sim bus: no status packet (injected: dropped replies)")
        with self.plant.lock:
            self.plant.advance_to(t)
            self.plant.read_joints(self._q_raw, self._dq_raw)
        if faults.armed:
            self._faults_on_joints(t)
        q, dq = self.profile.quantise_joints(self._joints)
        currents = self._held_currents() if self.held else self._motor_currents
        return MotorReading(q=float(q[joint]), dq=float(dq[joint]), current=float(currents[joint]),
                            hardware_error=self._hw_error[joint])

    def write_currents(self, current: np.ndarray) -> None:
        if not self._opened:
            self._require_open()
        if self.held:
            raise TransportError("sim bus: the arm is held in position mode; "
                                 "start_current_control() first")
        if self._stale:
            self._require_fresh_state()
        faults = self.faults
        if faults.armed:
            dead = faults.bus_dead_from
            if dead is not None and self.clock.now() >= dead:
                raise BusTimeoutError("sim bus: write failed (injected: bus dead)")
        current = np.asarray(current, dtype=float)
        # the sum is finite when every entry is (NaN and inf carry through); the entry-wise
        # check only when it is not (a sum can also overflow)
        if current.shape != (N_JOINTS,) or (
            not math.isfinite(sum(current.tolist())) and not np.isfinite(current).all()
        ):
            raise ValueError(f"goal currents must be 7 finite values in A, got {current.tolist()}")
        self._goal_counts, goal = self.profile.quantise_current(current)
        # with torque on and no motor in error, the motors drive the goal (else _currents_now)
        self._apply(goal if self._torque_on and not any(self._hw_error) else None)

    # -- internals -------------------------------------------------------------------------------
    def _apply(self, currents: np.ndarray | None = None) -> None:
        """Motor torque = goal current (quantised, clamped) x true torque constant, if torque on
        (held, the position loop sets the torques instead). ``currents``: what the motors drive
        now, if the caller has it (a fresh array, A (7,)), else from the registers."""
        if self.held:
            return
        if currents is None:
            currents = self._currents_now()
        currents.setflags(False)  # write=False, without the keyword's parsing
        self._motor_currents = currents
        torque = currents * self._kt_true
        faults = self.faults
        if faults.armed:
            weak = faults.weak_motors
            if weak is not None and self.clock.now() >= weak[0]:
                torque *= weak[1]
        with self.plant.lock:
            # finite float64 (7,): counts (clamped) x units x the true torque constants
            self.plant.apply_checked_torques(torque)


def _constant(value: float) -> np.ndarray:
    """A read-only reading of ``value`` on every joint (shared by the states that report it)."""
    reading = np.full(N_JOINTS, float(value))
    reading.flags.writeable = False
    return reading


class NoiseBlocks:
    """What ``rng.normal(0.0, sigma, width)`` gives record after record, drawn ``block`` records
    ahead: the same numbers in the same order, one draw per block instead of one per record.

    numpy's Generator draws normal(loc, scale) as loc + scale * its standard normal, value by
    value and independent of how many are drawn at once, so a block of standard normals scaled by
    sigma (+ 0.0, the loc) is the stream of per-record draws; a changed sigma rescales what is
    left of the block.
    """

    def __init__(self, rng: np.random.Generator, width: int = 6, block: int = 512) -> None:
        self._rng = rng
        self._width = int(width)
        self._size = self._width * int(block)
        self._standard = np.empty(0)
        self._values: list[float] = []
        self._sigma: float | None = None
        self._next = 0

    def take(self, sigma: float) -> list[float]:
        """The next record's ``width`` draws of N(0, sigma^2), as Python floats."""
        i = self._next
        if i >= len(self._standard):
            self._standard = self._rng.standard_normal(self._size)
            self._sigma = None
            i = 0
        if sigma != self._sigma:
            self._values = (self._standard * sigma + 0.0).tolist()
            self._sigma = sigma
        self._next = i + self._width
        return self._values[i : i + self._width]


class SimForceSensor(ForceSensor):
    """A DynPick-like sensor under the dummy: counts with offset, noise and 14-bit quantisation."""

    name = "sim"

    def __init__(
        self,
        plant: Plant,
        clock: Clock,
        profile: str | DynPickProfile = "dynpick_wef6a200",
        noise_counts: float = 1.0,
        seed: int | None = 0,
        offset_counts: np.ndarray | None = None,
        mounting_rotation: np.ndarray | None = None,
        faults: SimFaults | None = None,
        timeout: float = 0.004,
    ) -> None:
        self.plant = plant
        self.clock = clock
        self.profile = load_dynpick_profile(profile) if isinstance(profile, str) else profile
        self.noise_counts = float(noise_counts)
        self._rng = np.random.default_rng(seed)
        if offset_counts is None:
            # a real WEF-6A200 rests anywhere in 8192 +- 655 counts (facts: dynpick section 1.4)
            offset_counts = self.profile.zero_count + self._rng.integers(-400, 400, size=6)
        self._offset = np.asarray(offset_counts, dtype=float)
        self._noise = NoiseBlocks(self._rng)
        self._offset_list = self._offset.tolist()
        self._gains_list = self.profile.sensitivity.tolist()
        self._max_count = self.profile.max_count
        # tare, saturation flags and mounting: the same code the DynPick drivers use
        self._converter = WrenchConverter(self.profile, rotation=mounting_rotation)
        self.faults = faults or SimFaults()
        self.timeout = float(timeout)
        self._opened = False
        self._last: WrenchSample | None = None

    @property
    def is_open(self) -> bool:
        return self._opened

    def _connect(self) -> None:
        self._opened = True

    def _disconnect(self) -> None:
        self._opened = False

    def raw_counts(self) -> np.ndarray:
        """One raw record's counts (6,) as the sensor would send them now."""
        return np.array(self._record(self.clock.now()), dtype=np.int64)

    def _record(self, t: float) -> tuple[int, ...]:
        """One raw record's six counts (Python ints) as the sensor would send them at ``t``
        (the clock's now)."""
        plant = self.plant
        with plant.lock:
            plant.advance_to(t)
            wrench = plant.sensor_wrench_values()
        noise_counts = self.noise_counts
        noise = self._noise.take(noise_counts) if noise_counts > 0.0 else None
        # wrench_to_record's counts, from the lists this sensor keeps
        counts = record_counts(wrench, self._offset_list, self._gains_list, noise, self._max_count)
        if not self.faults.armed:
            return counts
        saturate = self.faults.sensor_saturate
        if saturate is not None and t >= saturate[0]:
            pinned = list(counts)
            pinned[saturate[1]] = self.profile.max_count
            counts = tuple(pinned)
        return counts

    def _tare(self, samples: int) -> None:
        self._converter.set_zero(np.mean([self.raw_counts() for _ in range(samples)], axis=0))

    def read(self) -> WrenchSample:
        if not self._opened:
            self._require_open()
        t = self.clock.now()
        faults = self.faults
        if faults.armed:
            if faults.sensor_silent_from is not None and t >= faults.sensor_silent_from:
                raise SensorTimeoutError(
                    f"sim force sensor: no record within {self.timeout * 1e3:.1f} ms (injected: silent)"
                )
            frozen = faults.sensor_frozen_from
            if frozen is not None and t >= frozen and self._last is not None:
                # the newest record stays the old one: its timestamp stops advancing
                return self._last
        sample = self._converter.sample_record(t, self._record(t))
        self._last = sample
        return sample

"""Dynamixel motor and arm profiles: register tables, units, limits and torque constants as data.

The TOML files live in ``firmware_profiles/`` (one per motor model, one per arm). This module turns
them into frozen objects and is the one place where raw counts become SI units:

* ``MotorProfile``: one motor model (control table, unit per LSB, current limit, torque constant);
* ``ArmProfile``: the seven joints J1..J7, their Dynamixel IDs, zero counts, directions and torque
  constants, plus the bus defaults; its ``counts_to_*`` / ``*_to_counts`` methods are used by the
  driver, the emulator and the simulated bus alike, and ``torque_to_current`` is the only place
  where a torque becomes a current.

Sign convention: SI quantities (q, dq, current, torque) are in the joint's URDF sense; ``direction``
(+1/-1) is applied only when converting to or from counts.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crane_hil.errors import ProfileError
from crane_hil.profiles._toml import load_toml, profile_path, reject_unknown, take
from crane_hil.profiles.registers import ArmRegisters, Register, RegisterTable
from crane_hil.vectors import clip

#: registers the driver and the emulator rely on; a motor profile without one of them is refused
REQUIRED_REGISTERS = (
    "model_number", "firmware_version", "id", "baud_rate", "return_delay_time", "drive_mode",
    "operating_mode", "current_limit", "torque_enable", "status_return_level",
    "hardware_error_status", "bus_watchdog", "goal_current", "realtime_tick", "present_current",
    "present_velocity", "present_position", "present_input_voltage", "present_temperature",
)

#: the X-series EEPROM area ends below Torque Enable (64)
_EEPROM_END = 64


@dataclass(frozen=True, eq=False)
class MotorProfile:
    """One Dynamixel model (file ``firmware_profiles/<key>.toml``).

    current_unit_a: A per LSB of Goal/Present Current; velocity_unit_rad_s: rad/s per LSB;
    position_unit_rad: rad per count (2*pi/4096); current_limit_counts / current_limit_a: factory
    Current Limit (38); torque_constant: N*m/A at the output shaft; torque_constant_spread: other
    published values {label: N*m/A}; defaults: factory register values by name (raw counts);
    stall_torque_nm / no_load_speed_rad_s: the motor at 12 V (NaN where the file gives none), for
    the emulated position modes (:meth:`crane_hil.sim.servo.Drive.of`).
    """

    key: str
    name: str
    model_number: int
    registers: RegisterTable
    current_unit_a: float
    velocity_unit_rad_s: float
    position_unit_rad: float
    input_voltage_unit_v: float
    temperature_unit_c: float
    current_limit_counts: int
    torque_constant: float
    torque_constant_spread: Mapping[str, float]
    defaults: Mapping[str, int]
    source: str = ""
    stall_torque_nm: float = math.nan
    no_load_speed_rad_s: float = math.nan

    @property
    def current_limit_a(self) -> float:
        return self.current_limit_counts * self.current_unit_a

    def position_stiffness(self, p_gain: int, torque_constant: float | None = None) -> float:
        """N*m/rad of the proportional loop in current-based position control (mode 5): KPP =
        P/128 Goal Current LSB per pulse of error (e-Manual gain units; the output read in
        current LSB is UNVERIFIED), times Kt."""
        kt = self.torque_constant if torque_constant is None else torque_constant
        return p_gain / 128.0 * self.current_unit_a * kt / self.position_unit_rad



@dataclass(frozen=True)
class JointProfile:
    """One arm joint: name ("J1"), Dynamixel ID, motor model, raw count at q = 0, direction (+1/-1:
    sign between counts and the URDF angle), torque constant (N*m/A, per-joint override or the
    motor's)."""

    name: str
    dxl_id: int
    motor: MotorProfile = field(compare=False)
    zero_count: int
    direction: int
    torque_constant: float
    urdf_joint: str = ""


def _readonly(values) -> np.ndarray:
    out = np.array(values, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ArmProfile:
    """The arm: joints J1..J7 in order, with the bus defaults.

    All array arguments and results are (7,) in joint order. Counts are ints (numpy int64 arrays).
    """

    name: str
    joints: tuple[JointProfile, ...]
    baud: int
    watchdog_ms: int
    return_delay_time: int
    source: str = ""

    def __post_init__(self) -> None:
        j = self.joints
        sets = {
            "ids": tuple(x.dxl_id for x in j),
            "torque_constants": _readonly([x.torque_constant for x in j]),
            "current_limits": _readonly([x.motor.current_limit_a for x in j]),
            "current_limit_counts": np.array([x.motor.current_limit_counts for x in j],
                                             dtype=np.int64),
            "directions": _readonly([x.direction for x in j]),
            "zero_counts": _readonly([x.zero_count for x in j]),
            "position_units": _readonly([x.motor.position_unit_rad for x in j]),
            "velocity_units": _readonly([x.motor.velocity_unit_rad_s for x in j]),
            "current_units": _readonly([x.motor.current_unit_a for x in j]),
            "input_voltage_units": _readonly([x.motor.input_voltage_unit_v for x in j]),
            "temperature_units": _readonly([x.motor.temperature_unit_c for x in j]),
            "registers": ArmRegisters.resolve([x.motor.registers for x in j]),
        }
        sets["_negative_current_limits"] = _readonly(-sets["current_limits"])
        sets["current_limit_counts"].setflags(write=False)
        # direction x unit: with direction +-1, d * x / u == x / (d u) and d * x * u == x * (d u)
        # bit for bit (IEEE rounding is symmetric in sign), so one operation does the work of two
        directions = sets["directions"]
        sets["_signed_current_units"] = _readonly(directions * sets["current_units"])
        sets["_count_limits"] = _readonly(sets["current_limit_counts"])
        sets["_negative_count_limits"] = _readonly(-sets["current_limit_counts"])
        # quantise_joints on a (2, 7) [q; dq]: rows of d u, of the zero count and of its negative
        # (0.0 on the velocity row: x - 0.0 is x exactly, signed zeros included)
        signed = np.array([directions * sets["position_units"], directions * sets["velocity_units"]])
        zero = np.array([sets["zero_counts"], np.zeros(len(j))])
        sets["_joint_signed_units"] = _readonly(signed)
        sets["_joint_zero"] = _readonly(zero)
        sets["_joint_negative_zero"] = _readonly(np.array([-sets["zero_counts"], np.zeros(len(j))]))
        for key, value in sets.items():
            object.__setattr__(self, key, value)

    # declared for type checkers; set in __post_init__. Per joint, (7,): direction (+1/-1), raw
    # count at q = 0, rad per position count, rad/s per velocity count, A per current count, V per
    # input-voltage count, degC per temperature count
    ids: tuple[int, ...] = field(init=False)
    torque_constants: np.ndarray = field(init=False)
    current_limits: np.ndarray = field(init=False)
    current_limit_counts: np.ndarray = field(init=False)
    directions: np.ndarray = field(init=False, repr=False)
    zero_counts: np.ndarray = field(init=False, repr=False)
    position_units: np.ndarray = field(init=False, repr=False)
    velocity_units: np.ndarray = field(init=False, repr=False)
    current_units: np.ndarray = field(init=False, repr=False)
    input_voltage_units: np.ndarray = field(init=False, repr=False)
    temperature_units: np.ndarray = field(init=False, repr=False)
    #: the registers the driver uses, the same on every joint's motor
    registers: ArmRegisters = field(init=False, repr=False)
    _negative_current_limits: np.ndarray = field(init=False, repr=False)
    _signed_current_units: np.ndarray = field(init=False, repr=False)
    _count_limits: np.ndarray = field(init=False, repr=False)
    _negative_count_limits: np.ndarray = field(init=False, repr=False)
    _joint_signed_units: np.ndarray = field(init=False, repr=False)
    _joint_zero: np.ndarray = field(init=False, repr=False)
    _joint_negative_zero: np.ndarray = field(init=False, repr=False)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def watchdog_counts(self) -> int:
        """Bus Watchdog register value for ``watchdog_ms`` (20 ms per LSB)."""
        return watchdog_counts(self.watchdog_ms)

    def joint_by_id(self, dxl_id: int) -> JointProfile:
        for joint in self.joints:
            if joint.dxl_id == dxl_id:
                return joint
        raise ProfileError(f"{self.name} has no joint with Dynamixel ID {dxl_id}; IDs: {self.ids}")

    # -- torque <-> current: the one place ---------------------------------------------------
    def torque_to_current(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """Joint torque (N*m, (7,)) -> goal current (A, (7,)) = tau / Kt, clamped at each motor's
        Current Limit; returns (amps, saturated), saturated[i] True where joint i was clamped."""
        amps = np.divide(tau, self.torque_constants)
        limits = self.current_limits
        saturated = np.abs(amps) > limits
        # np.clip's ufunc without its wrapper's cost; in place on the new array
        return clip(amps, self._negative_current_limits, limits, out=amps), saturated

    def current_to_torque(self, amps) -> np.ndarray:
        """Current (A, (7,)) -> joint torque (N*m, (7,)) = Kt * I."""
        return np.asarray(amps, dtype=float) * self.torque_constants

    # -- counts <-> SI ----------------------------------------------------------------------
    def counts_to_q(self, pos_counts) -> np.ndarray:
        """Present Position counts -> q, rad."""
        c = np.asarray(pos_counts, dtype=float)
        return self.directions * (c - self.zero_counts) * self.position_units

    def q_to_counts(self, q) -> np.ndarray:
        """q, rad -> position counts (rounded to the nearest count)."""
        c = self.directions * np.asarray(q, dtype=float) / self.position_units + self.zero_counts
        return np.rint(c).astype(np.int64)

    def quantise_q(self, q: np.ndarray) -> np.ndarray:
        """q (rad, float array) as the encoder reports it: counts_to_q(q_to_counts(q)), the same
        operations without the integer round trip (exact: the counts are whole floats)."""
        counts = np.rint(self.directions * q / self.position_units + self.zero_counts)
        return self.directions * (counts - self.zero_counts) * self.position_units

    def quantise_dq(self, dq: np.ndarray) -> np.ndarray:
        """dq (rad/s, float array) as reported: counts_to_dq(dq_to_counts(dq)), exactly."""
        return self.directions * np.rint(self.directions * dq / self.velocity_units) * self.velocity_units

    def quantise_joints(self, joints: np.ndarray) -> np.ndarray:
        """[q; dq] (2, 7) float64 as the encoders report them: a new (2, 7) array whose rows are
        ``quantise_q(joints[0])`` and ``quantise_dq(joints[1])`` bit for bit, in five in-place
        operations instead of eleven (see the signed units in ``__post_init__``)."""
        signed = self._joint_signed_units
        out = np.divide(joints, signed)
        np.subtract(out, self._joint_negative_zero, out=out)  # + zero count on the q row
        np.rint(out, out=out)
        np.subtract(out, self._joint_zero, out=out)
        return np.multiply(out, signed, out=out)

    def counts_to_dq(self, vel_counts) -> np.ndarray:
        """Present Velocity counts (0.229 rpm) -> dq, rad/s."""
        return self.directions * np.asarray(vel_counts, dtype=float) * self.velocity_units

    def dq_to_counts(self, dq) -> np.ndarray:
        """dq, rad/s -> velocity counts (rounded)."""
        c = self.directions * np.asarray(dq, dtype=float) / self.velocity_units
        return np.rint(c).astype(np.int64)

    def counts_to_current(self, counts) -> np.ndarray:
        """Goal/Present Current counts (2.69 mA) -> A, in the joint's sense."""
        return np.asarray(counts, dtype=float) * self._signed_current_units

    def current_to_counts(self, amps) -> np.ndarray:
        """A -> Goal Current counts (rounded, clamped at +-Current Limit counts)."""
        return self._rounded_current_counts(amps).astype(np.int64)

    def quantise_current(self, amps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(current_to_counts(amps), counts_to_current of those counts): the Goal Current counts
        (int64 (7,)) and the current they stand for, A (a new float64 (7,)), from one rounding."""
        counts = self._rounded_current_counts(amps).astype(np.int64)
        return counts, np.multiply(counts, self._signed_current_units)

    def _rounded_current_counts(self, amps) -> np.ndarray:
        """A -> Goal Current counts as whole float64 values (a new array)."""
        c = np.divide(amps, self._signed_current_units)
        np.rint(c, out=c)
        return clip(c, self._negative_count_limits, self._count_limits, out=c)


def watchdog_counts(ms: float) -> int:
    """Bus Watchdog value for a timeout in ms (20 ms per LSB, 1..127; 0 = off), rounded up."""
    if ms <= 0:
        return 0
    counts = math.ceil(ms / 20.0 - 1e-9)
    if counts > 127:
        raise ProfileError(f"watchdog {ms} ms is above the maximum 2540 ms (127 x 20 ms)")
    return counts


# -- loading --------------------------------------------------------------------------------------

_REGISTER_KEYS = {"name", "address", "size", "signed", "access", "memory", "unit", "scale", "range",
                  "note", "source"}


def _parse_register(entry: dict[str, Any], where: str) -> Register:
    reject_unknown(entry, _REGISTER_KEYS, where)
    name = take(entry, "name", str, where)
    where = f"{where} {name!r}"
    address = take(entry, "address", int, where)
    size = take(entry, "size", int, where)
    if size not in (1, 2, 4):
        raise ProfileError(f"{where}: size {size} must be 1, 2 or 4")
    access = take(entry, "access", str, where)
    if access not in ("R", "RW"):
        raise ProfileError(f"{where}: access {access!r} must be 'R' or 'RW'")
    memory = take(entry, "memory", str, where)
    if memory not in ("EEPROM", "RAM"):
        raise ProfileError(f"{where}: memory {memory!r} must be 'EEPROM' or 'RAM'")
    if (memory == "EEPROM") != (address < _EEPROM_END):
        raise ProfileError(f"{where}: address {address} is not in the {memory} area (EEPROM < 64)")
    rng = take(entry, "range", list, where, default=None)
    lo = hi = None
    if rng is not None:
        if len(rng) != 2 or not all(isinstance(v, int) for v in rng) or rng[0] > rng[1]:
            raise ProfileError(f"{where}: range {rng!r} must be [min, max] integers")
        lo, hi = rng
    return Register(
        name=name, address=address, size=size, signed=take(entry, "signed", bool, where),
        access=access, eeprom=memory == "EEPROM", unit=take(entry, "unit", str, where, default=""),
        scale=take(entry, "scale", float, where, default=math.nan), minimum=lo, maximum=hi,
        note=take(entry, "note", str, where, default=""),
    )


@functools.cache
def load_motor_profile(key: str) -> MotorProfile:
    """Load ``firmware_profiles/<key>.toml`` (e.g. "xm430_w350"); ProfileError lists known files."""
    path = profile_path(key, "motor")
    data = load_toml(path)
    where = str(path)
    reject_unknown(data, {"motor", "units", "current_limit", "torque_constant", "drive",
                          "defaults", "register"}, where)
    drive = take(data, "drive", dict, where, default={})
    reject_unknown(drive, {"stall_torque_nm", "no_load_speed_rpm", "source"}, f"{where}: [drive]")
    motor = take(data, "motor", dict, where)
    units = take(data, "units", dict, where)
    limit = take(data, "current_limit", dict, where)
    kt = take(data, "torque_constant", dict, where)
    registers: dict[str, Register] = {}
    for i, entry in enumerate(take(data, "register", list, where)):
        reg = _parse_register(entry, f"{where}: register[{i}]")
        if reg.name in registers:
            raise ProfileError(f"{where}: register {reg.name!r} defined twice")
        registers[reg.name] = reg
    ordered = sorted(registers.values(), key=lambda r: r.address)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if b.address < a.end:
            raise ProfileError(f"{where}: registers {a.name!r} and {b.name!r} overlap")
    missing = [n for n in REQUIRED_REGISTERS if n not in registers]
    if missing:
        defined = ", ".join(sorted(registers))
        raise ProfileError(f"{where}: missing register(s) {', '.join(missing)}; defined: {defined}")
    defaults = dict(take(data, "defaults", dict, where, default={}))
    for name, value in defaults.items():
        if name not in registers or not isinstance(value, int):
            raise ProfileError(f"{where}: [defaults] {name!r} must name a register and be an "
                               f"integer; registers: {', '.join(sorted(registers))}")
    counts_per_rev = take(units, "position_counts_per_rev", int, f"{where}: [units]")
    spread_table = take(kt, "spread", dict, f"{where}: [torque_constant]", default={})
    spread = {k: take(v, "value", float, f"{where}: [torque_constant.spread.{k}]")
              for k, v in spread_table.items()}
    profile = MotorProfile(
        key=key,
        name=take(motor, "name", str, f"{where}: [motor]"),
        model_number=take(motor, "model_number", int, f"{where}: [motor]"),
        registers=RegisterTable(key, registers),
        current_unit_a=take(units, "current_a", float, f"{where}: [units]"),
        velocity_unit_rad_s=take(units, "velocity_rad_s", float, f"{where}: [units]"),
        position_unit_rad=2.0 * math.pi / counts_per_rev,
        input_voltage_unit_v=take(units, "input_voltage_v", float, f"{where}: [units]"),
        temperature_unit_c=take(units, "temperature_c", float, f"{where}: [units]"),
        current_limit_counts=take(limit, "counts", int, f"{where}: [current_limit]"),
        torque_constant=take(kt, "value", float, f"{where}: [torque_constant]"),
        torque_constant_spread=spread,
        defaults=defaults,
        source=take(motor, "source", str, f"{where}: [motor]", default=""),
        stall_torque_nm=take(drive, "stall_torque_nm", float, f"{where}: [drive]",
                             default=math.nan),
        no_load_speed_rad_s=take(drive, "no_load_speed_rpm", float, f"{where}: [drive]",
                                 default=math.nan) * 2.0 * math.pi / 60.0,
    )
    reg = registers["current_limit"]
    if reg.maximum is not None and not 0 < profile.current_limit_counts <= reg.maximum:
        raise ProfileError(f"{where}: current limit {profile.current_limit_counts} outside "
                           f"1..{reg.maximum}")
    if profile.torque_constant <= 0:
        raise ProfileError(f"{where}: torque constant must be > 0 N*m/A")
    return profile


_JOINT_KEYS = {"name", "urdf_joint", "dxl_id", "motor", "zero_count", "direction",
               "torque_constant"}


@functools.cache
def load_arm_profile(key: str = "crane_x7") -> ArmProfile:
    """Load ``firmware_profiles/<key>.toml`` (an arm: [arm], [bus], [[joint]] x 7)."""
    path = profile_path(key, "arm")
    data = load_toml(path)
    where = str(path)
    reject_unknown(data, {"arm", "bus", "joint"}, where)
    arm = take(data, "arm", dict, where)
    bus = take(data, "bus", dict, where)
    reject_unknown(bus, {"baud", "watchdog_ms", "return_delay_time", "source"}, f"{where}: [bus]")
    joints = []
    for i, entry in enumerate(take(data, "joint", list, where)):
        w = f"{where}: joint[{i}]"
        reject_unknown(entry, _JOINT_KEYS, w)
        motor_key = take(entry, "motor", str, w)
        try:
            motor = load_motor_profile(motor_key)
        except ProfileError as exc:
            raise ProfileError(f"{w}: {exc}") from None
        direction = take(entry, "direction", int, w)
        if direction not in (1, -1):
            raise ProfileError(f"{w}: direction {direction} must be 1 or -1")
        dxl_id = take(entry, "dxl_id", int, w)
        if not 0 <= dxl_id <= 252:
            raise ProfileError(f"{w}: dxl_id {dxl_id} must be 0..252")
        kt = take(entry, "torque_constant", float, w, default=motor.torque_constant)
        if kt <= 0:
            raise ProfileError(f"{w}: torque_constant must be > 0 N*m/A")
        joints.append(JointProfile(
            name=take(entry, "name", str, w), dxl_id=dxl_id, motor=motor,
            zero_count=take(entry, "zero_count", int, w), direction=direction, torque_constant=kt,
            urdf_joint=take(entry, "urdf_joint", str, w, default=""),
        ))
    ids = [j.dxl_id for j in joints]
    if len(set(ids)) != len(ids):
        raise ProfileError(f"{where}: duplicate Dynamixel IDs in {ids}")
    if len(joints) != 7:
        raise ProfileError(f"{where}: an arm profile needs 7 joints, found {len(joints)}")
    baud = take(bus, "baud", int, f"{where}: [bus]")
    watchdog_ms = take(bus, "watchdog_ms", int, f"{where}: [bus]")
    watchdog_counts(watchdog_ms)
    rdt = take(bus, "return_delay_time", int, f"{where}: [bus]")
    if not 0 <= rdt <= 254:
        raise ProfileError(f"{where}: [bus] return_delay_time {rdt} must be 0..254")
    return ArmProfile(
        name=take(arm, "name", str, f"{where}: [arm]"), joints=tuple(joints), baud=baud,
        watchdog_ms=watchdog_ms, return_delay_time=rdt,
        source=take(arm, "source", str, f"{where}: [arm]", default=""),
    )


def motor_by_model_number(model_number: int) -> MotorProfile | None:
    """The motor profile with this model number among the files in ``firmware_profiles/``."""
    from crane_hil.resources import data_dir

    for path in sorted(data_dir("firmware_profiles").glob("*.toml")):
        data = load_toml(path)
        if data.get("motor", {}).get("model_number") == model_number:
            return load_motor_profile(path.stem)
    return None

"""Register model of one emulated Dynamixel X-series motor (XM430-W350 / XM540-W270).

The control table comes from the motor profile (``firmware_profiles/<model>.toml``); the semantics
follow facts/dynamixel-x-series.md sec. 0, 1, 2.8-2.10 and 6. Choices where the e-Manual is silent
(all marked UNVERIFIED in the facts) are:

* out-of-range Goal Current: the value is **clamped** to +-Current Limit and a unicast write answers
  **Data Limit Error (0x06)**; other out-of-range writes are refused with Data Range Error (0x04)
  and leave the register unchanged;
* every write of Operating Mode (even of the same value) resets what the e-Manual says a mode change
  resets: Profile Velocity and Acceleration to 0, Goal PWM and Goal Current to PWM Limit and Current
  Limit, the position, velocity and feed-forward gains to the profile's factory defaults (the
  e-Manual gives per-mode defaults without listing them: the same defaults for every mode);
* a Bus Watchdog trip "stops" the motor, which depends on the mode (rt-net, crane_x7_ros #11): in
  current mode Goal Current becomes 0 with Torque Enable left on (the arm goes limp); in a position
  mode (3, 4, 5) the profile stops: Goal Position becomes the position trajectory's present point,
  so the servo brakes and holds there (a servo at rest at its goal keeps holding it).
  Any instruction packet on the bus (to any ID, broadcast included) counts as communication;
* position modes 3 and 5 run the servo's own PID (:mod:`crane_hil.sim.servo`), started from the
  present position whenever torque comes on; velocity (1) and PWM (16) modes are not modelled and
  give no torque;
* torque cannot be switched on while a hardware error is latched: the write answers Result Fail;
* reads may span gaps between registers (gaps read as 0); a read or write past the end of the
  table is an Access Error; a write must cover whole registers (else Data Length Error) and may
  only touch writable ones (else Access Error);
* Present Current equals the effective goal current (clamped goal while torque is on and the
  watchdog has not tripped, else 0) in current mode, and the position loop's output current in the
  position modes: the current loop is taken as ideal.
"""

from __future__ import annotations

import struct

from crane_hil.emulator import protocol2 as p2
from crane_hil.profiles.motors import MotorProfile
from crane_hil.profiles.registers import Register
from crane_hil.sim.servo import (
    CURRENT_MODE,
    POSITION_MODES,
    Drive,
    PositionRegisters,
    PositionServo,
)

TABLE_SIZE = 662  # X-series control table: 0..661 (Indirect Data 56 ends at 661)
GOAL_REGISTERS = ("goal_pwm", "goal_current", "goal_velocity", "goal_position")
#: what an Operating Mode write resets to the factory default (e-Manual, Operating Mode)
MODE_RESET_GAINS = ("velocity_i_gain", "velocity_p_gain", "position_d_gain", "position_i_gain",
                    "position_p_gain", "feedforward_2nd_gain", "feedforward_1st_gain")
WATCHDOG_TRIPPED = 0xFF
#: values the emulator reports that the profile gives no default for
INPUT_VOLTAGE_COUNTS = 120  # 12.0 V
TEMPERATURE_C = 35


class DxlMotor:
    """The control table of one motor plus the rules that act on it.

    ``now`` arguments are the emulator clock in seconds (wall time since start, or plant time in
    lock-step mode). Present position/velocity/current are set by the bus from the plant.
    """

    def __init__(self, profile: MotorProfile, dxl_id: int, now: float = 0.0,
                 drive: Drive | None = None) -> None:
        self.profile = profile
        #: the position loop (None: the profile has no [drive]; position modes give no torque)
        self.servo = PositionServo(drive) if drive is not None else None
        self._position_regs: PositionRegisters | None = None
        self.mem = bytearray(TABLE_SIZE)
        self._regs = profile.registers
        self._layout = {r.name: (r.address, r.end, r.size, r.signed) for r in self._regs.values()}
        self._by_addr: dict[int, Register] = {}
        for reg in self._regs.values():
            for a in range(reg.address, reg.end):
                self._by_addr[a] = reg
        self._watchdog_address = self._regs["bus_watchdog"].address
        # the registers touched on every packet, as (address, struct) for pack_into/unpack_from
        self._hot = {name: (self._regs[name].address, _struct_of(self._regs[name]))
                     for name in HOT_REGISTERS}
        self._torque_address = self._regs["torque_enable"].address
        self._mode_address = self._regs["operating_mode"].address
        self._goal_address = self._regs["goal_current"].address
        self._set("model_number", profile.model_number)
        for name, value in profile.defaults.items():
            self._set(name, value)
        self._set("id", dxl_id)
        self._set("current_limit", profile.current_limit_counts)
        #: Present Input Voltage the supply gives, counts (0.1 V); survives a reboot
        self.input_voltage_counts = INPUT_VOLTAGE_COUNTS
        #: Hardware Error Status bits whose cause stays (a motor still too hot): a reboot clears
        #: the RAM and latches them again
        self.persistent_errors = 0
        self._power_on_ram()
        self.last_instruction_at = now
        self.tick_origin = now
        self.reboots = 0

    # -- raw access --------------------------------------------------------------------------
    def _get_hot(self, name: str) -> int:
        address, fmt = self._hot[name]
        return fmt.unpack_from(self.mem, address)[0]

    def _set_hot(self, name: str, value: int) -> None:
        address, fmt = self._hot[name]
        fmt.pack_into(self.mem, address, value)

    @property
    def dxl_id(self) -> int:
        return self.value("id")

    def value(self, name: str) -> int:
        """Current value of register ``name`` (signed where the register is signed)."""
        try:
            address, end, _, signed = self._layout[name]
        except KeyError:
            self._regs[name]  # raises ProfileError listing the registers
            raise
        return int.from_bytes(self.mem[address:end], "little", signed=signed)

    def _set(self, name: str, value: int) -> None:
        address, end, size, _ = self._layout[name]
        self.mem[address:end] = (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    def _power_on_ram(self) -> None:
        """RAM after power-up or reboot: torque off, no error, watchdog off, goal = limit."""
        for name in ("torque_enable", "led", "registered_instruction", "hardware_error_status",
                     "bus_watchdog", "present_current", "present_velocity", "moving"):
            self._set(name, 0)
        for name in ("status_return_level", *MODE_RESET_GAINS):
            self._set(name, self.profile.defaults.get(name, 0))
        self._set("goal_current", self.value("current_limit"))
        self._set("goal_pwm", self.value("pwm_limit"))
        self._set("present_input_voltage", self.input_voltage_counts)
        self._set("present_temperature", TEMPERATURE_C)

    # -- state the bus asks about ------------------------------------------------------------
    @property
    def torque_on(self) -> bool:
        return self.mem[self._torque_address] == 1

    @property
    def operating_mode(self) -> int:
        return self.mem[self._mode_address]

    @property
    def holds_position(self) -> bool:
        """Torque on in a position mode: the servo's own loop drives the joint."""
        return (self.mem[self._torque_address] == 1 and self.mem[self._mode_address] in
                POSITION_MODES and self.servo is not None)

    def position_registers(self) -> PositionRegisters:
        """What the position loop reads, raw (cached until the next write to the table: the plant
        asks every servo period)."""
        if self._position_regs is not None:
            return self._position_regs
        self._position_regs = PositionRegisters(
            mode=self.operating_mode, goal_position=float(self.value("goal_position")),
            p_gain=self.value("position_p_gain"), i_gain=self.value("position_i_gain"),
            d_gain=self.value("position_d_gain"), goal_current=self.value("goal_current"),
            goal_pwm=self.value("goal_pwm"), profile_velocity=self.value("profile_velocity"))
        return self._position_regs

    @property
    def watchdog_tripped(self) -> bool:
        return self.mem[self._watchdog_address] == WATCHDOG_TRIPPED

    @property
    def watchdog_timeout_s(self) -> float | None:
        """The armed Bus Watchdog's timeout, s, while it can trip (torque on), else None."""
        counts = self.mem[self._watchdog_address]
        if 0 < counts < 128 and self.torque_on:
            return counts * 0.02
        return None

    @property
    def hardware_error(self) -> int:
        return self._get_hot("hardware_error_status")

    @property
    def status_return_level(self) -> int:
        return self._get_hot("status_return_level")

    @property
    def return_delay_s(self) -> float:
        return self.value("return_delay_time") * 2e-6

    def error_byte(self, error: int = 0) -> int:
        """Status error byte: ``error`` plus the Alert bit while a hardware error is latched."""
        return error | (p2.ALERT if self.hardware_error else 0)

    def effective_goal_current(self) -> int:
        """Current counts that act on the motor: 0 with torque off, in current mode after a
        watchdog trip and in the modes not modelled; the position loop's output in a position
        mode; else Goal Current."""
        if self.mem[self._torque_address] != 1:
            return 0
        mode = self.mem[self._mode_address]
        if mode in POSITION_MODES:
            if self.servo is None:
                return 0
            return int(round(self.servo.current_a / self.profile.current_unit_a))
        if mode != CURRENT_MODE or self.watchdog_tripped:
            return 0
        return self._get_hot("goal_current")

    def set_present(self, position: int, velocity: int, now: float) -> None:
        """Update the present values from the plant (counts) and the Realtime Tick."""
        position, velocity = int(position), int(velocity)
        self._set_hot("present_position", _wrap(position, 32))
        self._set_hot("present_velocity", _wrap(velocity, 32))
        self._set_hot("present_current", self.effective_goal_current())
        self._set_hot("moving", 1 if abs(velocity) > self._get_hot("moving_threshold") else 0)
        self.update_clock(now)

    def update_clock(self, now: float) -> None:
        """Realtime Tick (1 ms, wraps after 32767) and the Bus Watchdog check."""
        self._set_hot("realtime_tick", int((now - self.tick_origin) * 1000.0) % 32768)
        watchdog = self.mem[self._watchdog_address]
        if 0 < watchdog < 128 and self.mem[self._torque_address] == 1 \
                and now - self.last_instruction_at > watchdog * 0.02:
            self.mem[self._watchdog_address] = WATCHDOG_TRIPPED
            self._position_regs = None
            if self.mem[self._mode_address] in POSITION_MODES:  # brake: the profile stops
                stop_at = (self.servo.trajectory if self.servo is not None
                           and self.servo.trajectory is not None
                           else self.value("present_position"))
                self._set("goal_position", int(round(stop_at)))
            else:  # current mode: no current, the joint is free
                self._set("goal_current", 0)

    def heard_instruction(self, now: float) -> None:
        """Any instruction packet on the bus: first check the watchdog, then restart its timer."""
        self.update_clock(now)
        self.last_instruction_at = now

    # -- instructions ------------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """READ: (error, data); data is empty on error."""
        if length < 1 or address + length > TABLE_SIZE:
            return self.error_byte(p2.ERR_ACCESS), b""
        return self.error_byte(), bytes(self.mem[address:address + length])

    def write(self, address: int, data: bytes) -> int:
        """WRITE: apply ``data`` at ``address`` if every rule allows it; returns the error byte."""
        self._position_regs = None
        if address == self._goal_address and len(data) == 2:
            return self._write_goal_current(int.from_bytes(data, "little", signed=True))
        end = address + len(data)
        if not data or end > TABLE_SIZE:
            return self.error_byte(p2.ERR_ACCESS)
        touched: list[Register] = []
        a = address
        while a < end:
            reg = self._by_addr.get(a)
            if reg is None or not reg.writable:
                return self.error_byte(p2.ERR_ACCESS)
            if reg.address != a or reg.end > end:
                return self.error_byte(p2.ERR_DATA_LENGTH)
            touched.append(reg)
            a = reg.end
        new: list[tuple[Register, int]] = []
        error = 0
        for reg in touched:
            raw = int.from_bytes(data[reg.address - address:reg.end - address], "little")
            value = reg.to_signed(raw)
            if reg.eeprom and self.torque_on:
                return self.error_byte(p2.ERR_ACCESS)
            if reg.name in GOAL_REGISTERS and self.watchdog_tripped:
                return self.error_byte(p2.ERR_DATA_RANGE)
            if reg.name == "goal_current":
                limit = self.value("current_limit")
                if abs(value) > limit:
                    value = max(-limit, min(limit, value))
                    error = p2.ERR_DATA_LIMIT
            elif reg.name == "bus_watchdog":
                if not 0 <= value <= 127 or (self.watchdog_tripped and value != 0):
                    return self.error_byte(p2.ERR_DATA_RANGE)
            elif reg.name == "torque_enable":
                if value not in (0, 1):
                    return self.error_byte(p2.ERR_DATA_RANGE)
                if value == 1 and self.hardware_error:
                    return self.error_byte(p2.ERR_RESULT_FAIL)
            elif reg.minimum is not None and not reg.minimum <= value <= reg.maximum:
                return self.error_byte(p2.ERR_DATA_RANGE)
            new.append((reg, value))
        for reg, value in new:
            torque_was_on = self.torque_on
            self._set(reg.name, value)
            if reg.name == "operating_mode":
                self._mode_changed()
            elif reg.name == "torque_enable" and value == 1 and not torque_was_on \
                    and self.servo is not None:
                self.servo.start(self.value("present_position"))
            elif reg.name == "current_limit":
                goal = self.value("goal_current")
                self._set("goal_current", max(-value, min(value, goal)))
        return self.error_byte(error)

    def _mode_changed(self) -> None:
        """What an Operating Mode write resets (see the module docstring)."""
        for name in ("profile_velocity", "profile_acceleration"):
            self._set(name, 0)
        self._set("goal_pwm", self.value("pwm_limit"))
        self._set("goal_current", self.value("current_limit"))
        for name in MODE_RESET_GAINS:
            self._set(name, self.profile.defaults.get(name, 0))

    def _write_goal_current(self, value: int) -> int:
        """The per-tick write, without the general path's bookkeeping (same rules)."""
        self._position_regs = None
        if self.watchdog_tripped:
            return self.error_byte(p2.ERR_DATA_RANGE)
        limit = self._get_hot("current_limit")
        error = 0
        if abs(value) > limit:
            value = max(-limit, min(limit, value))
            error = p2.ERR_DATA_LIMIT
        self._set_hot("goal_current", value)
        return self.error_byte(error)

    def reboot(self, now: float) -> None:
        """REBOOT: RAM back to power-on values (clears hardware errors and the watchdog); an error
        whose cause persists is latched again at once."""
        self._position_regs = None
        self._power_on_ram()
        if self.persistent_errors:
            self.raise_hardware_error(self.persistent_errors)
        self.tick_origin = now
        self.last_instruction_at = now
        self.reboots += 1

    # -- faults ------------------------------------------------------------------------------
    def set_input_voltage(self, volts: float) -> None:
        """The supply now gives ``volts`` (V): Present Input Voltage reads it from now on, also
        after a reboot. No Input Voltage Error bit is raised (inject ``hwerror`` bits 0x01 too for
        that)."""
        self.input_voltage_counts = int(round(volts / self.profile.input_voltage_unit_v))
        self._set("present_input_voltage", self.input_voltage_counts)

    def raise_hardware_error(self, bits: int, persist: bool = False) -> None:
        """Latch Hardware Error Status bits; a bit enabled in Shutdown (63) switches torque off.
        ``persist``: the cause stays, so a reboot latches the bits again."""
        if persist:
            self.persistent_errors |= bits & 0x3F
        self._set("hardware_error_status", self.hardware_error | (bits & 0x3F))
        if bits & self.value("shutdown"):
            self._set("torque_enable", 0)


HOT_REGISTERS = ("goal_current", "current_limit", "present_current", "present_velocity",
                 "present_position", "moving", "moving_threshold", "realtime_tick",
                 "hardware_error_status", "status_return_level")


def _struct_of(reg: Register) -> struct.Struct:
    code = {1: "b", 2: "h", 4: "i"}[reg.size]
    return struct.Struct("<" + (code if reg.signed else code.upper()))


def _wrap(value: int, bits: int) -> int:
    """``value`` as a two's-complement ``bits``-bit integer (what the register would hold)."""
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value

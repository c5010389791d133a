"""Dynamixel control-table items as typed handles: one register, a motor's table, a block read in one
transaction, and the arm's registers resolved once from its motor profiles.

The driver (:mod:`crane_hil.transport.dynamixel.bus`), the scan and the emulator address registers
only through these handles: no address, size or offset is written out anywhere else.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from crane_hil.errors import ProfileError

_STRUCT_CODES = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h", (4, False): "I",
                 (4, True): "i"}


#: Operating Mode (address 11) values and the names crane-hil prints for them (e-Manual control
#: table; 5 is current-based position control)
OPERATING_MODE_NAMES = {0: "current", 1: "velocity", 3: "position", 4: "ext-position",
                        5: "current-pos", 16: "pwm"}


def operating_mode_name(mode: int) -> str:
    """The printed name of an Operating Mode value; an unknown value prints as its number."""
    return OPERATING_MODE_NAMES.get(mode, str(mode))


@dataclass(frozen=True)
class Register:
    """One control-table item.

    name: snake_case name ("goal_current"); address: byte address; size: 1, 2 or 4 bytes;
    signed: two's complement; access: "R" or "RW"; eeprom: True for the EEPROM area (writable only
    with torque off); unit/scale: SI unit and SI value per count ("" / nan where unitless);
    minimum/maximum: raw range of a writable value (None where the table gives none).
    """

    name: str
    address: int
    size: int
    signed: bool
    access: str
    eeprom: bool
    unit: str = ""
    scale: float = math.nan
    minimum: int | None = None
    maximum: int | None = None
    note: str = ""

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    @property
    def end(self) -> int:
        """First address after this register."""
        return self.address + self.size

    def to_signed(self, raw: int) -> int:
        """Interpret an unsigned value as read by dynamixel-sdk (``getData`` etc.)."""
        if self.signed and raw >= 1 << (8 * self.size - 1):
            return raw - (1 << (8 * self.size))
        return raw

    def to_unsigned(self, value: int) -> int:
        """The unsigned bit pattern dynamixel-sdk expects for ``value``."""
        return value & ((1 << (8 * self.size)) - 1)


class RegisterTable(Mapping):
    """Read-only ``name -> Register``; an unknown name raises ProfileError listing known ones."""

    def __init__(self, model: str, registers: dict[str, Register]) -> None:
        self._model = model
        self._registers = dict(registers)

    def __getitem__(self, name: str) -> Register:
        try:
            return self._registers[name]
        except KeyError:
            known = ", ".join(sorted(self._registers))
            raise ProfileError(f"{self._model} has no register {name!r}; known: {known}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._registers

    def get(self, name: str, default: Any = None) -> Any:
        return self._registers.get(name, default)

    def __iter__(self) -> Iterator[str]:
        return iter(self._registers)

    def __len__(self) -> int:
        return len(self._registers)

    def at(self, address: int) -> Register | None:
        """The register that starts at ``address``, if any."""
        for reg in self._registers.values():
            if reg.address == address:
                return reg
        return None


class RegisterBlock:
    """Registers read together in one transaction: from the first one's address to the last one's
    end (gaps between them are read and skipped). ``decode(data)`` -> their values, signed where
    the register is, in the order given."""

    def __init__(self, *registers: Register) -> None:
        ordered = sorted(registers, key=lambda r: r.address)
        if list(registers) != ordered:
            raise ProfileError(f"block registers must be in address order: {[r.name for r in registers]}")
        self.registers = registers
        self.address = registers[0].address
        self.length = registers[-1].end - self.address
        body, at = [], self.address
        for reg in registers:
            if reg.address < at:
                raise ProfileError(f"registers {reg.name!r} overlaps the one before it")
            if reg.address > at:
                body.append(f"{reg.address - at}x")
            body.append(_STRUCT_CODES[(reg.size, reg.signed)])
            at = reg.end
        #: the struct format of the block's bytes without byte order (to embed in a larger reply)
        self.format = "".join(body)
        self._struct = struct.Struct("<" + self.format)

    def decode(self, data: bytes | bytearray | Sequence[int], offset: int = 0) -> tuple[int, ...]:
        """The values of the block's registers from ``data`` (the block's bytes from ``offset``)."""
        return self._struct.unpack_from(bytes(data), offset)

    def offset(self, register: Register) -> int:
        """Byte offset of ``register`` inside the block."""
        return register.address - self.address


@dataclass(frozen=True)
class ArmRegisters:
    """The registers the driver, the scan and the emulator use, each at the same address and size
    on every motor of the arm (group reads and writes address all motors at once)."""

    firmware_version: Register
    return_delay_time: Register
    operating_mode: Register
    torque_enable: Register
    hardware_error_status: Register
    bus_watchdog: Register
    goal_current: Register
    realtime_tick: Register
    present_current: Register
    present_velocity: Register
    present_position: Register
    present_input_voltage: Register
    present_temperature: Register

    @classmethod
    def resolve(cls, tables: Sequence[RegisterTable]) -> ArmRegisters:
        """Look every field up in every table; ProfileError if the motors disagree on one."""
        found = {}
        for f in fields(cls):
            regs = {(t[f.name].address, t[f.name].size, t[f.name].signed) for t in tables}
            if len(regs) != 1:
                raise ProfileError(f"register {f.name!r} differs between the arm's motors: {sorted(regs)}")
            found[f.name] = tables[0][f.name]
        return cls(**found)

    @functools.cached_property
    def state(self) -> RegisterBlock:
        """Present Current, Velocity and Position: the per-tick read."""
        return RegisterBlock(self.present_current, self.present_velocity, self.present_position)

    @functools.cached_property
    def timed_state(self) -> RegisterBlock:
        """Realtime Tick, then the state: the Dynamixel driver's per-tick read, whose tick tells
        whether a reply answers the request just sent (transport/dynamixel/freshness.py). The
        four bytes between them (Moving, Moving Status, Present PWM) are read and skipped."""
        return RegisterBlock(self.realtime_tick, self.present_current, self.present_velocity,
                             self.present_position)

    @functools.cached_property
    def status(self) -> RegisterBlock:
        """Torque Enable ... Hardware Error Status: the error poll."""
        return RegisterBlock(self.torque_enable, self.hardware_error_status)

    @functools.cached_property
    def supply(self) -> RegisterBlock:
        """Present Input Voltage and Temperature."""
        return RegisterBlock(self.present_input_voltage, self.present_temperature)

    @functools.cached_property
    def watchdog(self) -> RegisterBlock:
        return RegisterBlock(self.bus_watchdog)

    @functools.cached_property
    def identity(self) -> RegisterBlock:
        """What the scan reports: firmware, mode, torque, hardware error, supply voltage and
        temperature, in one read."""
        return RegisterBlock(self.firmware_version, self.operating_mode, self.torque_enable,
                             self.hardware_error_status, self.present_input_voltage,
                             self.present_temperature)

"""Find the Dynamixel motors on a port: ping every ID and read what each one reports.

Each motor that answers is read in one transaction covering the registers of
:attr:`~crane_hil.profiles.registers.ArmRegisters.identity`, decoded with its own motor profile
(found by model number); a model no profile knows is decoded with the X-series table of the
CRANE-X7's motors, which the whole X series shares.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterable
from dataclasses import dataclass

import dynamixel_sdk as sdk

from crane_hil.errors import PortError
from crane_hil.profiles.motors import MotorProfile, load_arm_profile, motor_by_model_number
from crane_hil.profiles.registers import ArmRegisters
from crane_hil.transport.dynamixel.bus import TRANSPORT_FAILURES, _reason, open_port


@dataclass(frozen=True)
class MotorInfo:
    """One motor found by :func:`scan` (SI units)."""

    dxl_id: int
    model_number: int
    model_name: str
    firmware: int
    operating_mode: int
    torque_enabled: bool
    temperature_c: float
    input_voltage_v: float
    hardware_error: int


def _reference_motor() -> MotorProfile:
    return load_arm_profile().joints[0].motor


def scan(port: str, baud: int = 3_000_000, ids: Iterable[int] | None = None,
         margin_ms: float = 5.0) -> list[MotorInfo]:
    """Ping ``ids`` (default 0..252) on ``port`` and read each motor that answers.

    Raises PortError if the port cannot be opened or fails.
    """
    handler = open_port(port, baud, None, margin_ms)
    ph = sdk.PacketHandler(2.0)
    found: list[MotorInfo] = []
    try:
        for dxl_id in (range(0, 253) if ids is None else ids):
            try:
                model, comm, _ = ph.ping(handler, dxl_id)
            except TRANSPORT_FAILURES as exc:
                raise PortError(f"{port}: port failed: {_reason(exc)}") from exc
            if comm != sdk.COMM_SUCCESS:
                continue
            profile = motor_by_model_number(model)
            name = profile.name if profile else "unknown"
            motor = profile or _reference_motor()
            block = ArmRegisters.resolve([motor.registers]).identity
            with handler.margin(max(margin_ms, 20.0)):
                data, comm, _ = ph.readTxRx(handler, dxl_id, block.address, block.length)
            if comm != sdk.COMM_SUCCESS or len(data) < block.length:
                found.append(MotorInfo(dxl_id, model, name, -1, -1, False, math.nan, math.nan, -1))
                continue
            firmware, mode, torque, hw_error, voltage, temperature = block.decode(data)
            found.append(MotorInfo(
                dxl_id=dxl_id, model_number=model, model_name=name, firmware=firmware,
                operating_mode=mode, torque_enabled=bool(torque),
                temperature_c=temperature * motor.temperature_unit_c,
                input_voltage_v=voltage * motor.input_voltage_unit_v, hardware_error=hw_error,
            ))
    finally:
        with contextlib.suppress(Exception):
            handler.closePort()
    return found

"""Transports: the arm bus and the force sensor, real and simulated backends as peers."""

from crane_hil.transport.base import N_JOINTS, ArmBus, ArmState, ForceSensor, WrenchSample
from crane_hil.transport.registry import create_arm_bus, create_force_sensor

__all__ = [
    "N_JOINTS",
    "ArmBus",
    "ArmState",
    "ForceSensor",
    "WrenchSample",
    "create_arm_bus",
    "create_force_sensor",
]

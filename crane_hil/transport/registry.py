"""Backends by name, the way python-can picks ``virtual`` beside ``socketcan``.

Each entry maps a name to ``(module, class)``; the module is imported only when the backend is
created, so a backend whose optional dependency is missing does not break the others.
"""

from __future__ import annotations

import importlib
from typing import Any

from crane_hil.errors import ConfigError
from crane_hil.transport.base import ArmBus, ForceSensor

ARM_BACKENDS: dict[str, tuple[str, str]] = {
    "sim": ("crane_hil.transport.sim", "SimArmBus"),
    "dynamixel": ("crane_hil.transport.dynamixel.bus", "DynamixelArmBus"),
}

FORCE_SENSOR_BACKENDS: dict[str, tuple[str, str]] = {
    "sim": ("crane_hil.transport.sim", "SimForceSensor"),
    "dynpick-serial": ("crane_hil.transport.dynpick.serial", "DynPickSerialSensor"),
    "dynpick-can": ("crane_hil.transport.dynpick.can", "DynPickCanSensor"),
}


def _load(table: dict[str, tuple[str, str]], kind: str, name: str) -> type:
    if name not in table:
        raise ConfigError(f"unknown {kind} backend {name!r}; known: {', '.join(sorted(table))}")
    module_name, class_name = table[name]
    module = importlib.import_module(module_name)
    return getattr(module, class_name)


def create_arm_bus(name: str, **options: Any) -> ArmBus:
    """Instantiate the arm backend ``name`` (see :data:`ARM_BACKENDS`)."""
    return _load(ARM_BACKENDS, "arm bus", name)(**options)


def create_force_sensor(name: str, **options: Any) -> ForceSensor:
    """Instantiate the force-sensor backend ``name`` (see :data:`FORCE_SENSOR_BACKENDS`)."""
    return _load(FORCE_SENSOR_BACKENDS, "force sensor", name)(**options)

"""One run's parts (:class:`Session`) and the builders that assemble them: simulated (``--sim``) or
on a bus (``--port``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crane_hil.clock import Clock, MonotonicClock, SimulatedClock
from crane_hil.config.schema import Config, SafetyConfig, start_posture_rad
from crane_hil.errors import ConfigError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import ArmProfile, load_arm_profile
from crane_hil.recording.log import Recorder
from crane_hil.sim.interface import Plant
from crane_hil.transport.base import ArmBus, ForceSensor
from crane_hil.transport.registry import create_arm_bus, create_force_sensor


@dataclass
class Session:
    """Everything one run needs; built by :func:`sim_session` or :func:`bus_session`."""

    config: Config
    bus: ArmBus
    model: RobotModel
    arm_profile: ArmProfile
    clock: Clock
    sensor: ForceSensor | None = None
    recorder: Recorder | None = None
    supervisor_config: SafetyConfig = field(default_factory=SafetyConfig)
    start_tolerance_rad: float = np.deg2rad(5.0)
    tare_samples: int = 100
    plant: Plant | None = None  # the simulated plant, for tests and ground truth (sim only)


class ElapsedClock:
    """A wall clock that reads 0 at construction (so it lines up with a plant that starts at 0)."""

    def __init__(self, base: MonotonicClock | None = None) -> None:
        self.base = base or MonotonicClock()
        self.start = self.base.now()

    def now(self) -> float:
        return self.base.now() - self.start

    def sleep_until(self, deadline: float) -> None:
        self.base.sleep_until(deadline + self.start)

    def restart(self) -> None:
        """Read 0 again from now. Called just before the run: the time the set-up took (the
        recorder, the live view, the controller) must not pass on the plant, where an arm with
        torque off would fall away from the start posture before the run begins."""
        self.start = self.base.now()


def sim_session(
    cfg: Config, realtime: bool = False, supervisor: SafetyConfig | None = None, faults=None
) -> Session:
    """The MuJoCo plant behind the simulated bus and sensor; simulated time unless ``realtime``."""
    from crane_hil.sim.plant import MujocoClampPlant

    model = RobotModel.from_mjcf(mass_scale=cfg.model.mass_scale)
    arm_profile = load_arm_profile("crane_x7")
    plant = MujocoClampPlant(
        dummy_stiffness=cfg.plant.dummy_stiffness * 1000.0,
        dummy_damping=cfg.plant.dummy_damping,
        timestep=cfg.plant.timestep,
    )
    plant.reset(start_posture_rad(cfg))
    clock: Clock = ElapsedClock() if realtime else SimulatedClock()
    bus = create_arm_bus("sim", plant=plant, clock=clock, profile=arm_profile, faults=faults)
    sensor = create_force_sensor(
        "sim",
        plant=plant,
        clock=clock,
        noise_counts=cfg.plant.sensor_noise_counts,
        seed=cfg.plant.seed,
        timeout=2 * cfg.loop.period,
        faults=faults,
    )
    return Session(
        config=cfg,
        bus=bus,
        model=model,
        arm_profile=arm_profile,
        clock=clock,
        sensor=sensor,
        supervisor_config=supervisor or cfg.safety,
        plant=plant,
    )


def bus_session(
    cfg: Config,
    port: str,
    baud: int = 3_000_000,
    watchdog_ms: int = 100,
    ft_port: str | None = None,
    ft_can: str | None = None,
    supervisor: SafetyConfig | None = None,
    start_tolerance_deg: float = 5.0,
) -> Session:
    """The Dynamixel driver on ``port`` (a U2D2 or an emulator's pty), optionally a DynPick."""
    if ft_port and ft_can:
        raise ConfigError("give --ft-port or --ft-can, not both")
    model = RobotModel.from_mjcf(mass_scale=cfg.model.mass_scale)
    arm_profile = load_arm_profile("crane_x7")
    bus = create_arm_bus(
        "dynamixel",
        port=port,
        baud=baud,
        profile="crane_x7",
        watchdog_ms=watchdog_ms,
        period=cfg.loop.period,
    )
    sensor = None
    if ft_port:
        sensor = create_force_sensor("dynpick-serial", port=ft_port, timeout=2 * cfg.loop.period)
    elif ft_can:
        sensor = create_force_sensor(
            "dynpick-can", channel_spec=ft_can, timeout=2 * cfg.loop.period
        )
    return Session(
        config=cfg,
        bus=bus,
        model=model,
        arm_profile=arm_profile,
        clock=MonotonicClock(),
        sensor=sensor,
        supervisor_config=supervisor or cfg.safety,
        start_tolerance_rad=np.deg2rad(start_tolerance_deg),
    )

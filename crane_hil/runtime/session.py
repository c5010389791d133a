"""One run's parts (:class:`Session`) and the builders that assemble them: simulated (``--sim``) or
on a bus (``--port``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from crane_hil.clock import Clock, MonotonicClock, SimulatedClock
from crane_hil.config.schema import Config, SafetyConfig, start_posture_rad
from crane_hil.errors import ConfigError
from crane_hil.model.robot import RobotModel
from crane_hil.profiles.motors import ArmProfile, load_arm_profile
from crane_hil.recording.log import Recorder
from crane_hil.runtime.timing import (
    DEFAULT_WATCHDOG_S,
    WATCHDOG_UNIT_S,
    default_max_state_age,
    resolve_max_state_age,
)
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


def safety_config(cfg: Config, watchdog_s: float = DEFAULT_WATCHDOG_S) -> SafetyConfig:
    """The [safety] section with ``max_state_age`` resolved to seconds: "auto" derived from the
    Bus Watchdog ``watchdog_s``, a number validated against it and the period (ConfigError, exit
    2, naming where the value came from)."""
    where = cfg.sources.get("safety.max_state_age", "defaults")
    period = cfg.loop.period
    auto = default_max_state_age(watchdog_s)
    if cfg.safety.max_state_age == "auto" and auto <= 2.0 * period:
        if watchdog_s == DEFAULT_WATCHDOG_S:
            # the user chose the period (the age and the watchdog are the defaults): say what the
            # period runs into
            raise ConfigError(
                f"{cfg.sources.get('loop.period', 'defaults')}: loop.period = {period:g} s is too "
                f"long for the state-age limit: safety.max_state_age 'auto' is {auto:g} s (the Bus "
                f"Watchdog {watchdog_s:g} s less one 20 ms unit) and must exceed 2 periods, so the "
                f"period must be below {auto / 2:g} s (or a longer --watchdog-ms on an arm)"
            )
        # a short watchdog leaves 'auto' too little: say what would work with it
        units = math.floor((2.0 * period + WATCHDOG_UNIT_S) / WATCHDOG_UNIT_S + 1e-9) + 1
        fixes = [f"--watchdog-ms {units * WATCHDOG_UNIT_S * 1e3:g} or more"]
        if 2.0 * period < watchdog_s:  # a number between 2 periods and the watchdog exists
            fixes.insert(0, f"--max-state-age above {2.0 * period:g} and below {watchdog_s:g} s")
        raise ConfigError(
            f"--watchdog-ms {watchdog_s * 1e3:g}: safety.max_state_age 'auto' is the Bus Watchdog "
            f"less one 20 ms unit, {auto * 1e3:g} ms, and must exceed 2 periods ("
            f"{2e3 * period:g} ms at loop.period = {period:g} s): give {', or '.join(fixes)}"
        )
    age = resolve_max_state_age(cfg.safety.max_state_age, period, watchdog_s, where)
    return dataclasses.replace(cfg.safety, max_state_age=age)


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
        supervisor_config=supervisor or safety_config(cfg),
        plant=plant,
    )


#: stepped mode (``run --lockstep``): how long one reply may take on the wall clock, s. The
#: emulator in lock-step answers within a millisecond; this only bounds a reply that never comes.
STEPPED_REPLY_TIMEOUT_S = 0.1


def bus_session(
    cfg: Config,
    port: str,
    baud: int = 3_000_000,
    watchdog_ms: int = 100,
    ft_port: str | None = None,
    ft_can: str | None = None,
    supervisor: SafetyConfig | None = None,
    start_tolerance_deg: float = 5.0,
    lockstep: bool = False,
) -> Session:
    """The Dynamixel driver on ``port`` (a U2D2 or an emulator's pty), optionally a DynPick.

    ``lockstep``: the stepped mode, against ``crane-hil emulate --lockstep`` only. The loop runs
    on a :class:`SimulatedClock` that steps one period per tick (the emulator's plant steps one
    period per Goal Current write), every reply may take :data:`STEPPED_REPLY_TIMEOUT_S`, and the
    DynPick is read in request mode; so a run's outcome does not depend on how the host schedules
    the two processes. It is for tests: on a real arm time does not wait.
    """
    if ft_port and ft_can:
        raise ConfigError("give --ft-port or --ft-can, not both")
    safety = supervisor or safety_config(cfg, watchdog_ms / 1000.0)
    model = RobotModel.from_mjcf(mass_scale=cfg.model.mass_scale)
    arm_profile = load_arm_profile("crane_x7")
    clock: Clock = SimulatedClock() if lockstep else MonotonicClock()
    stepped: dict = {}
    sensor_timeout = 2 * cfg.loop.period
    if lockstep:
        # the emulator's Realtime Tick runs on plant time there: no reply is judged by it
        stepped = {"clock": clock.now, "timeout_margin_ms": STEPPED_REPLY_TIMEOUT_S * 1e3,
                   "check_replies": False}
        sensor_timeout = STEPPED_REPLY_TIMEOUT_S
    bus = create_arm_bus(
        "dynamixel",
        port=port,
        baud=baud,
        profile="crane_x7",
        watchdog_ms=watchdog_ms,
        period=cfg.loop.period,
        wait=cfg.loop.bus_wait,
        **stepped,
    )
    sensor = None
    if ft_port:
        sensor = create_force_sensor(
            "dynpick-serial",
            port=ft_port,
            timeout=sensor_timeout,
            mode="request" if lockstep else "pipelined",
        )
    elif ft_can:
        sensor = create_force_sensor(
            "dynpick-can",
            channel_spec=ft_can,
            timeout=sensor_timeout,
            mode="request" if lockstep else "pipelined",
        )
    return Session(
        config=cfg,
        bus=bus,
        model=model,
        arm_profile=arm_profile,
        clock=clock,
        sensor=sensor,
        supervisor_config=safety,
        start_tolerance_rad=np.deg2rad(start_tolerance_deg),
    )

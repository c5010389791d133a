"""The simulated backends: the shared ArmBus contract, quantisation, and the DynPick-like sensor."""

from __future__ import annotations

import numpy as np
import pytest
from contract_arm_bus import ArmBusContract, BackendHandle

from crane_hil.clock import SimulatedClock
from crane_hil.profiles.dynpick import load_dynpick_profile
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.sim.plant import MujocoClampPlant
from crane_hil.transport import create_arm_bus, create_force_sensor
from crane_hil.transport.sim import SimArmBus, SimFaults

START = np.deg2rad([0, -20, 0, -90, 0, -70, 0])
ARM = load_arm_profile("crane_x7")


@pytest.fixture
def plant():
    plant = MujocoClampPlant()
    plant.reset(START)
    return plant


class TestSimArmBus(ArmBusContract):
    @pytest.fixture
    def backend(self, plant):
        faults = SimFaults()
        bus = SimArmBus(plant, SimulatedClock(), faults=faults)
        yield BackendHandle(
            bus=bus,
            period=0.002,
            drop_next_reads=faults.drop_next_reads,
            torque_on=lambda: list(bus.torque_enabled),
            goal_currents=lambda: bus.goal_currents,
            q_true=plant.joint_positions,
        )
        bus.close()


def test_state_is_quantised_like_the_motors(plant):
    clock = SimulatedClock()
    bus = create_arm_bus("sim", plant=plant, clock=clock)
    with bus:
        bus.enable_torque()
        bus.write_currents(np.full(7, 0.01234))
        clock.sleep_until(0.05)
        state = bus.read_state()
    # positions on the 4096-count grid around raw 2048, velocities on the 0.229 rpm grid
    counts = state.q / (2 * np.pi / 4096)
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    vel_counts = state.dq / (0.229 * 2 * np.pi / 60)
    assert np.allclose(vel_counts, np.round(vel_counts), atol=1e-6)
    # goal current quantised to 2.69 mA
    assert state.current[0] == pytest.approx(round(0.01234 / 0.00269) * 0.00269)


def test_goal_current_becomes_torque_through_the_profile(plant):
    clock = SimulatedClock()
    bus = SimArmBus(plant, clock)
    with bus:
        bus.enable_torque()
        amps = np.array([0.5, 1.0, -0.5, 0.2, 0.0, 0.1, -0.1])
        bus.write_currents(amps)
        counts = ARM.current_to_counts(amps)
        expected = ARM.counts_to_current(counts) * ARM.torque_constants
        assert plant.data.ctrl[:7] == pytest.approx(expected)
        bus.disable_torque()
        assert np.all(plant.data.ctrl[:7] == 0.0)


def test_sensor_needs_a_tare_and_then_reads_the_plant(plant):
    clock = SimulatedClock()
    profile = load_dynpick_profile()
    sensor = create_force_sensor("sim", plant=plant, clock=clock, noise_counts=1.0, seed=3)
    with sensor:
        raw = sensor.read()
        # before the tare the reading is the offset (up to ~ +-400 counts, i.e. several N)
        assert np.abs(raw.force).max() > 0.5
        sensor.tare(200)
        quiet = np.array([sensor.read().force for _ in range(200)])
        noise_n = 1.0 / profile.sensitivity[:3]
        assert np.abs(quiet.mean(axis=0)).max() < 3 * noise_n.max() / np.sqrt(20)
        assert quiet.std(axis=0) == pytest.approx(noise_n, rel=0.3)


def test_injected_sensor_faults(plant):
    from crane_hil.errors import SensorTimeoutError

    clock = SimulatedClock()
    faults = SimFaults(sensor_silent_from=0.1, sensor_saturate=(0.05, 2))
    sensor = create_force_sensor("sim", plant=plant, clock=clock, faults=faults)
    with sensor:
        assert not any(sensor.read().saturated)
        clock.sleep_until(0.06)
        assert sensor.read().saturated[2]
        clock.sleep_until(0.1)
        with pytest.raises(SensorTimeoutError):
            sensor.read()

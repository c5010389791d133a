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
            hardware_error=lambda joint, bits: setattr(faults, "hardware_error", (-np.inf, joint, bits)),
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


def test_noise_blocks_are_the_per_record_draws_of_the_same_generator():
    """NoiseBlocks hands out what rng.normal(0, sigma, 6) gives record by record, across block
    boundaries and a change of sigma (then the rest of the block is rescaled, nothing skipped)."""
    from crane_hil.transport.sim import NoiseBlocks

    blocks, reference = NoiseBlocks(np.random.default_rng(11), block=7), np.random.default_rng(11)
    for k in range(40):
        sigma = 1.0 if k < 17 else 0.37
        expected = reference.normal(0.0, sigma, 6)
        got = blocks.take(sigma)
        assert all(type(x) is float for x in got)
        assert np.array_equal(np.array(got).view(np.int64), expected.view(np.int64))


def test_sensor_records_are_those_of_per_record_draws(plant):
    """The sensor's records (noise drawn in blocks) are the counts of the plant's wrench with
    rng.normal(0, noise, 6) drawn per record from the same seeded generator, after the offset."""
    from crane_hil.transport.dynpick.protocol import wrench_to_counts

    clock = SimulatedClock()
    sensor = create_force_sensor("sim", plant=plant, clock=clock, noise_counts=1.3, seed=5)
    reference = np.random.default_rng(5)
    offset = sensor.profile.zero_count + reference.integers(-400, 400, size=6)
    with sensor:
        for k in range(1200):  # more than two blocks of the sensor's draws
            clock.sleep_until(0.002 * k)
            got = sensor.raw_counts()
            expected = wrench_to_counts(plant.sensor_wrench(), sensor.profile, offset, reference, 1.3)
            assert got.tolist() == expected.tolist()


def test_faults_armed_follows_the_fields():
    faults = SimFaults()
    assert not faults.armed
    faults.bus_dead_from = 1.0
    assert faults.armed
    faults.bus_dead_from = None
    assert not faults.armed
    faults.drop_next_reads(2)
    assert faults.armed and SimFaults(weak_motors=(0.0, 0.5)).armed


def test_goal_current_with_a_motor_in_error_cuts_that_motor_only(plant):
    clock = SimulatedClock()
    faults = SimFaults(hardware_error=(0.01, 2, 0x20))
    bus = SimArmBus(plant, clock, faults=faults)
    with bus:
        bus.enable_torque()
        amps = np.array([0.5, 1.0, -0.5, 0.2, 0.0, 0.1, -0.1])
        bus.write_currents(amps)
        assert np.all(plant.data.ctrl[:7] != 0.0) == (amps != 0.0).all()
        clock.sleep_until(0.02)
        state = bus.read_state()
        assert state.hardware_error[2] == 0x20 and state.current[2] == 0.0
        bus.write_currents(amps)
        expected = ARM.counts_to_current(ARM.current_to_counts(amps)) * ARM.torque_constants
        expected[2] = 0.0
        assert plant.data.ctrl[:7].tolist() == expected.tolist()

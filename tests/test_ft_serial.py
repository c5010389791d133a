"""The DynPick serial driver against the byte-level emulator on a pty."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fakes import WrenchPlant
from waits import REPLY_WAIT_S, newest_within

from crane_hil.cli.emulate_cmd import _sensor_fault
from crane_hil.emulator.dynpick_serial import DynPickSerialEmulator
from crane_hil.emulator.faults import parse_fault
from crane_hil.errors import ConfigError, PortError, SensorTimeoutError
from crane_hil.profiles.dynpick import load_dynpick_profile
from crane_hil.transport.dynpick.serial import DynPickSerialSensor
from crane_hil.transport.registry import create_force_sensor

PERIOD = 0.02  # s: the loop period the timeout tests pretend to run at; deadline = 2 periods
SLACK = 0.02  # s: scheduling slack on a shared 2-core machine (realtime tests only)
EMULATED_SENSITIVITY = [30.0, 31.0, 32.0, 1600.0, 1610.0, 1620.0]  # differs from the profile


@pytest.fixture
def plant():
    return WrenchPlant()


@pytest.fixture
def emulator(plant):
    emu = DynPickSerialEmulator(plant, noise_counts=1.0, seed=3, sensitivity=EMULATED_SENSITIVITY)
    emu.start()
    yield emu
    emu.stop()


def _sensor(emulator, **options):
    # the emulator answers from a thread of this process: a functional read waits as long as a
    # late record can take (tests/waits.py); the timeout tests pass their own
    options.setdefault("timeout", REPLY_WAIT_S)
    sensor = DynPickSerialSensor(emulator.path, **options)
    sensor.open()
    return sensor


MODES = ["pipelined", "stream"]


def test_version_and_sensitivities_come_from_the_sensor(emulator):
    with _sensor(emulator) as sensor:
        assert "WEF-6A200" in sensor.version
        assert sensor.sensitivity_source == "sensor"
        assert sensor.sensitivity.tolist() == EMULATED_SENSITIVITY
        assert sensor.filter_points == 1


def test_model_without_p_falls_back_to_the_profile(plant):
    with DynPickSerialEmulator(plant, sensitivities_reply=False) as emu:
        sensor = DynPickSerialSensor(emu.path, timeout=REPLY_WAIT_S, setup_timeout=0.05)
        with sensor:
            assert sensor.sensitivity_source == "profile"
            assert np.array_equal(sensor.sensitivity, load_dynpick_profile().sensitivity)
            sensor.read()


@pytest.mark.parametrize("mode", MODES)
def test_tared_unloaded_reading_is_within_the_noise(emulator, mode):
    with _sensor(emulator, mode=mode) as sensor:
        sensor.tare(100)
        # the tare finds the emulated (non-8192) offset: 100 samples of 1-count noise
        assert np.all(np.abs(sensor.zero_counts - emulator.element.offset) < 0.5)
        assert np.any(np.abs(emulator.element.offset - 8192) > 20)
        bound = 5.0 / np.asarray(EMULATED_SENSITIVITY)  # 5 sigma of 1 count
        for _ in range(20):
            sample = sensor.read()
            wrench = np.concatenate([sample.force, sample.torque])
            assert np.all(np.abs(wrench) < bound)
            assert not any(sample.saturated)
        assert sensor.malformed_records == 0


@pytest.mark.parametrize("mode", MODES)
def test_counts_convert_to_the_plant_wrench_within_one_count(plant, mode):
    with (
        DynPickSerialEmulator(plant, noise_counts=0.0, seed=5) as emu,
        _sensor(emu, mode=mode) as sensor,
    ):
        sensor.tare(5)
        plant.wrench[:] = [1.3, -2.7, -12.5, 0.11, -0.25, 0.04]  # pressing down: -z
        sensor.read()
        sensor.read()  # the pipelined request in flight predates the new load
        sample = sensor.read()
        one_count = 1.0 / sensor.sensitivity
        assert np.all(np.abs(sample.force - plant.wrench[:3]) <= one_count[:3])
        assert np.all(np.abs(sample.torque - plant.wrench[3:]) <= one_count[3:])
        assert sample.force[2] < 0
        assert sample.t <= time.monotonic()
        assert len(sample.raw) == 6


def test_mounting_rotates_into_the_base_frame(plant):
    flip_x = np.diag([1.0, -1.0, -1.0])  # sensor mounted upside down
    with (
        DynPickSerialEmulator(plant, noise_counts=0.0) as emu,
        _sensor(emu, mounting_rotation=flip_x, mounting_offset=(0.0, 0.0, 0.05)) as sensor,
    ):
        sensor.tare(3)
        plant.wrench[:] = [2.0, 0.0, -10.0, 0.0, 0.0, 0.0]
        for _ in range(3):
            sample = sensor.read()
        assert sample.force == pytest.approx([2.0, 0.0, 10.0], abs=0.05)
        # M = R M_s + offset x F = (0, 0, 0.05) x (2, 0, 10) = (0, 0.1, 0)
        assert sample.torque == pytest.approx([0.0, 0.1, 0.0], abs=1e-3)


@pytest.mark.realtime  # the deadline of a read is two loop periods of wall time
@pytest.mark.parametrize("mode", MODES)
def test_silent_sensor_times_out_within_two_periods(emulator, mode):
    with _sensor(emulator, mode=mode, timeout=2 * PERIOD) as sensor:
        sensor.read()
        emulator.inject("silent")
        with pytest.raises(SensorTimeoutError, match=emulator.path):
            for _ in range(3):  # a reply already in flight may still arrive first
                start = time.monotonic()
                sensor.read()
        elapsed = time.monotonic() - start
        assert 2 * PERIOD - 0.002 <= elapsed <= 2 * PERIOD + SLACK
        assert sensor.timeouts == 1
        emulator.clear_faults()
        sensor.read()  # it recovers once the sensor talks again


@pytest.mark.parametrize("mode", MODES)
def test_the_loop_read_takes_the_newest_record_and_never_waits_for_one(emulator, mode):
    """read_newest (once per tick): the newest record since the previous call, or None while none
    has come; a silent sensor gives None, where read() would have waited and raised."""
    with _sensor(emulator, mode=mode) as sensor:
        assert newest_within(sensor, 2.0).force.shape == (3,)
        emulator.inject("silent")
        time.sleep(3 * PERIOD)
        sensor.read_newest()  # what was in flight before the silence
        requests = emulator.received["R"]
        assert sensor.read_newest() is None
        time.sleep(2 * sensor.timeout)
        assert sensor.read_newest() is None
        if mode == "pipelined":  # the unanswered request is counted and asked again
            assert sensor.timeouts >= 1
            end = time.monotonic() + 2.0
            while emulator.received["R"] <= requests and time.monotonic() < end:
                time.sleep(0.001)
            assert emulator.received["R"] > requests
        emulator.clear_faults()
        assert newest_within(sensor, 2.0) is not None
        if mode == "stream":  # records pile up between two calls: only the newest is taken
            skipped, received = sensor.skipped_records, sensor.records_received
            end = time.monotonic() + 2.0
            while sensor.records_received < received + 3 and time.monotonic() < end:
                time.sleep(emulator.stream_period)
            newest = sensor.read_newest()
            assert newest is not None and sensor.skipped_records >= skipped + 2


@pytest.mark.parametrize("mode", MODES)
def test_saturated_axis_is_flagged(emulator, mode):
    with _sensor(emulator, mode=mode) as sensor:
        emulator.inject("saturate", axis=2, level="high")
        emulator.inject("saturate", axis=4, level="low")
        for _ in range(3):
            sample = sensor.read()
        assert sample.saturated == (False, False, True, False, True, False)
        assert sample.raw[2] == 16383 and sample.raw[4] == 0


@pytest.mark.parametrize("mode", MODES)
def test_garbled_records_are_counted_never_parsed(emulator, mode):
    with _sensor(emulator, mode=mode) as sensor:
        sensor.tare(20)
        emulator.inject("garble", count=5)
        values = []
        for _ in range(12):
            try:
                sample = sensor.read()
            except SensorTimeoutError:
                continue
            values.append(np.concatenate([sample.force, sample.torque]))
        assert sensor.malformed_records >= 3
        assert len(values) >= 5
        assert np.all(np.abs(values) < 5.0 / np.asarray(EMULATED_SENSITIVITY))


def test_garble_count_all_corrupts_every_record_until_cleared(emulator):
    """``emulate --fault ft-garble:count=all`` (count math.inf) garbles every record from then on,
    the emulator still serving, until the fault is cleared; it once crashed the emulator's bus
    thread on int(inf)."""
    fault = parse_fault("ft-garble:at=0,count=all")
    with _sensor(emulator) as sensor:
        _sensor_fault(emulator, fault)
        for _ in range(8):
            with pytest.raises(SensorTimeoutError):
                sensor.read()
        assert sensor.malformed_records >= 1  # none of the eight reads parsed a record
        assert emulator.element.fault("garble")  # still armed: the count never runs out
        emulator.clear_faults()
        assert newest_within(sensor, 2.0) is not None


@pytest.mark.parametrize("count", [0, 1.5, -1])
def test_garble_rejects_a_count_that_is_not_whole_and_positive(emulator, count):
    with pytest.raises(ValueError, match="garble needs a whole count"):
        emulator.inject("garble", count=count)


def test_hardware_zero_sends_o_three_times(emulator):
    with _sensor(emulator) as sensor:
        assert np.any(np.abs(np.asarray(sensor.read().raw) - 8192) > 20)
        sensor.hardware_zero()
        assert emulator.received["O"] == 3
        sample = sensor.read()
        assert np.all(np.abs(np.asarray(sample.raw) - 8192) <= 5)
        assert np.array_equal(sensor.zero_counts, np.full(6, 8192.0))


def test_open_stops_a_sensor_left_streaming(emulator):
    emulator.streaming = True  # as if a previous program died without sending E
    time.sleep(0.01)
    with _sensor(emulator) as sensor:
        assert sensor.sensitivity_source == "sensor"
        assert "WEF-6A200" in sensor.version
        sensor.read()


def test_filter_points_set_at_open_and_stray_bytes_flushed(emulator):
    with _sensor(emulator, filter_points=4) as sensor:
        assert emulator.element.filter_points == 4
        assert sensor.filter_points == 4
        sensor.read()
        assert sensor.malformed_records == 0


def test_close_is_idempotent_and_survives_a_gone_port(plant):
    emu = DynPickSerialEmulator(plant)
    emu.start()
    sensor = _sensor(emu, mode="stream")
    sensor.read()
    emu.stop()
    sensor.close()
    sensor.close()
    assert not sensor.is_open
    with pytest.raises(PortError, match="not open"):
        sensor.read()


def test_bad_port_names_it():
    sensor = DynPickSerialSensor("/dev/crane-no-such-port")
    with pytest.raises(PortError, match="/dev/crane-no-such-port"):
        sensor.open()
    assert not sensor.is_open


@pytest.mark.parametrize(
    "options, message",
    [
        ({"mode": "burst"}, "pipelined, stream"),
        ({"baud": 1234}, "921600"),
        ({"filter_points": 3}, "1, 2, 4, 8"),
        ({"timeout": 0.0}, "> 0"),
        # an infinite deadline ended in OverflowError from Condition.wait
        ({"timeout": float("inf")}, r"^timeout must be a number > 0 and <= 10 s, got inf$"),
        ({"timeout": float("nan")}, r"^timeout must be a number > 0 and <= 10 s, got nan$"),
        ({"setup_timeout": 1e10}, r"^setup_timeout must be a number > 0 and <= 10 s"),
        ({"profile": "dynpick_can"}, "serial"),
    ],
)
def test_bad_configuration_says_what_is_allowed(options, message):
    with pytest.raises(ConfigError, match=message):
        DynPickSerialSensor("/dev/null", **options)


def test_registered_as_dynpick_serial(emulator):
    sensor = create_force_sensor("dynpick-serial", port=emulator.path, timeout=REPLY_WAIT_S)
    assert isinstance(sensor, DynPickSerialSensor) and sensor.name == "dynpick-serial"
    with sensor:
        sensor.read()


def test_with_the_mujoco_clamp_plant():
    plant_module = pytest.importorskip("crane_hil.sim.plant")
    plant = plant_module.MujocoClampPlant()
    rest = plant.sensor_wrench()
    assert rest[2] < 0  # the dummy's weight on the sensor: the tare removes it
    with DynPickSerialEmulator(plant, noise_counts=0.0) as emu, _sensor(emu) as sensor:
        sensor.tare(5)
        with plant.lock:
            dummy = plant.model.body("dummy").id
            plant.data.xfrc_applied[dummy, 2] = -4.0  # push the dummy down with 4 N
            plant.advance_to(0.3)
            expected = plant.sensor_wrench() - rest
        assert expected[2] < -2.0
        for _ in range(3):
            sample = sensor.read()
        one_count = 1.0 / sensor.sensitivity
        assert np.all(np.abs(sample.force - expected[:3]) <= one_count[:3])
        assert np.all(np.abs(sample.torque - expected[3:]) <= one_count[3:])


def test_emulator_speaks_the_wire_format(emulator):
    import serial

    port = serial.Serial(emulator.path, baudrate=921600, timeout=0.5)
    try:
        port.write(b"RR")
        first, second = port.read_until(b"\n"), port.read_until(b"\n")
        assert len(first) == len(second) == 27 and first.endswith(b"\r\n")
        assert (int(second[:1]) - int(first[:1])) % 10 == 1  # record numbers count 0..9
        port.write(b"T")
        assert port.read_until(b"\n") == b"0190\r\n"  # 25 degC x 16
        port.write(b"8F")
        port.read_until(b"\n")  # the stray bytes after a configuration command
        port.write(b"0F")
        assert port.read(3) == b"8\r\n"
        emulator.inject("freeze")
        port.write(b"R")
        frozen = port.read_until(b"\n")
        port.write(b"R")
        assert port.read_until(b"\n") == frozen
    finally:
        port.close()

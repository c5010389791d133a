"""The DynPick CAN driver against the CAN emulator on python-can's virtual interface."""

from __future__ import annotations

import time
import uuid

import can
import numpy as np
import pytest
from fakes import WrenchPlant
from waits import REPLY_WAIT_S, newest_within

from crane_hil.emulator.dynpick_can import DynPickCanEmulator
from crane_hil.errors import ConfigError, PortError, SensorTimeoutError
from crane_hil.transport.dynpick.can import DynPickCanSensor, parse_channel_spec
from crane_hil.transport.registry import create_force_sensor

PERIOD = 0.02  # s; deadline = 2 periods (the timeout test)
SLACK = 0.02  # s of scheduling slack (realtime tests only)


@pytest.fixture
def plant():
    return WrenchPlant()


@pytest.fixture
def emulator(plant):
    emu = DynPickCanEmulator(plant, channel=f"ft-{uuid.uuid4().hex}", noise_counts=1.0, seed=4)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def sensor(emulator):
    # the emulator answers from a thread of this process: a functional read waits as long as a
    # late frame can take (tests/waits.py); the timeout test sets its own
    s = DynPickCanSensor(emulator.channel_spec, timeout=REPLY_WAIT_S)
    s.open()
    yield s
    s.close()


def test_tared_unloaded_reading_is_within_the_noise(sensor, emulator):
    sensor.tare(100)
    assert np.all(np.abs(sensor.zero_counts - emulator.element.offset) < 0.5)
    bound = 5.0 / sensor.sensitivity
    for _ in range(20):
        sample = sensor.read()
        assert np.all(np.abs(np.concatenate([sample.force, sample.torque])) < bound)


def test_counts_convert_to_the_plant_wrench_within_one_count(plant):
    with (
        DynPickCanEmulator(plant, channel=uuid.uuid4().hex, noise_counts=0.0) as emu,
        DynPickCanSensor(emu.channel_spec, timeout=REPLY_WAIT_S) as sensor,
    ):
        sensor.tare(5)
        plant.wrench[:] = [-3.0, 0.4, -25.0, 0.2, 0.05, -0.3]
        sample = sensor.read()
        one_count = 1.0 / sensor.sensitivity
        assert np.all(np.abs(sample.force - plant.wrench[:3]) <= one_count[:3])
        assert np.all(np.abs(sample.torque - plant.wrench[3:]) <= one_count[3:])
        assert sample.t <= time.monotonic()


@pytest.mark.realtime  # the deadline of a read is two loop periods of wall time
def test_silent_sensor_times_out_within_two_periods(sensor, emulator):
    sensor.timeout = 2 * PERIOD
    sensor.read()
    emulator.inject("silent")
    start = time.monotonic()
    with pytest.raises(SensorTimeoutError, match=emulator.channel_spec):
        sensor.read()
    elapsed = time.monotonic() - start
    assert 2 * PERIOD - 0.002 <= elapsed <= 2 * PERIOD + SLACK
    emulator.clear_faults()
    sensor.read()


def test_saturated_axis_is_flagged(sensor, emulator):
    emulator.inject("saturate", axis=0, level="low")
    sample = sensor.read()
    assert sample.saturated == (True, False, False, False, False, False)


def test_garbled_frame_is_counted_and_the_sample_dropped(sensor, emulator):
    sensor.tare(10)
    emulator.inject("garble", count=1)
    with pytest.raises(SensorTimeoutError):
        sensor.read()
    assert sensor.malformed_frames >= 1
    sample = sensor.read()  # the next request is answered cleanly
    assert np.all(np.abs(sample.force) < 5.0 / sensor.sensitivity[:3])


def test_requests_use_explicit_standard_ids(sensor, emulator):
    sniffer = can.Bus(interface="virtual", channel=emulator.channel, ignore_config=True)
    try:
        sensor.read()
        seen = [sniffer.recv(0.1) for _ in range(3)]
    finally:
        sniffer.shutdown()
    request = next(m for m in seen if m is not None and m.arbitration_id == 0x064)
    assert request.is_extended_id is False and bytes(request.data) == b"R"
    assert {m.arbitration_id for m in seen if m is not None} == {0x064, 0x001, 0x002}
    assert sensor.can_filters[0] == {"can_id": 0x001, "can_mask": 0x7FF, "extended": False}


def test_hardware_zero(sensor, emulator):
    sensor.hardware_zero()
    sample = sensor.read()
    assert emulator.zero_requests == 3
    assert np.all(np.abs(np.asarray(sample.raw) - 8192) <= 5)


@pytest.mark.parametrize("spec", ["can0", ":can0", "socketcan:", "nosuch:can0"])
def test_bad_channel_spec_says_the_allowed_form(spec):
    with pytest.raises(ConfigError, match="INTERFACE:CHANNEL|unknown"):
        DynPickCanSensor(spec)


def test_spec_splits_on_the_first_colon():
    assert parse_channel_spec("slcan:/dev/ttyACM0@115200") == ("slcan", "/dev/ttyACM0@115200")
    assert parse_channel_spec("pcan:PCAN_USBBUS1") == ("pcan", "PCAN_USBBUS1")


def test_unopenable_bus_is_a_port_error_naming_it():
    sensor = DynPickCanSensor("socketcan:crane-no-such-can9")
    with pytest.raises(PortError, match="socketcan:crane-no-such-can9"):
        sensor.open()
    sensor.close()


def test_registered_as_dynpick_can(emulator):
    sensor = create_force_sensor(
        "dynpick-can", channel_spec=emulator.channel_spec, timeout=REPLY_WAIT_S
    )
    with sensor:
        assert sensor.name == "dynpick-can"
        sensor.read()


def test_read_newest_never_waits_and_keeps_one_request_outstanding(sensor, emulator):
    """The loop's read: the first call only asks (None); the reply is taken by a later call,
    which asks again at once, so each sample costs the device exactly one request."""
    sensor.tare(5)
    before = emulator.requests
    assert sensor.read_newest() is None  # asked now; the reply cannot be in yet
    for k in range(1, 6):
        sample = newest_within(sensor, REPLY_WAIT_S)
        assert np.all(np.abs(sample.force) < 5.0 / sensor.sensitivity[:3])
        # the one answered, plus the next (counted once the emulator's thread has taken it)
        assert _wait_for(lambda k=k: emulator.requests - before >= k + 1)
        assert emulator.requests - before == k + 1
    assert sensor.timeouts == 0


def test_read_newest_takes_the_reply_to_the_previous_request(sensor, emulator, plant):
    """A tick takes what the device measured when the previous tick asked, not later."""
    sensor.tare(5)
    sniffer = can.Bus(interface="virtual", channel=emulator.channel, ignore_config=True)
    try:
        assert sensor.read_newest() is None  # asks
        responses = set()
        deadline = time.monotonic() + REPLY_WAIT_S
        while responses != {0x001, 0x002} and time.monotonic() < deadline:
            frame = sniffer.recv(0.01)
            if frame is not None and frame.arbitration_id != 0x064:
                responses.add(frame.arbitration_id)
        assert responses == {0x001, 0x002}  # the reply is on the bus, unloaded
    finally:
        sniffer.shutdown()
    plant.wrench[:] = [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]
    sample = newest_within(sensor, REPLY_WAIT_S)
    assert sample is not None and abs(sample.force[2]) < 1.0
    loaded = newest_within(sensor, REPLY_WAIT_S)  # asked after the load came
    assert loaded is not None and abs(loaded.force[2] + 20.0) < 1.0


def test_read_newest_asks_again_after_an_unanswered_request(sensor, emulator):
    sensor.timeout = 2 * PERIOD
    sensor.tare(5)
    emulator.inject("silent")
    before = emulator.requests  # the tare's, all answered
    assert sensor.read_newest() is None
    assert _wait_for(lambda: emulator.requests == before + 1)
    time.sleep(2 * PERIOD + 0.005)  # longer than the timeout: that request is overdue
    assert sensor.read_newest() is None
    assert sensor.timeouts == 1
    assert _wait_for(lambda: emulator.requests == before + 2)  # and asked again
    emulator.clear_faults()
    newest_within(sensor, REPLY_WAIT_S + 2 * PERIOD)


def _wait_for(condition, wait_s: float = REPLY_WAIT_S) -> bool:
    deadline = time.monotonic() + wait_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def test_request_mode_read_newest_waits_for_its_own_reply(emulator, plant):
    with DynPickCanSensor(emulator.channel_spec, timeout=REPLY_WAIT_S, mode="request") as sensor:
        sensor.tare(5)
        plant.wrench[:] = [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]
        sample = sensor.read_newest()  # the stepped runs' read: never None
        assert sample is not None and abs(sample.force[2] + 20.0) < 1.0


def test_unknown_mode_names_the_allowed_ones():
    with pytest.raises(ConfigError, match="allowed: pipelined, request"):
        DynPickCanSensor("virtual:x", mode="stream")

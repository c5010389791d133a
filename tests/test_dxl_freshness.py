"""A late reply is never taken for the present one: the Realtime Tick in the state block
(crane_hil/transport/dynamixel/freshness.py), against a scripted port and in closed form."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from crane_hil.emulator.protocol2 import build_fast_sync_status
from crane_hil.errors import BusLateError
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.transport.dynamixel.bus import BoundedPortHandler, DynamixelArmBus
from crane_hil.transport.dynamixel.freshness import TICK_WRAP_MS, ReplyClock

ARM = load_arm_profile("crane_x7")


def test_a_reply_taken_before_its_request_is_stale_and_leaves_the_offsets_alone():
    clock = ReplyClock(2)
    assert clock.stale_by_ms(1000.0, 1000.5, [100, 200]) <= 0  # learns the offsets
    assert clock.stale_by_ms(1010.0, 1010.5, [110, 210]) <= 0  # 10 ms later, fresh
    # sent at 1020, arrives at 1020.5 with data of 1010 (the late answer to the last request)
    # 10 ms older than the freshest, less the 0.5 ms round trip and the tick's 1 ms
    assert clock.stale_by_ms(1020.0, 1020.5, [110, 220]) == pytest.approx(8.5, abs=0.01)
    assert clock.stale_by_ms(1030.0, 1030.5, [130, 230]) <= 0  # fresh again: not corrupted


def test_a_slow_fresh_reply_is_not_stale_and_the_tick_wraps():
    clock = ReplyClock(1)
    clock.stale_by_ms(0.0, 0.3, [TICK_WRAP_MS - 5])
    assert clock.stale_by_ms(10.0, 18.0, [TICK_WRAP_MS - 5 + 10 - TICK_WRAP_MS]) <= 0  # 8 ms trip
    assert clock.stale_by_ms(60_000.0, 60_000.3, [(TICK_WRAP_MS - 5 + 60_000) % TICK_WRAP_MS]) <= 0


def test_a_motor_clock_100_ppm_slow_does_not_look_stale_after_an_hour():
    clock = ReplyClock(1)
    for k in range(3600):
        t = k * 1000.0
        tick = int(t * (1 - 1e-4)) % TICK_WRAP_MS
        assert clock.stale_by_ms(t, t + 0.5, [tick]) <= 0, k


class _LateSerial:
    """A serial port whose motors answer each Fast Sync Read with their tick as given by
    ``ticks()`` (ms, read when the request is written), at once."""

    def __init__(self, ticks) -> None:
        self.ticks, self.buffer, self.is_open = ticks, b"", True

    def reply(self, tick: int) -> bytes:
        return build_fast_sync_status(
            [(i, 0, struct.pack("<H4xhii", tick % TICK_WRAP_MS, 0, 0, 2048)) for i in ARM.ids],
            stuff=True)

    def read(self, n: int) -> bytes:
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def write(self, packet) -> int:
        if len(packet) > 7 and packet[7] == 0x8A:
            self.buffer = self.reply(self.ticks())
        return len(packet)

    def reset_input_buffer(self) -> None:
        self.buffer = b""

    def close(self) -> None:
        self.is_open = False


def _bus(serial) -> DynamixelArmBus:
    bus = DynamixelArmBus("scripted", fast_sync_read=True, period=0.002)
    port = BoundedPortHandler("scripted", margin_ms=50.0)
    port.ser, port.is_open = serial, True
    port.tx_time_per_byte = 10_000.0 / bus.baud
    bus._port, bus._opened, bus._fast, bus._next_poll = port, True, True, float("inf")
    return bus


def test_the_driver_refuses_the_late_answer_to_an_earlier_request():
    now_ms = lambda: int(time.monotonic() * 1000.0)  # noqa: E731 - the motors' clock
    lag = [0]
    bus = _bus(_LateSerial(lambda: now_ms() - lag[0]))
    bus.read_state()
    time.sleep(0.01)
    bus.read_state()  # fresh: accepted
    lag[0] = 20  # from now on each reply carries data 20 ms old
    with pytest.raises(BusLateError, match="earlier request.*latency timer"):
        bus.read_state()
    assert bus.stats["stale_replies"] >= 1
    with pytest.raises(Exception, match="last read_state failed"):
        bus.write_currents(np.zeros(7))  # nothing is written on a stale state
    lag[0] = 0
    bus.read_state()  # the bus is in time again


def test_a_late_answer_ahead_of_the_fresh_one_is_skipped_within_the_same_read():
    """The late answer to an earlier request arrives first, this request's own right behind it
    (replies come in order): the read skips the first and takes the second, in one attempt,
    instead of failing the tick (a new request would flush the fresh answer with the port)."""
    now_ms = lambda: int(time.monotonic() * 1000.0)  # noqa: E731 - the motors' clock
    serial = _LateSerial(now_ms)
    bus = _bus(serial)
    bus.read_state()
    time.sleep(0.01)
    bus.read_state()
    position_counts = [2048]

    def late_then_fresh(packet):
        n = len(packet)
        if n > 7 and packet[7] == 0x8A:
            fresh = build_fast_sync_status(
                [(i, 0, struct.pack("<H4xhii", now_ms() % TICK_WRAP_MS, 0, 0, position_counts[0]))
                 for i in ARM.ids], stuff=True)
            serial.buffer = serial.reply(now_ms() - 20) + fresh  # 20 ms old, then fresh
        return n

    serial.write = late_then_fresh
    position_counts[0] = 3072  # only the fresh reply carries this position
    state = bus.read_state()
    assert bus.stats["stale_replies"] == 1 and bus.stats["read_retries"] == 0
    assert np.allclose(state.q, ARM.counts_to_q([3072] * 7))


def test_a_fresh_reply_slower_than_the_period_is_late_in_the_loop_but_taken_in_a_stop():
    serial = _LateSerial(lambda: int(time.monotonic() * 1000.0))
    bus = _bus(serial)
    bus.read_state()
    write = serial.write

    def slow(packet):  # the motors answer 5 ms late, fresh
        n = write(packet)
        time.sleep(0.005)
        return n

    serial.write = slow
    with pytest.raises(BusLateError, match="one control period"):
        bus.read_state()
    with bus.patient():
        bus.read_state()

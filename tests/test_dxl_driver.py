"""The Dynamixel driver over dynamixel-sdk, against the emulator on a pty (MuJoCo plant)."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
from contract_arm_bus import ArmBusContract, BackendHandle
from test_dxl_plant import DecoupledPlant
from waits import REPLY_WAIT_MS, REPLY_WAIT_S, SILENCE_WAIT_MS

from crane_hil.emulator.dxl_bus import DynamixelBusEmulator
from crane_hil.errors import (
    ConfigError,
    MotorModelMismatchError,
    PortError,
    StaleStateError,
    WatchdogTrippedError,
)
from crane_hil.profiles.motors import load_arm_profile
from crane_hil.transport import create_arm_bus
from crane_hil.transport.dynamixel.bus import DynamixelArmBus

ARM = load_arm_profile("crane_x7")
#: the emulator answers from a thread of this process: every transaction waits as long as a late
#: reply can take (tests/waits.py), and the period holds the driver's two read attempts
LOOSE = {"timeout_margin_ms": REPLY_WAIT_MS, "config_timeout_ms": REPLY_WAIT_MS,
         "period": 2.4 * REPLY_WAIT_S}


def _truth(emulator):
    motors = [emulator.motors[i] for i in ARM.ids]

    def goal_currents():
        return ARM.counts_to_current([m.value("goal_current") for m in motors])

    def q_true():
        with emulator.plant.lock:
            return emulator.plant.joint_positions()

    return dict(torque_on=lambda: [m.torque_on for m in motors], goal_currents=goal_currents,
                q_true=q_true)


def _mujoco_plant():
    from crane_hil.sim.plant import MujocoClampPlant

    return MujocoClampPlant()


@pytest.fixture
def emulator():
    emu = DynamixelBusEmulator(_mujoco_plant())
    emu.start()
    yield emu
    emu.stop()
    assert emu.error is None


class TestDynamixelOnEmulator(ArmBusContract):
    @pytest.fixture(params=["fast", "sync", "fast-spin"])
    def backend(self, request, emulator):
        bus = DynamixelArmBus(emulator.path, fast_sync_read=request.param.startswith("fast"),
                              wait="spin" if request.param.endswith("spin") else "block", **LOOSE)
        yield BackendHandle(bus=bus, period=LOOSE["period"],
                            drop_next_reads=lambda n: emulator.inject("drop", dxl_id=2, count=n),
                            hardware_error=lambda joint, bits: emulator.inject(
                                "hwerror", dxl_id=ARM.ids[joint], bits=bits),
                            **_truth(emulator))
        bus.close()


def test_registry_creates_the_driver(emulator):
    bus = create_arm_bus("dynamixel", port=emulator.path, **LOOSE)
    assert isinstance(bus, DynamixelArmBus)


def test_safe_start_order_and_watchdog(emulator):
    with DynamixelArmBus(emulator.path, **LOOSE) as bus:
        assert bus.uses_fast_sync_read
        assert bus.firmware_versions == {i: 48 for i in ARM.ids}
        for dxl_id in ARM.ids:
            log = [(addr, data) for _, i, addr, data in emulator.write_log if i == dxl_id]
            order = [addr for addr, _ in log]
            mode_at = order.index(11)
            assert log[mode_at][1] == b"\x00"
            goal_writes = [k for k, a in enumerate(order) if a == 102]
            assert goal_writes and goal_writes[-1] > mode_at       # goal 0 after the mode change
            assert order.index(64) < mode_at                        # torque off first
            motor = emulator.motors[dxl_id]
            assert motor.value("operating_mode") == 0
            assert motor.value("goal_current") == 0
            assert motor.value("return_delay_time") == 0
            assert motor.value("bus_watchdog") == 5                 # 100 ms armed
            assert not motor.torque_on
        bus.read_state()
        assert not any(m.torque_on for m in emulator.motors.values())
        bus.enable_torque()
        assert all(m.torque_on for m in emulator.motors.values())
    assert all(m.value("bus_watchdog") == 0 for m in emulator.motors.values())


def test_model_mismatch_names_id_expected_and_found(emulator):
    emulator.motors[3].mem[0:2] = (1020).to_bytes(2, "little")
    with pytest.raises(MotorModelMismatchError,
                       match=r"ID 3 \(J2\): expected model 1120 \(XM540-W270\), found 1020 "
                             r"\(XM430-W350\)"):
        DynamixelArmBus(emulator.path, **LOOSE).open()


def test_bad_port_is_port_error():
    with pytest.raises(PortError, match="/dev/does-not-exist"):
        DynamixelArmBus("/dev/does-not-exist").open()


def test_stuffed_fast_sync_read_is_decoded():
    """A stuffed Fast Sync Read reply (current -1, velocity -3) decodes; the bare SDK cannot."""
    plant = DecoupledPlant(damping=1e-9)
    with DynamixelBusEmulator(plant, lockstep=True) as emu:
        # lock-step: the emulator's Realtime Tick runs on plant time, not the wall clock
        bus = DynamixelArmBus(emu.path, fast_sync_read=True, check_replies=False, **LOOSE)
        with bus:
            bus.read_state()
            bus.enable_torque()
            bus.write_currents(np.full(7, -0.00269))
            with plant.lock:
                plant._dq[:] = -3 * ARM.joints[0].motor.velocity_unit_rad_s
                plant._tau[:] = 0.0
            state = bus.read_state()
        assert state.current == pytest.approx(np.full(7, -0.00269))
        assert state.dq == pytest.approx(np.full(7, -3 * ARM.joints[0].motor.velocity_unit_rad_s))
        assert emu.stats["dropped"] == 0


@pytest.mark.realtime  # the policy: an Alert is seen within 50 ms on the bus (20 ms polls)
def test_alert_is_seen_within_50_ms(emulator):
    with DynamixelArmBus(emulator.path, period=0.002, timeout_margin_ms=REPLY_WAIT_MS,
                         config_timeout_ms=REPLY_WAIT_MS) as bus:
        bus.read_state()
        bus.enable_torque()
        emulator.inject("hwerror", dxl_id=5, bits=0x20)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.2:
            state = bus.read_state()
            bus.write_currents(np.zeros(7))
            if state.hardware_error[3]:
                break
            time.sleep(0.002)
        assert state.hardware_error == (0, 0, 0, 0x20, 0, 0, 0)
        assert time.monotonic() - t0 < 0.05


def test_voltage_and_temperature_are_filled_round_robin(emulator):
    with DynamixelArmBus(emulator.path, error_poll_period=0.0, **LOOSE) as bus:
        states = [bus.read_state() for _ in range(4)]
    filled = [s for s in states if np.all(np.isfinite(s.input_voltage))]
    assert filled and filled[0].input_voltage == pytest.approx(np.full(7, 12.0))
    assert filled[0].temperature == pytest.approx(np.full(7, 35.0))


def test_watchdog_trip_is_reported_and_close_clears_it(emulator):
    bus = DynamixelArmBus(emulator.path, error_poll_period=0.0, watchdog_ms=40, **LOOSE)
    with bus:
        bus.read_state()
        bus.enable_torque()
        time.sleep(0.15)                 # the host goes silent longer than 40 ms
        with pytest.raises(WatchdogTrippedError, match="Bus Watchdog tripped"):
            for _ in range(4):
                bus.read_state()
        with pytest.raises(WatchdogTrippedError):
            bus.write_currents(np.zeros(7))
    for motor in emulator.motors.values():
        assert motor.value("bus_watchdog") == 0 and not motor.torque_on


def test_reboot_refuses_a_motor_without_a_hardware_error_before_writing(emulator):
    """The driver itself never reboots a healthy motor (its torque would go off and its joint
    drop): refused with nothing sent; a motor in error is rebooted and comes back clean."""
    bus = DynamixelArmBus(emulator.path, **LOOSE)
    with bus:
        bus.enable_torque()
        emulator.write_log.clear()
        with pytest.raises(ConfigError, match="ID 3 .*no hardware error.*nothing was sent"):
            bus.reboot(3)
        assert list(emulator.write_log) == [] and emulator.motors[3].torque_on
        emulator.motors[6].raise_hardware_error(0x20)
        outcome = bus.reboot(6)
        assert outcome.answered and outcome.hardware_error == 0
        assert [(i, a) for _, i, a, _ in emulator.write_log] == [(6, -1)]
        assert all(emulator.motors[i].torque_on for i in ARM.ids if i != 6)


def test_stale_error_class(emulator):
    with DynamixelArmBus(emulator.path, **LOOSE) as bus:
        bus.read_state()
        emulator.inject("drop", dxl_id=2, count=2)
        with pytest.raises(Exception):  # noqa: B017 - the timeout itself is tested in the contract
            bus.read_state()
        with pytest.raises(StaleStateError, match="last read_state failed"):
            bus.write_currents(np.zeros(7))


def test_close_survives_a_vanished_device(emulator):
    bus = DynamixelArmBus(emulator.path, **{**LOOSE, "config_timeout_ms": SILENCE_WAIT_MS})
    bus.open()
    emulator.inject("drop", count=float("inf"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bus.close()
    assert not bus.is_open


def test_close_says_once_when_the_motors_did_not_confirm_the_stop(emulator, caplog):
    """A port gone before close (the emulator's pty closed): one warning line that names each
    failed step and its reason once (not once per motor and step), and ``close_confirmed`` is
    False so the run does not report the motors as stopped. A close the motors answer confirms."""
    bus = DynamixelArmBus(emulator.path, **LOOSE)
    bus.open()
    bus.enable_torque()
    bus.close()
    assert bus.close_confirmed
    assert not any(m.torque_on for m in emulator.motors.values())
    bus = DynamixelArmBus(emulator.path, **LOOSE)
    bus.open()
    bus.read_state()
    emulator.stop()
    with caplog.at_level("WARNING", logger="crane_hil.transport.dynamixel.bus"):
        bus.close()
    assert not bus.is_open and not bus.close_confirmed
    lines = [r.getMessage() for r in caplog.records if "close" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "did not confirm the stop" in lines[0]
    assert all(step in lines[0] for step in ("goal current 0", "torque off", "watchdog cleared"))
    # a reason at most once per step (it was once per motor and step: 15 times)
    assert 1 <= lines[0].count("port failed") <= 3


def test_a_device_that_goes_away_mid_run_is_a_port_error(emulator):
    """The far end of the port closes (a USB adapter pulled; here the emulator's pty): the next
    read is a PortError naming the port, not a timeout retried until the state is too old."""
    port = emulator.path
    bus = DynamixelArmBus(port, **LOOSE)
    with bus:
        bus.read_state()
        emulator.stop()
        with pytest.raises(PortError, match=port):
            bus.read_state()


def test_return_delay_time_failure_only_warns(emulator):
    emulator.motors[4].write(64, b"\x01")     # torque on: EEPROM locked ...
    emulator.motors[4].write(9, b"\x00")
    # ... the driver switches torque off first, so RDT can be written: nothing to warn
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with DynamixelArmBus(emulator.path, **LOOSE) as bus:
            bus.read_state()


def test_ctrl_c_inside_a_transaction_does_not_block_close(emulator):
    """A KeyboardInterrupt in the SDK's receive loop used to leave the port 'in use': every
    later transaction answered COMM_PORT_BUSY and close() sent nothing (torque stayed on)."""
    bus = DynamixelArmBus(emulator.path, **LOOSE)
    bus.open()
    bus.read_state()
    bus.write_currents(np.full(7, 0.05))
    bus.enable_torque()
    original = bus._port.readPort

    def interrupted(length):
        raise KeyboardInterrupt

    bus._port.readPort = interrupted
    with pytest.raises(KeyboardInterrupt):
        bus.read_state()
    bus._port.readPort = original
    bus.close()
    assert [m.torque_on for m in emulator.motors.values()] == [False] * 7
    assert [m.value("goal_current") for m in emulator.motors.values()] == [0] * 7


def test_reads_wait_in_select_not_in_a_spin(emulator):
    """While a reply is awaited the driver sleeps: a 20 ms delayed reply costs ~no CPU."""
    bus = DynamixelArmBus(emulator.path, **LOOSE)
    bus.open()
    emulator.inject("delay", ms=20, count=5)
    cpu, wall = time.process_time(), time.perf_counter()
    for _ in range(5):
        bus.read_state()
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    bus.close()
    assert wall >= 0.1 and cpu < 0.3 * wall


@pytest.mark.parametrize("wait", ["block", "spin"])
def test_a_spinning_driver_polls_the_port_and_a_blocking_one_sleeps_in_select(emulator, monkeypatch,
                                                                               wait):
    """loop.bus_wait: "spin" takes a delayed reply by polling the port, as dynamixel-sdk does,
    and never sleeps in select; "block" (the default) waits for it in select."""
    import select

    from crane_hil.transport.dynamixel import bus as driver

    bus = DynamixelArmBus(emulator.path, wait=wait, **LOOSE)
    bus.open()
    fd, waits, real_select = bus._port.ser.fd, [], select.select

    def counted(readable, *args):  # the emulator, in this process, selects too: its own fds
        if readable == [fd]:
            waits.append(args)
        return real_select(readable, *args)

    monkeypatch.setattr(driver.select, "select", counted)
    emulator.inject("delay", ms=5, count=3)
    states = [bus.read_state() for _ in range(3)]
    monkeypatch.undo()
    bus.close()
    assert all(np.isfinite(s.q).all() for s in states)
    assert (len(waits) == 0) == (wait == "spin")


def test_the_wait_is_block_or_spin():
    with pytest.raises(ConfigError, match=r"wait='poll'; allowed: 'block', 'spin'"):
        DynamixelArmBus("/dev/null", wait="poll")


def test_pty_ports_get_a_period_based_timeout_margin(emulator):
    from crane_hil.transport.dynamixel.bus import SERIAL_MARGIN_MS, is_pseudo_terminal, loop_margin_ms

    assert is_pseudo_terminal(emulator.path) and not is_pseudo_terminal("/dev/null")
    assert loop_margin_ms(emulator.path, 0.002) == pytest.approx(4.0)
    assert loop_margin_ms("/dev/ttyUSB-none", 0.002) == SERIAL_MARGIN_MS


def test_guard_maps_only_transport_errors(emulator):
    """A port failure becomes PortError keeping its cause; a TypeError is a bug and stays one."""
    import termios

    with DynamixelArmBus(emulator.path, **LOOSE) as bus:

        def fails(exc):
            def call(port):
                raise exc
            return call

        for exc in (OSError(5, "Input/output error"), termios.error(5, "gone")):
            with pytest.raises(PortError) as info:
                bus._guard(fails(exc))
            assert info.value.__cause__ is exc
        with pytest.raises(TypeError, match="a bug"):
            bus._guard(fails(TypeError("a bug")))
        assert bus._port.is_using is False  # the SDK's busy flag is cleared either way
        bus.read_state()  # and the port still works


def test_short_status_packet_is_a_corrupt_reply_not_a_crash(emulator):
    """A Sync Read status packet with fewer data bytes than asked for (a garbled length that
    still passed its CRC) is a failed read the timing policy can retry, not a struct.error."""
    with DynamixelArmBus(emulator.path, fast_sync_read=False, **LOOSE) as bus:
        real = bus._ph.readRx

        def short(port, dxl_id, length):
            data, comm, error = real(port, dxl_id, length)
            return data[:-1], comm, error

        bus._ph.readRx = short
        try:
            comm, rows = bus._sync_read(bus._state.address, bus._state.length, False)
        finally:
            bus._ph.readRx = real
        assert rows is None and comm != 0
        bus.read_state()  # the next read is whole again



class _AnsweringSerial:
    """A serial port whose device answers every Fast Sync Read at once with ``reply``."""

    def __init__(self, reply: bytes) -> None:
        self.reply, self.buffer, self.is_open = reply, b"", True

    def read(self, n: int) -> bytes:
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def write(self, packet) -> int:
        if len(packet) > 7 and packet[7] == 0x8A:  # Fast Sync Read
            self.buffer = self.reply
        return len(packet)

    def reset_input_buffer(self) -> None:
        self.buffer = b""

    def close(self) -> None:
        self.is_open = False


def test_state_is_the_profiles_conversion_of_the_reply_bit_for_bit():
    """read_state converts the counts on its own (one array operation per tick); the numbers must
    be ArmProfile's counts_to_q / _dq / _current of the reply's counts, exactly."""
    import struct

    from crane_hil.emulator.protocol2 import build_fast_sync_status
    from crane_hil.transport.dynamixel.bus import BoundedPortHandler

    arm = load_arm_profile("crane_x7")
    rng = np.random.default_rng(3)
    pos, vel, cur = (rng.integers(lo, hi, 7).tolist() for lo, hi in
                     ((0, 4096), (-300, 300), (-1200, 1200)))
    reply = build_fast_sync_status(
        [(i, 0, struct.pack("<H4xhii", 100, c, v, p)) for i, c, v, p in  # tick 100, skipped 4
         zip(arm.ids, cur, vel, pos, strict=True)],
        stuff=True)
    bus = DynamixelArmBus("answering", fast_sync_read=True)
    port = BoundedPortHandler("answering", margin_ms=REPLY_WAIT_MS)
    port.ser, port.is_open = _AnsweringSerial(reply), True
    port.tx_time_per_byte = 10_000.0 / bus.baud
    bus._port, bus._opened, bus._fast, bus._next_poll = port, True, True, float("inf")
    state = bus.read_state()
    np.testing.assert_array_equal(state.q, arm.counts_to_q(pos))
    np.testing.assert_array_equal(state.dq, arm.counts_to_dq(vel))
    np.testing.assert_array_equal(state.current, arm.counts_to_current(cur))

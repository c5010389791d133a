"""The emulated motors, exercised through dynamixel-sdk itself on the pty (facts sec. 6)."""

from __future__ import annotations

import time

import dynamixel_sdk as sdk
import numpy as np
import pytest
from test_dxl_plant import DecoupledPlant
from waits import REPLY_WAIT_MS, REPLY_WAIT_S, SILENCE_WAIT_MS

from crane_hil.emulator.dxl_bus import DynamixelBusEmulator, Fault, parse_fault
from crane_hil.errors import ConfigError
from crane_hil.transport.dynamixel.bus import BoundedPortHandler

IDS = (2, 3, 4, 5, 6, 7, 8)
OK = sdk.COMM_SUCCESS


@pytest.fixture
def emu_factory():
    made = []

    def make(**options):
        plant = options.pop("plant", None) or DecoupledPlant()
        emulator = DynamixelBusEmulator(plant, **options)
        path = emulator.start()
        # the emulator answers from a thread of this process; BoundedPortHandler waits in select,
        # leaving it the interpreter, and for as long as a late reply can take (tests/waits.py)
        port = BoundedPortHandler(path, margin_ms=REPLY_WAIT_MS)
        assert port.openPort() and port.setBaudRate(3_000_000)
        made.append((emulator, port))
        return emulator, port, sdk.PacketHandler(2.0)

    yield make
    for emulator, port in made:
        port.closePort()
        emulator.stop()
        assert emulator.error is None


@pytest.fixture
def emu(emu_factory):
    return emu_factory()


def test_ping_models_and_firmware(emu):
    emulator, port, ph = emu
    models = {i: ph.ping(port, i)[:2] for i in IDS}
    assert models == {2: (1020, OK), 3: (1120, OK), **{i: (1020, OK) for i in IDS[2:]}}
    with port.margin(SILENCE_WAIT_MS):
        assert ph.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 3, 6) == (48, OK, 0)


def test_broadcast_ping_answers_in_id_order(emu):
    emulator, port, ph = emu
    found, comm = ph.broadcastPing(port)
    assert comm == OK and sorted(found) == list(IDS) and found[3][0] == 1120


def test_start_posture_and_signed_present_values(emu):
    emulator, port, ph = emu
    pos, comm, err = ph.read4ByteTxRx(port, 5, 132)
    assert (comm, err) == (OK, 0) and pos == 2048 - 1024  # J4 at -90 deg
    data, comm, _ = ph.readTxRx(port, 3, 126, 10)
    assert int.from_bytes(bytes(data[6:10]), "little", signed=True) == round(2048 - 20 / 360 * 4096)


def test_eeprom_locked_while_torque_on(emu):
    emulator, port, ph = emu
    assert ph.write1ByteTxRx(port, 2, 11, 0) == (OK, 0)
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (OK, 0)
    assert ph.write1ByteTxRx(port, 2, 11, 3) == (OK, 0x07)        # Access Error
    assert ph.write2ByteTxRx(port, 2, 38, 100) == (OK, 0x07)
    assert ph.read1ByteTxRx(port, 2, 11)[0] == 0
    assert ph.write1ByteTxRx(port, 2, 64, 0) == (OK, 0)
    assert ph.write1ByteTxRx(port, 2, 11, 3) == (OK, 0)


def test_mode_change_resets_goal_current_to_limit(emu):
    emulator, port, ph = emu
    assert ph.write2ByteTxRx(port, 3, 102, 0) == (OK, 0)
    assert ph.write1ByteTxRx(port, 3, 11, 0) == (OK, 0)
    assert ph.read2ByteTxRx(port, 3, 102)[0] == 2047              # XM540 Current Limit
    assert ph.write1ByteTxRx(port, 4, 11, 0) == (OK, 0)
    assert ph.read2ByteTxRx(port, 4, 102)[0] == 1193


def test_goal_current_clamped_with_data_limit_error(emu):
    emulator, port, ph = emu
    assert ph.write2ByteTxRx(port, 2, 102, 1500) == (OK, 0x06)
    assert ph.read2ByteTxRx(port, 2, 102)[0] == 1193
    assert ph.write2ByteTxRx(port, 2, 102, (-5000) & 0xFFFF) == (OK, 0x06)
    assert ph.read2ByteTxRx(port, 2, 102)[0] == (-1193) & 0xFFFF
    assert ph.write2ByteTxRx(port, 2, 102, 100) == (OK, 0)
    # lowering Current Limit pulls the goal inside it
    assert ph.write2ByteTxRx(port, 2, 38, 50) == (OK, 0)
    assert ph.read2ByteTxRx(port, 2, 102)[0] == 50


def test_access_and_length_errors(emu):
    emulator, port, ph = emu
    assert ph.write2ByteTxRx(port, 2, 132, 0)[1] == 0x07         # read-only
    assert ph.write1ByteTxRx(port, 2, 14, 0)[1] == 0x07          # undefined address
    assert ph.write2ByteTxRx(port, 2, 116, 0)[1] == 0x05         # half of a 4-byte item
    assert ph.write1ByteTxRx(port, 2, 64, 2)[1] == 0x04          # out of range
    assert ph.readTxRx(port, 2, 660, 10)[2] == 0x07              # past the table


def test_status_return_level(emu):
    emulator, port, ph = emu
    ph.write1ByteTxOnly(port, 4, 68, 1)                           # SRL 1: ping and read only
    assert ph.read1ByteTxRx(port, 4, 68) == (1, OK, 0)
    with port.margin(SILENCE_WAIT_MS):
        assert ph.write1ByteTxRx(port, 4, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 4, 65)[0] == 1                  # the write was applied
    ph.write1ByteTxOnly(port, 4, 68, 0)
    with port.margin(SILENCE_WAIT_MS):
        assert ph.read1ByteTxRx(port, 4, 68)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 4)[1] == OK                              # ping is always answered


def test_realtime_tick_counts_ms_and_wraps(emu):
    emulator, port, ph = emu
    before = time.monotonic()
    t1, _, _ = ph.read2ByteTxRx(port, 2, 120)
    time.sleep(0.05)
    t2, _, _ = ph.read2ByteTxRx(port, 2, 120)
    after = time.monotonic()
    # the motor clock runs on the wall clock: at least the 50 ms between the two requests (less
    # a count of rounding each), at most the time from sending the first to getting the second
    assert 48 <= (t2 - t1) % 32768 <= (after - before) * 1e3 + 2
    motor = emulator.motors[2]
    motor.update_clock(motor.tick_origin + 32.768 + 0.005)
    assert motor.value("realtime_tick") == 5


def test_bus_watchdog_trips_stops_and_clears(emu):
    emulator, port, ph = emu
    assert ph.write1ByteTxRx(port, 6, 11, 0) == (OK, 0)
    assert ph.write2ByteTxRx(port, 6, 102, 200) == (OK, 0)
    assert ph.write1ByteTxRx(port, 6, 98, 2) == (OK, 0)           # 40 ms
    time.sleep(0.1)                                               # torque off: never trips
    assert ph.read1ByteTxRx(port, 6, 98)[0] == 2
    assert ph.write1ByteTxRx(port, 6, 98, 0) == (OK, 0)
    assert ph.write1ByteTxRx(port, 6, 64, 1) == (OK, 0)
    assert emulator.joint_torques[4] == pytest.approx(200 * 0.00269 * 1.783)
    assert ph.write1ByteTxRx(port, 6, 98, 2) == (OK, 0)
    time.sleep(0.1)
    assert ph.read1ByteTxRx(port, 6, 98)[0] == 0xFF              # tripped
    assert ph.read2ByteTxRx(port, 6, 102)[0] == 0
    assert emulator.joint_torques[4] == 0.0
    assert ph.write2ByteTxRx(port, 6, 102, 100) == (OK, 0x04)     # goals read-only
    assert ph.write1ByteTxRx(port, 6, 98, 3)[1] == 0x04           # only 0 clears
    assert ph.write1ByteTxRx(port, 6, 98, 0) == (OK, 0)
    assert ph.write2ByteTxRx(port, 6, 102, 100) == (OK, 0)
    assert ph.read1ByteTxRx(port, 6, 64)[0] == 1


def test_hardware_error_alert_torque_off_until_reboot(emu):
    emulator, port, ph = emu
    assert ph.write1ByteTxRx(port, 5, 64, 1) == (OK, 0)
    emulator.inject("hwerror", dxl_id=5, bits=0x20)
    time.sleep(0.01)
    value, comm, err = ph.read1ByteTxRx(port, 5, 70)
    assert (value, comm, err) == (0x20, OK, 0x80)
    assert ph.read1ByteTxRx(port, 5, 64)[0] == 0                  # overload is in Shutdown (52)
    assert ph.ping(port, 5)[2] == 0x80                            # Alert in every status
    assert ph.write1ByteTxRx(port, 5, 64, 1) == (OK, 0x81)        # Result Fail + Alert
    assert ph.reboot(port, 5) == (OK, 0x80)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 5, 70) == (0, OK, 0)
    assert ph.write1ByteTxRx(port, 5, 64, 1) == (OK, 0)


def test_a_hardware_error_whose_cause_persists_is_latched_again_by_a_reboot(emu):
    """persist=1: the cause stays (still too hot), so the reboot clears RAM and the error comes
    back at once; the other motors and a plain hwerror are untouched by the option."""
    emulator, port, ph = emu
    fault = parse_fault("hwerror:id=5,bits=0x04,persist=1")
    assert fault.persist and fault.describe() == "hwerror:id=5,bits=0x04,persist=1"
    emulator.inject(fault)
    emulator.inject("hwerror", dxl_id=6, bits=0x20)
    time.sleep(0.01)
    assert ph.reboot(port, 5) == (OK, 0x80)
    assert ph.reboot(port, 6) == (OK, 0x80)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 5, 70) == (0x04, OK, 0x80)      # back after the reboot
    assert ph.write1ByteTxRx(port, 5, 64, 1) == (OK, 0x81)        # still refuses torque
    assert ph.read1ByteTxRx(port, 6, 70) == (0, OK, 0)            # its cause went with it
    with pytest.raises(ConfigError, match="persist"):
        parse_fault("drop:id=3,persist=1")


def _sync_read(port, ph, fast, address=126, length=10):
    group = sdk.GroupSyncRead(port, ph, address, length)
    for i in IDS:
        group.addParam(i)
    comm = group.fastSyncRead() if fast else group.txRxPacket()
    return comm, group


@pytest.mark.parametrize("fast", [False, True])
def test_sync_read_and_sync_write(emu, fast):
    emulator, port, ph = emu
    for i in IDS:
        assert ph.write1ByteTxRx(port, i, 11, 0) == (OK, 0)
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for k, i in enumerate(IDS):
        write.addParam(i, list(((-10 * (k + 1)) & 0xFFFF).to_bytes(2, "little")))
    assert write.txPacket() == OK
    for i in IDS:
        assert ph.write1ByteTxRx(port, i, 64, 1) == (OK, 0)
    comm, group = _sync_read(port, ph, fast)
    assert comm == OK
    currents = [group.getData(i, 126, 2) for i in IDS]
    assert currents == [(-10 * (k + 1)) & 0xFFFF for k in range(7)]
    assert group.getData(5, 132, 4) >= 1000


def test_stuffed_fast_sync_read_breaks_the_sdk_unstuffed_does_not(emu_factory):
    """facts sec. 3.6: current -1 (FF FF) then velocity -3 (FD FF FF FF) needs stuffing."""
    for stuff, expect in ((True, sdk.COMM_RX_CORRUPT), (False, OK)):
        emulator, port, ph = emu_factory(stuff_replies=stuff)
        for i in IDS:
            ph.write1ByteTxRx(port, i, 11, 0)
            ph.write2ByteTxRx(port, i, 102, 0xFFFF)           # -1 count
            ph.write1ByteTxRx(port, i, 64, 1)
        with emulator.plant.lock:
            emulator.plant._dq[:] = -3 * 0.229 * 2 * np.pi / 60  # -3 velocity counts
            emulator.plant._tau[:] = 0
            emulator.plant.damping = 1e-9
        assert ph.read4ByteTxRx(port, 2, 128)[0] == 0xFFFFFFFD
        comm, group = _sync_read(port, ph, fast=True)
        assert comm == expect, (stuff, ph.getTxRxResult(comm))
        comm, group = _sync_read(port, ph, fast=False)               # normal reads un-stuff
        assert comm == OK and group.getData(2, 128, 4) == 0xFFFFFFFD


def test_bulk_read_and_bulk_write(emu):
    emulator, port, ph = emu
    write = sdk.GroupBulkWrite(port, ph)
    write.addParam(2, 65, 1, [1])
    write.addParam(3, 98, 1, [7])
    assert write.txPacket() == OK
    read = sdk.GroupBulkRead(port, ph)
    read.addParam(2, 65, 1)
    read.addParam(3, 98, 1)
    read.addParam(4, 0, 2)
    assert read.txRxPacket() == OK
    assert (read.getData(2, 65, 1), read.getData(3, 98, 1), read.getData(4, 0, 2)) == (1, 7, 1020)


def test_lockstep_advances_the_plant_by_one_period_per_goal_write(emu_factory):
    emulator, port, ph = emu_factory(lockstep=True, period=0.002)
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for i in IDS:
        write.addParam(i, [0, 0])
    t0 = emulator.plant.time
    for _ in range(3):
        ph.read4ByteTxRx(port, 2, 132)
    time.sleep(0.02)
    assert emulator.plant.time == t0
    for _ in range(5):
        assert write.txPacket() == OK
        ph.ping(port, 2)  # a round trip makes sure the write was handled
    assert emulator.plant.time == pytest.approx(t0 + 5 * 0.002)
    assert emulator.ticks == 5


def test_goal_current_times_kt_drives_the_plant(emu_factory):
    emulator, port, ph = emu_factory(lockstep=True, period=0.002)
    for i in IDS:
        ph.write1ByteTxRx(port, i, 11, 0)
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for i in IDS:
        write.addParam(i, [100, 0])
    write.txPacket()
    ph.ping(port, 2)
    assert emulator.joint_torques.tolist() == [0.0] * 7              # torque off
    for i in IDS:
        ph.write1ByteTxRx(port, i, 64, 1)
    write.txPacket()
    ph.ping(port, 2)
    expected = 100 * 0.00269 * np.array([1.783, 2.409, 1.783, 1.783, 1.783, 1.783, 1.783])
    assert emulator.joint_torques == pytest.approx(expected)
    assert ph.read2ByteTxRx(port, 3, 126)[0] == 100                  # present = commanded


def test_faults_drop_corrupt_delay(emu):
    emulator, port, ph = emu
    emulator.inject("drop", dxl_id=3, count=2)
    assert ph.ping(port, 2)[1] == OK
    with port.margin(SILENCE_WAIT_MS):
        assert ph.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
        assert ph.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 3)[1] == OK
    emulator.inject(Fault("corrupt", dxl_id=4))
    assert ph.ping(port, 4)[1] == sdk.COMM_RX_CORRUPT
    assert ph.ping(port, 4)[1] == OK
    emulator.inject("delay", ms=10)
    t = time.perf_counter()
    assert ph.ping(port, 2)[1] == OK
    assert time.perf_counter() - t >= 0.010
    assert emulator.stats["dropped"] == 2 and emulator.stats["corrupted"] == 1


def test_a_deaf_motor_misses_every_nth_write_and_answers_reads(emu):
    """deaf: ID 3 misses every second register write meant for it (plain Writes, which then get
    no status packet, and its part of Sync Writes); the other motors and every read are unaffected."""
    emulator, port, ph = emu
    emulator.inject("deaf", dxl_id=3, every=2)
    led = 65
    with port.margin(SILENCE_WAIT_MS):
        results = [ph.write1ByteTxRx(port, 3, led, value)[0] for value in (1, 0, 1, 0)]
    assert results == [OK, sdk.COMM_RX_TIMEOUT, OK, sdk.COMM_RX_TIMEOUT]
    assert ph.read1ByteTxRx(port, 3, led)[0] == 1  # the third write (1) was its last heard
    write = sdk.GroupSyncWrite(port, ph, led, 1)
    for i in (2, 3):
        write.addParam(i, [1])
    write.txPacket()  # ID 3's fifth write: heard
    write.changeParam(3, [0])
    write.txPacket()  # its sixth: missed
    assert ph.read1ByteTxRx(port, 3, led)[0] == 1 and ph.read1ByteTxRx(port, 2, led)[0] == 1
    assert emulator.stats["writes_missed"] == 3


def test_fault_time_counts_from_the_first_torque_enable(emu_factory):
    """``at=`` is on the run clock: a fault never fires before torque comes on, and fires ``at``
    seconds after the first Torque Enable = 1 (not after the emulator started). Stepped: in
    lock-step the emulator clock is plant time, one period per Goal Current write, so every
    instant here is exact whatever the host does."""
    emulator, port, ph = emu_factory(lockstep=True, period=0.002)
    emulator.inject("drop", at=0.05)
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for i in IDS:
        write.addParam(i, [0, 0])
    for _ in range(40):                                              # 80 ms before the run
        assert write.txPacket() == OK
    assert ph.ping(port, 2)[1] == OK                                # torque never came on
    assert emulator.now() == pytest.approx(0.08)  # the ping's round trip: the writes are in
    assert emulator.run_time() is None
    assert ph.write1ByteTxRx(port, 4, 64, 1) == (OK, 0)              # the run starts here
    for _ in range(24):                                              # 48 ms into the run
        assert write.txPacket() == OK
        assert ph.ping(port, 2)[1] == OK
    for _ in range(2):                                               # 52 ms
        assert write.txPacket() == OK
    with port.margin(SILENCE_WAIT_MS):
        assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
    fired = [e for e in emulator.events if e[1] == "fault"]
    assert len(fired) == 1 and 0.05 - 1e-9 <= fired[0][0] <= 0.052 + 1e-9
    assert [e[1] for e in emulator.events][0] == "start"


def test_a_reply_fault_is_announced_when_it_first_acts_on_a_reply():
    """A reply fault that falls due between a packet's arrival (where due faults are announced)
    and its reply acts on that reply: its event must carry that moment, not the next packet's
    (after a 150 ms delay that was 150 ms late, and the bench timed its detection from then)."""
    emulator = DynamixelBusEmulator(DecoupledPlant())
    emulator.inject("delay", ms=150)
    assert emulator._take_reply_fault([2], emulator.now())[2] == pytest.approx(0.15)
    fired = [e for e in emulator.events if e[1] == "fault"]
    assert len(fired) == 1 and "delay:ms=150" in fired[0][2]
    emulator._apply_timed_faults(emulator.now())  # the next packet: announced once only
    assert len([e for e in emulator.events if e[1] == "fault"]) == 1


def test_fault_at_tick(emu_factory):
    emulator, port, ph = emu_factory(faults=(parse_fault("hwerror:id=7,bits=0x04,tick=2"),))
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for i in IDS:
        write.addParam(i, [0, 0])
    write.txPacket()
    assert ph.read1ByteTxRx(port, 7, 70) == (0, OK, 0)
    write.txPacket()
    assert ph.read1ByteTxRx(port, 7, 70) == (0x04, OK, 0x80)


def test_wire_time_delays_replies(emu_factory):
    emulator, port, ph = emu_factory(wire_time=True, baud=57600)
    ph.write1ByteTxRx(port, 2, 9, 250)                 # RDT 500 us
    t = time.perf_counter()
    assert ph.ping(port, 2)[1] == OK
    elapsed = time.perf_counter() - t
    wire = (10 + 14) * 10 / 57600 + 500e-6            # request + reply + RDT
    assert elapsed >= wire                             # 4.7 ms; a pty alone answers in ~0.3
    assert elapsed < wire + REPLY_WAIT_S               # and the reply is not lost on the way


def test_parse_fault_grammar():
    f = parse_fault("drop:id=3,at=2.5,count=5")
    assert (f.kind, f.dxl_id, f.at, f.count) == ("drop", 3, 2.5, 5)
    assert parse_fault("hwerror:id=5,bits=0x20,at=4").bits == 0x20
    assert parse_fault("delay:ms=10,at=3,count=all").count == float("inf")
    deaf = parse_fault("deaf:id=4,every=3,at=1")
    assert (deaf.kind, deaf.dxl_id, deaf.every, deaf.describe()) == ("deaf", 4, 3, "deaf:id=4,every=3,at=1")
    for bad in ("explode:id=1", "drop:id=x", "hwerror:bits=0x20", "delay:at=1"):
        with pytest.raises(ConfigError, match="allowed forms: drop:id=3"):
            parse_fault(bad)
    # found by an audit of bad input: each of these was taken without a word
    for bad, match in [
        ("delay:ms=inf", "needs 0 < ms <= 10000"),
        ("delay:ms=nan", "needs 0 < ms <= 10000"),
        ("drop:count=nan", "whole number >= 1"),
        ("drop:count=2.5", "whole number >= 1"),
        ("drop:at=1,at=2", "at is given twice"),
        ("drop:id=3,id=4", "id is given twice"),
        ("drop:at=1,tick=5", "give at or tick, not both"),
        ("drop:tick=-1", "tick must be >= 0"),
        ("drop:ms=5", "drop takes no ms"),
        ("ft-freeze:axis=2", "ft-freeze takes no axis"),
        ("deaf:every=2", "a deaf fault needs id=N and every=1 or more"),
        ("deaf:id=4,every=0", "a deaf fault needs id=N and every=1 or more"),
        # said "'foo=2'" with every form, not which key is unknown
        ("drop:id=3,at=1,foo=2", "unknown key 'foo'; drop takes id, count, at, tick$"),
        ("drop:speed=3", "unknown key 'speed'; drop takes id, count, at, tick$"),
        # said "at must be >= 0 s"
        ("disconnect:at=1e400", "at must be a finite number >= 0 s"),
        ("disconnect:at=nan", "at must be a finite number >= 0 s"),
    ]:
        with pytest.raises(ConfigError, match=match):
            parse_fault(bad)
    arm = (2, 3, 4, 5, 6, 7, 8)
    with pytest.raises(ConfigError, match="id=99 is no motor on the bus; IDs: 2, 3, 4, 5, 6, 7, 8"):
        parse_fault("drop:id=99,at=1", arm)
    assert parse_fault("drop:id=8,at=1", arm).dxl_id == 8 and parse_fault("disconnect:at=1", arm).at == 1
    # 1e300 V was taken and wrapped to 0.0 V in the 2-byte register of 0.1 V counts
    too_many = r"v=1e\+300 is more than Present Input Voltage holds: 0 < v <= 6553.5 V"
    with pytest.raises(ConfigError, match=too_many):
        parse_fault("voltage:v=1e300,at=0.5", arm, 6553.5)
    assert parse_fault("voltage:v=6553.5,at=0.5", arm, 6553.5).volts == 6553.5


def test_the_voltage_bound_is_what_each_motors_register_holds():
    from crane_hil.emulator.faults import register_max_volts
    from crane_hil.profiles.motors import load_arm_profile

    register = load_arm_profile("crane_x7").registers.present_input_voltage
    assert register.size == 2 and not register.signed
    assert register_max_volts(register) == pytest.approx(6553.5)


def test_client_closing_its_port_does_not_kill_the_emulator(emu):
    emulator, port, ph = emu
    port.closePort()
    time.sleep(0.02)
    again = BoundedPortHandler(emulator.path, margin_ms=REPLY_WAIT_MS)
    assert again.openPort()
    assert ph.ping(again, 2)[1] == OK
    again.closePort()
    port.openPort()


class _Sink:
    """A truth sink that keeps what it is given (the interface TruthLog implements)."""

    def __init__(self):
        self.samples, self.events = [], []

    def on_sample(self, sample):
        self.samples.append(sample)

    def on_event(self, t, kind, message, data):
        self.events.append((t, kind, data))

    def on_run_start(self, zero_ns):
        self.run_start_ns = zero_ns


def _torque_on(port, ph, ids=IDS):
    for i in ids:
        assert ph.write1ByteTxRx(port, i, 64, 1) == (OK, 0)


def test_plant_held_until_the_first_torque_enable_then_sampled_every_period(emu_factory):
    sink = _Sink()
    emulator, port, ph = emu_factory(truth=sink, truth_period=0.002)
    emulator.plant.apply_joint_torques(np.ones(7))        # would move the plant if it ran
    time.sleep(0.05)
    assert ph.ping(port, 2)[1] == OK
    assert emulator.plant.time == 0.0 and sink.samples == []
    before = time.monotonic()
    _torque_on(port, ph, (3,))
    time.sleep(0.05)
    assert ph.ping(port, 2)[1] == OK
    # the physics catches up after a read's reply has gone out; the next packet is handled
    # after it, so once it is answered the plant has reached the first ping's arrival
    assert ph.ping(port, 2)[1] == OK
    after = time.monotonic()
    with emulator.plant.lock:
        elapsed = emulator.plant.time
    # on the wall clock from the torque enable: at least the 50 ms slept, at most the time from
    # sending the enable to the last reply (plus the physics step that may be under way)
    assert 0.05 <= elapsed <= after - before + emulator.plant.timestep
    ticks = [s.tick for s in sink.samples]
    assert ticks == list(range(len(ticks))) and len(ticks) >= 25
    assert [s.t for s in sink.samples] == pytest.approx([0.002 * k for k in ticks])
    first = sink.samples[0]
    assert first.torque_enabled == (False, True, False, False, False, False, False)
    assert first.watchdog_tripped == (False,) * 7 and first.impulse.tolist() == [0.0] * 3
    assert sink.events[0][:2] == (0.0, "start")


def test_voltage_and_disconnect_faults_on_the_run_clock(emu_factory):
    sink = _Sink()
    emulator, port, ph = emu_factory(truth=sink, faults=(
        parse_fault("voltage:v=9.0,at=0.03"), parse_fault("disconnect:at=1.0")))
    assert ph.read2ByteTxRx(port, 2, 144)[0] == 120                  # 12.0 V
    time.sleep(0.1)
    assert ph.read2ByteTxRx(port, 2, 144)[0] == 120                  # the run has not started
    _torque_on(port, ph, (2,))
    time.sleep(0.04)
    assert [ph.read2ByteTxRx(port, i, 144)[0] for i in IDS] == [90] * 7
    voltage_seen = emulator.run_time()
    ph.reboot(port, 5)
    assert ph.read2ByteTxRx(port, 5, 144)[0] == 90                   # the supply, not the RAM
    # (the disconnect at 1 s leaves these reads ten times the host's measured freezes)
    # a fault fires at the serving thread's first wake-up after its time: how late that is
    # depends on the host, so the bound is when the test saw its effect, not a latency
    while not emulator.disconnected and emulator.run_time() < 30.0:
        time.sleep(0.01)
    assert emulator.disconnected
    disconnect_seen = emulator.run_time()
    with pytest.raises(OSError):                                     # the pty is gone
        for _ in range(3):
            port.ser.write(b"\xff\xff\xfd\x00\x02\x03\x00\x01\x00\x00")
            port.ser.read(16)
            time.sleep(0.01)
    fired = [(t, data["fault"]) for t, kind, data in sink.events if kind == "fault"]
    assert [f for _, f in fired] == ["voltage:v=9,at=0.03", "disconnect:at=1"]
    # on the run clock (from the torque enable; the emulator had started > 0.1 s before it)
    assert 0.03 <= fired[0][0] <= voltage_seen and 1.0 <= fired[1][0] <= disconnect_seen


def test_sensor_faults_are_handed_over_when_due(emu_factory):
    handed = []
    emulator, port, ph = emu_factory(sensor_faults=handed.append, faults=(
        parse_fault("ft-saturate:axis=4,level=low,at=0.02"), parse_fault("ft-silent:tick=1")))
    _torque_on(port, ph, (2,))
    time.sleep(0.05)
    assert [f.kind for f in handed] == ["ft-saturate"] and handed[0].axis == 4
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    for i in IDS:
        write.addParam(i, [0, 0])
    write.txPacket()
    ph.ping(port, 2)
    assert [f.kind for f in handed] == ["ft-saturate", "ft-silent"]


def test_watchdog_trips_at_its_deadline_and_is_reported(emu_factory):
    sink = _Sink()
    emulator, port, ph = emu_factory(truth=sink)
    for i in IDS:
        assert ph.write1ByteTxRx(port, i, 11, 0) == (OK, 0)          # current mode: limp on a trip
        assert ph.write1ByteTxRx(port, i, 98, 5) == (OK, 0)          # 100 ms
        assert ph.write2ByteTxRx(port, i, 102, 50) == (OK, 0)
    _torque_on(port, ph)
    time.sleep(0.25)
    trips = [(t, data) for t, kind, data in sink.events if kind == "watchdog"]
    assert len(trips) == 1 and trips[0][1]["ids"] == list(IDS)
    t, data = trips[0]
    assert 0.100 <= t - data["last_instruction_t"] <= 0.1002
    after = [s for s in sink.samples if s.t >= t]
    assert after[0].t - t <= 0.002 and all(s.current.tolist() == [0.0] * 7 for s in after)
    assert all(s.watchdog_tripped == (True,) * 7 for s in after)
    before = [s for s in sink.samples if s.t < t - 0.002]
    assert all(s.current[0] == pytest.approx(50 * 0.00269) for s in before)

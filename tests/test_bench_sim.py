"""Every simulated row of the bench matrix is a test with its expectation written in crane_hil.bench.sim_rows:
detected within its bound, the stated reaction, the arm's end state (a torque-off reaction: every
motor at zero current with torque off, the arm limp; hold and release: held by the servos' position
control, but for a motor in hardware error, which is torque off, with under 1 N on the dummy over
the 3 s after the stop), and a recording that is readable
and holds the fault with the ticks before it."""

import pytest

from crane_hil.bench.cases import AFTER_FORCE_N
from crane_hil.bench.sim_rows import MAX_STATE_AGE_S, PERIOD, SIM_CASES, run_sim_case
from crane_hil.recording.log import read_log


@pytest.mark.parametrize("case", SIM_CASES, ids=[c.name for c in SIM_CASES])
def test_fault_row_meets_its_expectation(case, tmp_path):
    row = run_sim_case(case, tmp_path)
    assert row.passed, f"{case.name}: {row.failures} ({row.message})"
    assert row.reaction == case.reaction
    if case.reaction == "torque-off":  # category 0: the power is cut, the arm falls
        assert row.arm_after == "limp"
        assert all(not m["torque"] and m["current_A"] == 0.0 for m in row.motors)
    else:  # category 2: held by the servos (but a motor in hardware error), off the dummy
        assert row.arm_after == "held"
        assert row.force_after_n < AFTER_FORCE_N
        for i, m in enumerate(row.motors):
            if i in case.limp_joints:  # its servo cut its torque; it needs a reboot
                assert not m["torque"] and m["current_A"] == 0.0
            else:
                assert m["torque"] and m["held"]


def test_fault_log_holds_the_last_ticks_before_the_fault(tmp_path):
    case = next(c for c in SIM_CASES if c.name == "bus-dead")
    run_sim_case(case, tmp_path)
    log = read_log(tmp_path / "bus-dead.mcap")
    (entry,) = log.topics["/fault_log"]
    ticks = entry["ticks"]
    assert len(ticks) == 500  # the default history; the run had 790 ticks before the fault
    # the bus died at 1.5 s; the run went on without state until the newest was 80 ms old
    assert ticks[-1]["t"] == pytest.approx(case.at + MAX_STATE_AGE_S, abs=2 * PERIOD)
    assert "error" in ticks[-1] and "state is 80.0 ms old" in ticks[-1]["error"]
    # the ticks without state wrote nothing; the last one with state is the last before 1.5 s
    blind = [e for e in ticks if "q" not in e]
    assert all("no status packet" in e["error"] for e in blind[:-1])
    last_good = [e for e in ticks if "q" in e][-1]
    assert "tau" in last_good and last_good["t"] == pytest.approx(case.at - PERIOD)


def test_detection_is_timed_from_when_the_fault_took_effect_and_never_before_it_was_due():
    from crane_hil.bench.cases import FaultCase, judge

    case = FaultCase("late-fire", "a fault the device fires late", "torque-off", 0.008, at=1.5)
    limp = [{"joint": f"J{i + 1}", "torque": False, "current_A": 0.0} for i in range(7)]

    def row(at, detected):
        return judge(case, at, detected, "torque-off", limp, True, "")

    assert row(1.5, 1.507).passed
    assert row(1.5, 1.5103).failures == ["detected after 10.3 ms (bound 8.0 ms)"]
    fired_late = row(1.503, 1.5103)  # the device fired it 3 ms after it was due
    assert fired_late.passed and fired_late.detection_ms == pytest.approx(7.3)
    early = row(1.5, 1.4995)  # before the fault was due: not a detection of it
    assert early.failures == ["detected 0.5 ms before the fault was due: the run stopped for "
                              "another cause"]
    # after it was due, but before the device fired it (the emulator stalled past 1.5 s: a
    # bench once printed this row "ok" at -74.3 ms)
    stalled = row(1.66, 1.586)
    assert stalled.failures == ["detected 74.0 ms before the fault took effect (1.660 s): the run "
                                "stopped for another cause"]


def test_a_wall_clock_row_stopped_before_its_fault_runs_once_more(monkeypatch, tmp_path):
    from crane_hil.bench import emulator_rows
    from crane_hil.bench.cases import judge

    case = next(c for c in emulator_rows.EMULATOR_CASES if c.realtime)
    limp = [{"joint": f"J{i + 1}", "torque": False, "current_A": 0.0} for i in range(7)]
    runs = []

    def once(case, folder):
        runs.append(folder)
        at, detected = (1.66, 1.586) if len(runs) == 1 else (1.5, 1.58)
        return judge(case, at, detected, case.reaction, limp, True, "torque off")

    monkeypatch.setattr(emulator_rows, "_run_once", once)
    row = emulator_rows.run_emulator_case(case, tmp_path)
    assert runs == [tmp_path, tmp_path / "again"]
    assert row.passed and "run twice: the first run stopped before the emulator fired" in row.message


def test_a_held_end_state_leaves_out_only_the_motors_in_hardware_error():
    from crane_hil.bench.cases import FaultCase, judge

    case = FaultCase("hw", "J5 overload", "hold", 0.01, limp_joints=(4,))

    def motors(**changes):
        rows = [{"joint": f"J{i + 1}", "torque": True, "current_A": 0.3, "held": True}
                for i in range(7)]
        rows[4] = {"joint": "J5", "torque": False, "current_A": 0.0, "held": False}
        for joint, values in changes.items():
            rows[int(joint[1]) - 1].update(values)
        return rows

    def row(m):
        return judge(case, 1.5, 1.502, "hold", m, True, "", force_after_n=0.0)

    assert row(motors()).passed and row(motors()).arm_after == "held"
    assert row(motors(J5={"torque": True, "current_A": 0.2})).failures == [
        "J5 (in hardware error) is still energised"]
    assert row(motors(J2={"torque": False, "held": False})).failures == [
        "the arm is not held by the servos' position control"]

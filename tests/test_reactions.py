"""Reactions: recorded names, the hold's damping law against its closed form, the fault log's JSON."""

import json

import numpy as np

from crane_hil.model.terms import RobotTerms
from crane_hil.runtime.fault_log import FaultLog
from crane_hil.runtime.reactions import HOLD_DAMPING_BANDWIDTH, Reaction, reaction_torque
from crane_hil.runtime.supervisor import TickSnapshot


def terms(mass_diag: np.ndarray, gravity: np.ndarray) -> RobotTerms:
    return RobotTerms(np.zeros(3), np.eye(3), np.zeros((6, 7)), np.diag(mass_diag), np.zeros((7, 7)), gravity)


def test_reaction_values_are_the_recorded_names():
    assert [r.value for r in Reaction] == ["hold", "release", "torque-off"]
    assert Reaction("hold") is Reaction.HOLD and f"{Reaction.TORQUE_OFF}" == "torque-off"
    assert json.dumps({"reaction": Reaction.RELEASE}) == '{"reaction": "release"}'


def test_hold_damps_each_joint_by_its_inertia_and_release_only_compensates_gravity():
    mass = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.02])
    gravity = np.arange(7.0)
    dq = np.array([1.0, -1.0, 0.5, 0.0, 2.0, -0.1, 0.3])
    t = terms(mass, gravity)
    np.testing.assert_allclose(
        reaction_torque(Reaction.HOLD, t, dq), gravity - HOLD_DAMPING_BANDWIDTH * mass * dq
    )
    np.testing.assert_array_equal(reaction_torque(Reaction.RELEASE, t, dq), gravity)


def test_fault_log_keeps_the_last_ticks_and_converts_them_on_demand():
    log = FaultLog(3)
    for tick in range(5):
        log.append(
            TickSnapshot(
                t=tick * 0.002,
                tick=tick,
                state=None,
                output=None,
                current=np.full(7, 0.1 * tick),
                saturated=None,
                sensor=None,
                timing=None,
                error=RuntimeError("boom") if tick == 4 else None,
            )
        )
    rows = log.as_json()
    assert [r["tick"] for r in rows] == [2, 3, 4] and len(log) == 3
    assert rows[0]["goal_current"] == [0.2] * 7 and rows[-1]["error"] == "boom"
    assert "error" not in rows[0] and "q" not in rows[0]
    json.dumps(rows)


def test_fault_log_copies_a_whole_tick_and_keeps_nothing_of_it():
    from types import SimpleNamespace

    from crane_hil.transport.base import ArmState, WrenchSample

    state = ArmState(t=0.0, q=np.arange(7.0), dq=-np.arange(7.0), current=np.full(7, 0.5))
    output = SimpleNamespace(tau=np.linspace(0, 1, 7), x=np.array([0.3, 0.0, 0.2]))
    amps = np.full(7, 0.25)
    sample = WrenchSample(t=0.0, force=np.array([0.0, 0.0, -2.0]), torque=np.zeros(3))
    log = FaultLog(2)
    log.add(0.002, 1, state, output, amps, sample)
    amps[:] = 9.0  # the log holds a copy
    log.add(0.004, 2, None, None, None, None, RuntimeError("no status packet"))
    first, second = log.as_json()
    assert first == {
        "t": 0.002,
        "tick": 1,
        "q": state.q.tolist(),
        "dq": state.dq.tolist(),
        "current": [0.5] * 7,
        "tau": output.tau.tolist(),
        "x": [0.3, 0.0, 0.2],
        "goal_current": [0.25] * 7,
        "F": [0.0, 0.0, -2.0],
    }
    assert second == {"t": 0.004, "tick": 2, "error": "no status packet"}


def test_fault_log_of_recorded_whole_ticks_reads_the_values_a_copy_holds():
    """A whole tick recorded in the row store is kept as its row's index; the JSON is the one
    the copying log gives, key for key and bit for bit, in ring order with the other ticks."""
    from types import SimpleNamespace

    from crane_hil.recording import rows
    from crane_hil.transport.base import ArmState, WrenchSample

    rng = np.random.default_rng(3)
    store = rows.TickRows(block_rows=3)
    copied, recorded = FaultLog(4), FaultLog(4, rows=store)
    for tick in range(7):
        state = ArmState(t=0.0, q=rng.normal(size=7), dq=rng.normal(size=7), current=rng.normal(size=7))
        output = SimpleNamespace(
            tau=rng.normal(size=7),
            x=rng.normal(size=3),
            rotation=np.eye(3),
            x_cmd=rng.normal(size=3),
            x_rsp=rng.normal(size=3),
            e=rng.normal(size=6),
            L_ref=rng.normal(size=6),
            L_hat=rng.normal(size=6),
            F_hat=rng.normal(size=6),
            L_adj=rng.normal(size=6),
            reshaping_active=False,
            gate=np.zeros(6, dtype=bool),
        )
        amps, saturated = rng.normal(size=7), np.zeros(7, dtype=bool)
        sample = WrenchSample(t=0.0, force=rng.normal(size=3), torque=rng.normal(size=3))
        t = tick * 0.002
        error = RuntimeError("late") if tick % 3 == 2 else None
        if tick == 4:  # a tick without a state is copied field by field in both
            state = output = amps = None
        row = store.next_row(t, tick)
        rows.put_tick(
            row, state, None if output is None else output.tau, amps, saturated, output, sample, np.zeros(3)
        )
        copied.add(t, tick, state, output, amps, sample, error)
        recorded.add(t, tick, state, output, amps, sample, error, recorded_row=store.count - 1)
    assert recorded._parts.count(16) == 3  # three of the four kept ticks are rows' indices
    want, got = copied.as_json(), recorded.as_json()
    assert [list(item) for item in got] == [list(item) for item in want]
    assert json.dumps(got) == json.dumps(want)

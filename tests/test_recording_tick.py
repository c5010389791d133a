"""Recorder.write_tick: the fast per-tick encoding agrees with the generic JSON path, and falls back
to it for anything its template cannot hold (NaN, wrong lengths, extra or missing fields)."""

import json

import numpy as np
import pytest

from crane_hil.recording import log as rec

RNG = np.random.default_rng(1)
MESSAGES = {
    rec.JOINT_STATE: {
        "tick": 3,
        "q": RNG.normal(size=7),
        "dq": RNG.normal(size=7),
        "current": RNG.normal(size=7).tolist(),
        "hardware_error": (0, 0, 0, 0, 128, 0, 0),
    },
    rec.COMMAND: {
        "tick": 3,
        "tau": RNG.normal(size=7),
        "current": RNG.normal(size=7),
        "saturated": np.array([0, 1, 0, 0, 0, 0, 1], bool),
    },
    rec.TASK: {
        "tick": 3,
        "x": RNG.normal(size=3),
        "rotation": RNG.normal(size=(3, 3)).ravel(),
        "x_cmd": RNG.normal(size=3),
        "x_rsp": RNG.normal(size=3),
        "e": RNG.normal(size=6) * 1e-7,
    },
    rec.OBSERVER: {
        "tick": 3,
        "L_ref": RNG.normal(size=6),
        "L_hat": RNG.normal(size=6),
        "F_hat": RNG.normal(size=6),
    },
    rec.RESHAPING: {"tick": 3, "L_adj": np.zeros(6), "active": np.bool_(True), "gate": [True] * 6},
    rec.SENSOR: {
        "tick": 3,
        "F": RNG.normal(size=3),
        "M": RNG.normal(size=3),
        "L": RNG.normal(size=3),
        "saturated": (False,) * 6,
    },
    rec.LOOP: {
        "tick": np.int64(3),
        "compute_s": 1.2345678912345e-4,
        "lateness_s": 0.0,
        "overrun": False,
    },
}
T = 0.006000000000000001


@pytest.mark.parametrize("topic", MESSAGES)
def test_template_matches_the_json_encoding(topic):
    message = MESSAGES[topic]
    generic = json.loads(rec.encode_message({**message, "t": T}))
    fast = json.loads(rec._TICK_TEMPLATES[topic].encode(T, message))
    assert generic.keys() == fast.keys()
    assert fast["t"] == T  # time is exact
    for key, value in generic.items():
        if isinstance(value, list):
            assert [type(v) for v in value] == [type(v) for v in fast[key]], key
        np.testing.assert_allclose(
            np.asarray(fast[key], float), np.asarray(value, float), rtol=6e-9, atol=0
        )  # 9 significant digits


@pytest.mark.parametrize("change", ["nan", "short", "extra", "missing"])
def test_template_refuses_what_it_cannot_hold(change):
    message = dict(MESSAGES[rec.SENSOR])
    if change == "nan":
        message["F"] = np.array([np.nan, 1.0, 2.0])
    elif change == "short":
        message["F"] = [1.0, 2.0]
    elif change == "extra":
        message["extra"] = 1
    else:
        del message["L"]
    assert rec._TICK_TEMPLATES[rec.SENSOR].encode(T, message) is None


def test_write_tick_round_trips_and_nan_becomes_null(tmp_path):
    path = tmp_path / "tick.mcap"
    with rec.Recorder(path, meta={"backend": "sim", "period": 0.002}) as recorder:
        recorder.write_tick(rec.SENSOR, T, MESSAGES[rec.SENSOR])
        recorder.write_tick(
            rec.SENSOR, 2 * T, {**MESSAGES[rec.SENSOR], "F": np.array([np.nan, 1.0, 2.0])}
        )
    first, second = rec.read_log(path).topics[rec.SENSOR]
    np.testing.assert_allclose(first["F"], MESSAGES[rec.SENSOR]["F"], rtol=6e-9)
    assert second["F"][0] is None and second["F"][1:] == [1.0, 2.0]

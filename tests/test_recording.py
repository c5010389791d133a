"""Recorder and read_log: every topic round-trips; the file is valid MCAP; damage is tolerated.

``write_synthetic_run`` builds the known-signal run that the export, summary and plot tests share.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from sigkill import kill_and_collect

from crane_hil.recording import log as rec

PERIOD = 0.002  # s
TICKS = 2000  # 4 s
DESCENT = (0.5, 0.9)  # s: x_cmd_z ramps from 100 mm to 60 mm
RESHAPE_START = 3.0  # s
INJURY = {"beta1": 22.7, "beta2": 3.7}
OVERRUN_TICKS = (10, 700, 1999)
SLOW_TICK_EVERY = 50  # every 50th tick computes for 0.5 ms, the others 0.1 ms


def synthetic_signals() -> dict[str, np.ndarray]:
    """Closed-form signals of the synthetic clamping run, sampled at t = k * PERIOD."""
    k = np.arange(TICKS)
    t = k * PERIOD
    z0, z1 = 0.100, 0.060
    x_cmd_z = np.where(t < DESCENT[0], z0, np.where(
        t < DESCENT[1], z0 - (z0 - z1) * (t - DESCENT[0]) / (DESCENT[1] - DESCENT[0]), z1))
    x_cmd_z[k >= round(DESCENT[1] / PERIOD)] = z1  # exact final value from the end of the descent
    x_rsp_z = x_cmd_z + 0.004 * np.clip(t - RESHAPE_START, 0.0, None)
    e = np.zeros((TICKS, 6))
    e[:, 0] = -0.001 + 0.0002 * np.sin(2 * np.pi * t / 0.5)
    e[:, 1] = 0.001
    e[:, 2] = np.where(t > DESCENT[1], -0.003 * (1 - np.exp(-(t - DESCENT[1]) / 0.1)), 0.0)
    e[:, 5] = 0.002 * np.sin(t)
    x_rsp = np.column_stack([np.full(TICKS, 0.32043), np.zeros(TICKS), x_rsp_z])
    x_cmd = np.column_stack([x_rsp[:, 0], x_rsp[:, 1], x_cmd_z])
    x = x_rsp - e[:, :3]
    force_z = np.where(t > 0.7, -5.0 * (1 - np.exp(-(t - 0.7) / 0.2)), 0.0)
    peak = -5.0 * (1 - math.exp(-(RESHAPE_START - 0.7) / 0.2))
    after = t >= RESHAPE_START
    force_z[after] = peak + (-2.0 - peak) * np.clip((t[after] - RESHAPE_START) / 0.5, 0.0, 1.0)
    force = np.column_stack([np.zeros(TICKS), np.zeros(TICKS), force_z])
    momentum = np.cumsum(force, axis=0) * PERIOD
    l_hat = np.zeros((TICKS, 6))
    l_hat[:, :3] = 1.05 * momentum
    compute = np.where(k % SLOW_TICK_EVERY == 0, 5e-4, 1e-4)
    return {"k": k, "t": t, "x": x, "x_cmd": x_cmd, "x_rsp": x_rsp, "e": e, "F": force,
            "L": momentum, "L_hat": l_hat, "compute": compute, "active": after}


def write_synthetic_run(path: Path) -> dict[str, list[dict]]:
    """Write the synthetic run with :class:`Recorder`; returns topic -> messages as written."""
    s = synthetic_signals()
    meta = {"backend": "sim", "pattern": "III", "period": PERIOD,
            "config": {"injury": INJURY, "control": {"l_index": 10.0}}}
    written: dict[str, list[dict]] = {topic: [] for topic in rec.TOPICS}
    q = np.array([0.0, -0.349, 0.0, -1.571, 0.0, -1.222, 0.0])
    with rec.Recorder(path, meta) as recorder:
        def put(topic: str, t: float, message: dict) -> None:
            recorder.write(topic, t, message)
            written[topic].append(json.loads(rec.encode_message({**message, "t": t})))

        recorder.event(0.0, "start", "synthetic run", ticks=TICKS)
        written[rec.EVENTS].append({"t": 0.0, "kind": "start", "message": "synthetic run",
                                    "data": {"ticks": TICKS}})
        for k in s["k"]:
            t = float(s["t"][k])
            tick = int(k)
            put(rec.JOINT_STATE, t, {"tick": tick, "q": q + 1e-3 * t, "dq": np.full(7, 1e-3),
                                     "current": np.full(7, 0.1), "hardware_error": [0] * 7})
            put(rec.COMMAND, t, {"tick": tick, "tau": np.full(7, 0.5) * t,
                                 "current": np.full(7, 0.2), "saturated": [False] * 6 + [True]})
            put(rec.TASK, t, {"tick": tick, "x": s["x"][k], "rotation": np.eye(3).ravel(),
                              "x_cmd": s["x_cmd"][k], "x_rsp": s["x_rsp"][k], "e": s["e"][k]})
            put(rec.OBSERVER, t, {"tick": tick, "L_ref": np.zeros(6), "L_hat": s["L_hat"][k],
                                  "F_hat": np.full(6, np.float64(0.25))})
            active = bool(s["active"][k])
            put(rec.RESHAPING, t, {"tick": tick, "L_adj": np.zeros(6), "active": np.bool_(active),
                                   "gate": [active] * 6})
            put(rec.SENSOR, t, {"tick": tick, "F": s["F"][k], "M": np.zeros(3), "L": s["L"][k],
                                "saturated": [False] * 6})
            put(rec.LOOP, t, {"tick": np.int64(tick), "compute_s": float(s["compute"][k]),
                              "lateness_s": 1e-5, "overrun": tick in OVERRUN_TICKS})
        put(rec.FAULT_LOG, 3.5, {"fault": "synthetic", "ticks": [{"t": 3.498, "q": q.tolist()}]})
        t_end = float(s["t"][-1])  # a run that completed logs its stop
        recorder.event(t_end, "stop", "run ended")
        written[rec.EVENTS].append({"t": t_end, "kind": "stop", "message": "run ended", "data": {}})
    return written


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[Path, dict[str, list[dict]]]:
    path = tmp_path_factory.mktemp("rec") / "nested" / "run.mcap"
    return path, write_synthetic_run(path)


def test_every_topic_round_trips(synthetic):
    path, written = synthetic
    log = rec.read_log(path)
    assert not log.truncated
    assert log.meta["backend"] == "sim" and log.meta["pattern"] == "III"
    assert log.meta["period"] == PERIOD
    assert log.meta["config"]["injury"] == INJURY
    assert log.meta["crane_hil_version"]
    assert isinstance(log.meta["command_line"], list) and "T" in log.meta["started_at"]
    for topic in rec.TOPICS:
        if topic == rec.META:
            continue
        assert log.messages(topic) == written[topic], topic
    js = log.messages(rec.JOINT_STATE)
    assert len(js) == TICKS and js[5]["tick"] == 5 and js[5]["t"] == 5 * PERIOD
    assert log.messages(rec.RESHAPING)[-1]["active"] is True  # np.bool_ became a JSON bool
    assert log.messages(rec.LOOP)[7]["tick"] == 7  # np.int64 became an int


def test_file_is_standard_mcap_with_one_schema_per_topic(synthetic):
    path, written = synthetic
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == rec.PROFILE
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) == {topic for topic in rec.TOPICS}
        for channel in topics.values():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == rec.TOPICS[channel.topic]["title"]
        counts = summary.statistics.channel_message_counts
        assert counts[topics[rec.TASK].id] == TICKS
        task = reader.iter_messages(topics=["/task"])
        stamps = [(m.log_time, m.publish_time) for _, _, m in task]
    # log_time: ns since the Unix epoch = the run's start on the host clock + the run time t
    zero = rec.read_log(path).meta["log_time_zero_ns"]
    assert abs(zero - time.time_ns()) < 3600e9
    assert stamps[0] == (zero, zero)
    assert stamps[123] == (zero + int(123 * PERIOD * 1e9),) * 2


def test_nan_becomes_null_and_reads_back_as_none(tmp_path):
    path = tmp_path / "nan.mcap"
    with rec.Recorder(path, {"backend": "sim", "period": PERIOD}) as recorder:
        recorder.write(rec.SENSOR, 0.002, {"tick": 1, "F": np.array([np.nan, 1.0, np.inf]),
                                           "M": [0.0] * 3, "L": [0.0] * 3, "saturated": [0] * 6})
    (message,) = rec.read_log(path).messages(rec.SENSOR)
    assert message["F"] == [None, 1.0, None]


def test_unknown_topic_lists_the_topics_and_close_is_idempotent(tmp_path):
    recorder = rec.Recorder(tmp_path / "a.mcap", {"backend": "dynamixel", "period": PERIOD})
    with pytest.raises(ValueError, match="/joint_state.*/fault_log"):
        recorder.write("/jointstate", 0.0, {})
    with pytest.raises(ValueError, match="unknown recording topic '/meta'"):
        recorder.write(rec.META, 0.0, {})
    recorder.close()
    recorder.close()
    assert recorder.closed
    with pytest.raises(rec.RecordingError, match="closed"):
        recorder.write(rec.LOOP, 0.0, {"tick": 0})
    assert not rec.read_log(tmp_path / "a.mcap").truncated


def test_meta_is_validated():
    with pytest.raises(ValueError, match="sim, dynamixel, emulator-truth"):
        rec.Recorder("/nonexistent/x.mcap", {"backend": "mujoco", "period": PERIOD})
    with pytest.raises(ValueError, match="I, II, III"):
        rec.Recorder("/nonexistent/x.mcap", {"backend": "sim", "pattern": "IV", "period": 0.002})


def test_unwritable_path_is_a_recording_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(rec.RecordingError, match="cannot create recording"):
        rec.Recorder(blocker / "run.mcap", {"backend": "sim", "period": PERIOD})


def test_cut_file_reads_up_to_the_last_whole_record(synthetic, tmp_path):
    path, written = synthetic
    data = path.read_bytes()
    previous = -1
    for fraction in (0.1, 0.37, 0.5, 0.83):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        log = rec.read_log(cut)
        assert log.truncated
        task = log.messages(rec.TASK)
        assert task == written[rec.TASK][: len(task)]  # a prefix: no partial message
        assert len(task) > previous
        previous = len(task)


def test_unreadable_files_raise_log_read_error(tmp_path):
    with pytest.raises(rec.LogReadError, match="no such recording"):
        rec.read_log(tmp_path / "missing.mcap")
    (tmp_path / "text.mcap").write_text("t,x\n0,1\n")
    with pytest.raises(rec.LogReadError, match="not an MCAP recording"):
        rec.read_log(tmp_path / "text.mcap")
    with pytest.raises(rec.LogReadError, match="directory"):
        rec.read_log(tmp_path)


_KILLED_WRITER = """
import os, sys, time
import numpy as np
from crane_hil.recording.log import Recorder
recorder = Recorder(sys.argv[1], {"backend": "sim", "period": 0.002})
start = time.monotonic()
os.write(1, f"start {start!r}\\n".encode())
k = 0
while True:
    deadline = start + k * 0.002
    while time.monotonic() < deadline:
        time.sleep(2e-4)
    recorder.write("/joint_state", k * 0.002, {"tick": k, "q": np.zeros(7), "dq": np.zeros(7),
                                                "current": np.zeros(7), "hardware_error": [0] * 7})
    os.write(1, f"{k} {time.monotonic()!r}\\n".encode())
    k += 1
"""


@pytest.mark.realtime  # the 100 ms durability is a wall-clock promise
def test_sigkilled_writer_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.mcap"
    due = kill_and_collect(_KILLED_WRITER, path)
    log = rec.read_log(path)
    assert log.truncated
    assert log.meta["backend"] == "sim"
    ticks = [m["tick"] for m in log.messages(rec.JOINT_STATE)]
    assert ticks == list(range(len(ticks)))
    assert len(ticks) >= max(due) + 1


def test_every_message_validates_against_its_schema_also_on_the_tick_a_value_went_bad(tmp_path):
    # Foxglove and PlotJuggler read the channels by their JSON schemas; the tick a fault stops
    # on (a NaN joint reading, written as null) is the one a researcher opens the file for
    import jsonschema

    from crane_hil.bench.sim_rows import SIM_CASES, run_sim_case

    case = next(c for c in SIM_CASES if c.name == "nan-state")
    run_sim_case(case, tmp_path)
    validators: dict[int, jsonschema.protocols.Validator] = {}
    checked, nulls = 0, 0
    with open(tmp_path / "nan-state.mcap", "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if channel.id not in validators:
                document = json.loads(schema.data)
                validators[channel.id] = jsonschema.validators.validator_for(document)(document)
            body = json.loads(message.data)
            validators[channel.id].validate(body)
            checked += 1
            if channel.topic == rec.JOINT_STATE:
                nulls += body["q"].count(None)
    assert checked > 1000 and nulls == 7  # the one bad reading, every joint


def test_log_time_zero_is_when_the_runs_clock_starts_and_the_start_up_comes_before_it(tmp_path):
    # a start-up that takes wall time, as a real tare or a move to the start posture does: the
    # log_time zero (a viewer's wall clock of t = 0) is when torque came on, not when the
    # recording opened, and the start-up's events sit before t = 0 in the order they happened
    from crane_hil.config import load_config
    from crane_hil.runtime.experiment import ClampExperiment
    from crane_hil.runtime.session import sim_session

    cfg = load_config(None, overrides={"experiment.duration": 0.1})
    session = sim_session(cfg)  # simulated time: the start-up's events come at t = 0
    tare = session.sensor.tare

    def slow_tare(samples: int) -> None:
        time.sleep(0.3)
        tare(samples)

    session.sensor.tare = slow_tare
    session.recorder = rec.Recorder(tmp_path / "run.mcap", {"backend": "sim", "period": cfg.loop.period})
    opened_ns = session.recorder.zero_ns
    ClampExperiment(session, 0.1).run()
    session.recorder.close()
    log = rec.read_log(tmp_path / "run.mcap")
    assert log.meta["log_time_zero_ns"] - opened_ns >= 0.3e9
    events = log.topics[rec.EVENTS]
    kinds = [e["kind"] for e in events]
    assert kinds[:2] == ["start", "torque-on"] and kinds[-1] == "stop"
    assert events[0]["t"] <= 0.0 <= events[1]["t"] < 0.01
    assert [e["t"] for e in events] == sorted(e["t"] for e in events)

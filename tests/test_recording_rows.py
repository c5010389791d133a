"""The loop's recording path: fixed-layout rows, encoded beside the loop, read back unchanged.

Rows are filled the way the experiment fills them (slices of :data:`rows.LAYOUT`), committed,
encoded in batches or by the writer thread, and must read back as the per-tick messages of
``TOPICS`` at full precision; the in-memory table must equal the export of the file.
"""

import threading
import time

import numpy as np
import pytest
from sigkill import kill_and_collect

from crane_hil.recording import export, rows, summary
from crane_hil.recording import log as rec

LAYOUT = rows.LAYOUT
RNG = np.random.default_rng(7)


def fill(row: np.ndarray, topic: str, values: dict) -> None:
    row[LAYOUT.present[topic]] = 1.0
    for name, value in values.items():
        row[LAYOUT.slice(topic, name)] = value


def random_values(topic: str) -> dict:
    out = {}
    for item in LAYOUT.fields[topic]:
        n = item.stop - item.start
        if item.kind == "boolean":
            value = RNG.integers(0, 2, n).astype(bool)
        elif item.kind == "integer":
            value = RNG.integers(0, 256, n)
        else:
            value = RNG.normal(size=n) * 10.0 ** RNG.integers(-9, 3, n)
        out[item.name] = value if item.vector else value[0]
    return out


def expected_message(t: float, tick: int, values: dict) -> dict:
    message = {"t": t, "tick": tick}
    for name, value in values.items():
        message[name] = value.tolist() if isinstance(value, np.ndarray) else value.item()
    return message


def test_rows_read_back_exactly_and_absent_topics_have_no_message(tmp_path):
    path = tmp_path / "rows.mcap"
    expected = {topic: [] for topic in LAYOUT.topics}
    with rec.Recorder(path, {"backend": "sim", "period": 0.002}) as recorder:
        for tick in range(600):  # more than one block and one batch
            t = tick * 0.002
            row = recorder.rows.next_row(t, tick)
            for topic in LAYOUT.topics:
                if topic == rec.LOOP and tick % 3 == 0:  # e.g. a reaction tick: no /loop
                    continue
                values = random_values(topic)
                fill(row, topic, values)
                expected[topic].append(expected_message(t, tick, values))
            recorder.commit()
    log = rec.read_log(path)
    assert not log.truncated
    for topic in LAYOUT.topics:
        assert log.messages(topic) == expected[topic], topic
    sample = log.messages(rec.RESHAPING)[1]
    assert isinstance(sample["active"], bool) and isinstance(sample["gate"][0], bool)
    assert isinstance(log.messages(rec.JOINT_STATE)[1]["hardware_error"][0], int)


def test_non_finite_numbers_become_null(tmp_path):
    path = tmp_path / "nan.mcap"
    with rec.Recorder(path, {"backend": "sim", "period": 0.002}) as recorder:
        row = recorder.rows.next_row(0.002, 1)
        fill(
            row,
            rec.SENSOR,
            {"F": [np.nan, 1.0, np.inf], "M": np.zeros(3), "L": np.zeros(3), "saturated": np.zeros(6)},
        )
        recorder.commit()
    (message,) = rec.read_log(path).messages(rec.SENSOR)
    assert message["F"] == [None, 1.0, None]


def test_in_memory_table_equals_the_export_of_the_file(tmp_path):
    path = tmp_path / "table.mcap"
    with rec.Recorder(path, {"backend": "sim", "pattern": "III", "period": 0.002}) as recorder:
        for tick in range(300):
            row = recorder.rows.next_row(tick * 0.002, tick)
            for topic in LAYOUT.topics:
                if topic in (rec.TASK, rec.OBSERVER, rec.RESHAPING, rec.LOOP) and tick > 280:
                    continue  # reaction ticks: state, command and sensor only
                fill(row, topic, random_values(topic))
            recorder.commit()
        recorder.write(rec.FAULT_LOG, 0.6, {"fault": "synthetic", "ticks": []})
    from_file = export.log_to_table(rec.read_log(path))
    names = {c.name: (c.topic, c.field, c.index) for c in export.COLUMNS}
    in_memory = rows.rows_to_table(recorder.rows.array(), names)
    for name in export.COLUMN_NAMES:
        np.testing.assert_array_equal(in_memory[name], from_file[name], err_msg=name)
    assert summary.summarize_recorder(recorder) == summary.summarize_log(path)


class ListSink:
    def __init__(self) -> None:
        self.channels: dict[str, tuple[str, bytes]] = {}
        self.messages: list[tuple[str, int, bytes]] = []
        self.closed = False

    def add_channel(self, topic, schema_name, schema_json):
        self.channels[topic] = (schema_name, schema_json)

    def publish(self, topic, log_time_ns, data):
        assert topic in self.channels, "publish before add_channel"
        assert threading.current_thread().name == "crane-hil-recorder" or not THREADED[0]
        self.messages.append((topic, log_time_ns, data))

    def close(self):
        self.closed = True


class BrokenSink(ListSink):
    def publish(self, topic, log_time_ns, data):
        raise RuntimeError("viewer went away")


THREADED = [False]


def test_sinks_get_every_message_from_the_writer_side_and_a_broken_one_is_dropped(tmp_path, capsys):
    sink, broken = ListSink(), BrokenSink()
    path = tmp_path / "sink.mcap"
    recorder = rec.Recorder(path, {"backend": "sim", "period": 0.002}, sinks=[sink, broken])
    clock = [0.0]
    recorder.start_writer(lambda: clock[0])
    THREADED[0] = True
    try:
        for tick in range(50):
            row = recorder.rows.next_row(tick * 0.002, tick)
            fill(row, rec.LOOP, {"compute_s": 1e-4, "lateness_s": 0.0, "overrun": 0.0})
            recorder.commit(idle_until=clock[0] + 1.0)
        deadline = time.monotonic() + 10
        while sum(t == rec.LOOP for t, _, _ in sink.messages) < 50:
            assert time.monotonic() < deadline, "the writer thread did not drain the rows"
            time.sleep(0.01)
    finally:
        THREADED[0] = False
        recorder.close()
    assert sink.closed and broken.closed
    assert "failed and is dropped" in capsys.readouterr().err
    loop = [(stamp, data) for topic, stamp, data in sink.messages if topic == rec.LOOP]
    zero = recorder.meta["log_time_zero_ns"]
    assert [stamp for stamp, _ in loop] == [zero + int(k * 0.002 * 1e9) for k in range(50)]
    assert sink.channels[rec.LOOP][0] == rec.TOPICS[rec.LOOP]["title"]
    assert len(rec.read_log(path).messages(rec.LOOP)) == 50


def test_writer_waits_for_idle_time_but_not_past_half_a_flush_interval(tmp_path):
    """A loop that never says it is idle still gets its rows written (durability first)."""
    path = tmp_path / "busy.mcap"
    recorder = rec.Recorder(path, {"backend": "sim", "period": 0.002})
    recorder.start_writer(lambda: 0.0)
    try:
        row = recorder.rows.next_row(0.0, 0)
        fill(row, rec.LOOP, {"compute_s": 1e-4, "lateness_s": 0.0, "overrun": 0.0})
        recorder.commit(idle_until=-1.0)  # the loop is never idle
        deadline = time.monotonic() + 10
        while len(rec.read_log(path).messages(rec.LOOP)) < 1:
            assert time.monotonic() < deadline, "the row never reached the file"
            time.sleep(0.02)
    finally:
        recorder.close()


_KILLED_LOOP = """
import os, sys, time
from crane_hil.recording import rows
from crane_hil.recording.log import Recorder
layout = rows.LAYOUT
recorder = Recorder(sys.argv[1], {"backend": "dynamixel", "period": 0.002})
recorder.start_writer(time.monotonic)
start = time.monotonic()
os.write(1, f"start {start!r}\\n".encode())
q = layout.slice("/joint_state", "q")
present = layout.present["/joint_state"]
k = 0
while True:
    deadline = start + k * 0.002
    while time.monotonic() < deadline:
        time.sleep(2e-4)
    row = recorder.rows.next_row(k * 0.002, k)
    row[present] = 1.0
    row[q] = 0.0
    recorder.commit(idle_until=deadline + 0.002)
    os.write(1, f"{k} {time.monotonic()!r}\\n".encode())
    k += 1
"""


@pytest.mark.realtime  # the 100 ms durability is a wall-clock promise
def test_sigkilled_loop_loses_at_most_the_last_100_ms(tmp_path):
    path = tmp_path / "killed.mcap"
    due = kill_and_collect(_KILLED_LOOP, path)
    log = rec.read_log(path)
    assert log.truncated
    ticks = [m["tick"] for m in log.messages(rec.JOINT_STATE)]
    assert ticks == list(range(len(ticks)))
    assert len(ticks) >= max(due) + 1


def test_put_tick_of_a_whole_tick_fills_what_each_field_would():
    """put_tick copies a tick that has every field in one go; the row equals the one filled field
    by field (bit for bit, NaN where nothing belongs), with and without errors and saturation."""
    from types import SimpleNamespace

    from crane_hil.transport.base import ArmState, WrenchSample

    assert rows._WHOLE_TICK is not None  # the layout keeps a whole tick in one run: the one copy
    for k in range(8):
        values = {topic: random_values(topic) for topic in LAYOUT.topics if topic != rec.LOOP}
        js, cmd, task = values[rec.JOINT_STATE], values[rec.COMMAND], values[rec.TASK]
        obs, rsp, sens = values[rec.OBSERVER], values[rec.RESHAPING], values[rec.SENSOR]
        if k % 2:
            js["hardware_error"] = np.zeros(7, dtype=np.int64)
            sens["saturated"] = np.zeros(6, dtype=bool)
        rsp["active"] = bool(k % 4 < 2)
        state = ArmState.trusted(
            0.1,
            js["q"],
            js["dq"],
            js["current"],
            tuple(js["hardware_error"].tolist()),
            np.full(7, 12.0),
            np.full(7, 35.0),
        )
        output = SimpleNamespace(
            x=task["x"],
            rotation=task["rotation"].reshape(3, 3),
            x_cmd=task["x_cmd"],
            x_rsp=task["x_rsp"],
            e=task["e"],
            L_ref=obs["L_ref"],
            L_hat=obs["L_hat"],
            F_hat=obs["F_hat"],
            L_adj=rsp["L_adj"],
            reshaping_active=rsp["active"],
            gate=rsp["gate"],
        )
        sample = WrenchSample.trusted(
            0.1, sens["F"].copy(), sens["M"].copy(), tuple(sens["saturated"].tolist()), (8192,) * 6
        )
        store = rows.TickRows(block_rows=4)
        got = store.next_row(0.1, k)
        rows.put_tick(got, state, cmd["tau"], cmd["current"], cmd["saturated"], output, sample, sens["L"])
        expected = store.next_row(0.1, k)
        for topic, topic_values in values.items():
            fill(expected, topic, topic_values)
        filled = ~np.isnan(expected)
        assert np.array_equal(np.isnan(got), ~filled)
        assert np.array_equal(got[filled].view(np.int64), expected[filled].view(np.int64))


def test_a_write_error_in_the_batch_is_a_recording_error_naming_the_file(tmp_path):
    import errno

    path = tmp_path / "full.mcap"
    recorder = rec.Recorder(path, {"backend": "sim", "period": 0.002})
    row = recorder.rows.next_row(0.002, 1)
    fill(row, rec.SENSOR, random_values(rec.SENSOR))
    recorder.commit()

    def disk_full(topic, stamp, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    recorder._out._file.publish = disk_full
    with pytest.raises(rec.RecordingError, match=f"cannot write recording {path}: No space left on device"):
        recorder.close()

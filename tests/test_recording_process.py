"""The recording's writer process (``Recorder(..., writer_process=True)``, simulated runs): the same
file as in-process encoding, finished even when the loop's process is SIGKILLed, and its own
trouble reported as a RecordingError naming the file."""

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sigkill import kill_and_collect
from test_recording_rows import fill, random_values

from crane_hil.recording import log as rec
from crane_hil.recording import writer_process
from crane_hil.recording.rows import LAYOUT

META = {
    "backend": "sim",
    "period": 0.002,
    "log_time_zero_ns": 1_700_000_000_000_000_000,
    "started_at": "2026-12-15T00:00:00+00:00",
    "command_line": ["test"],
}


def record(path, writer: bool, ticks: int = 700) -> rec.Recorder:
    """A run's worth of rows (more than two batches), a write and events, the same every call."""
    rng = np.random.default_rng(3)
    with rec.Recorder(path, META, writer_process=writer) as recorder:
        recorder.start_writer(time.monotonic)  # a writer process has no thread to start
        assert recorder._thread is None or not writer
        for tick in range(ticks):
            row = recorder.rows.next_row(tick * 0.002, tick)
            for topic in LAYOUT.topics:
                fill(row, topic, random_values(topic))
            row[LAYOUT.slice(rec.JOINT_STATE, "q")] = rng.normal(size=7)
            recorder.commit()
            if tick == 300:
                recorder.event(tick * 0.002, "reshaping", "reshaping started", axis=[0, 1])
        recorder.write(rec.FAULT_LOG, 1.0, {"fault": "none", "detail": "x"})
    return recorder


def test_writer_process_writes_what_in_process_encoding_writes(tmp_path, monkeypatch):
    import test_recording_rows

    monkeypatch.setattr(test_recording_rows, "RNG", np.random.default_rng(11))
    inline = rec.read_log(record(tmp_path / "inline.mcap", writer=False).path)
    monkeypatch.setattr(test_recording_rows, "RNG", np.random.default_rng(11))
    process = rec.read_log(record(tmp_path / "process.mcap", writer=True).path)
    assert not process.truncated and not inline.truncated
    assert process.meta == inline.meta
    assert process.topics == inline.topics
    assert len(process.messages(rec.JOINT_STATE)) == 700


def ignores_sigint(pid: int) -> bool:
    lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    status = dict(line.split(":", 1) for line in lines)
    return bool(int(status["SigIgn"].strip(), 16) >> (signal.SIGINT - 1) & 1)


def test_the_writer_process_ignores_ctrl_c_and_runs_in_its_own_session(tmp_path):
    with rec.Recorder(tmp_path / "a.mcap", META, writer_process=True) as recorder:
        child = recorder._out._process
        assert os.getsid(child.pid) != os.getsid(0)  # a Ctrl-C at the terminal does not reach it
        deadline = time.monotonic() + 30
        while not ignores_sigint(child.pid):  # once started; a kill(pid) before that ends it
            assert time.monotonic() < deadline and child.poll() is None
            time.sleep(0.01)
        os.kill(child.pid, signal.SIGINT)
        for tick in range(300):
            fill(recorder.rows.next_row(tick * 0.002, tick), rec.LOOP, random_values(rec.LOOP))
            recorder.commit()
    assert child.returncode == 0
    log = rec.read_log(tmp_path / "a.mcap")
    assert not log.truncated and len(log.messages(rec.LOOP)) == 300


def test_a_killed_writer_process_is_a_recording_error_naming_the_file(tmp_path):
    path = tmp_path / "a.mcap"
    recorder = rec.Recorder(path, META, writer_process=True)
    recorder._out._process.kill()
    recorder._out._process.wait()
    with pytest.raises(
        rec.RecordingError, match=f"cannot write recording {path}: its writer process was killed by signal 9"
    ):
        for tick in range(1000):  # the next hand-over of a batch finds it gone
            recorder.rows.next_row(tick * 0.002, tick)
            recorder.commit()
    with pytest.raises(rec.RecordingError, match="killed by signal 9"):
        recorder.close()  # and so does the close: the file is not finished
    assert recorder.closed


def test_a_file_that_cannot_be_written_is_a_recording_error_in_either_mode(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(rec.RecordingError, match="cannot create recording .*run.mcap: File exists"):
        rec.Recorder(blocker / "run.mcap", META, writer_process=True)
    # a full disk: foxglove's writer reports it as a RuntimeError, not an OSError
    full = "cannot write recording /dev/full: MCAP error: I/O error"
    with pytest.raises(rec.RecordingError, match=full):
        rec.Recorder("/dev/full", META)
    recorder = rec.Recorder("/dev/full", META, writer_process=True)
    with pytest.raises(rec.RecordingError, match=full):  # on a hand-over, or at the latest the close
        for tick in range(1000):
            recorder.rows.next_row(tick * 0.002, tick)
            recorder.commit()
        recorder.close()
    assert recorder.closed


def test_extra_sinks_need_the_in_process_writer(tmp_path):
    class Sink:
        def add_channel(self, topic, schema_name, schema_json): ...
        def publish(self, topic, log_time_ns, data): ...
        def close(self): ...

    with pytest.raises(ValueError, match="extra sinks"):
        rec.Recorder(tmp_path / "a.mcap", META, sinks=[Sink()], writer_process=True)


def test_a_hand_over_cut_by_ctrl_c_is_ended_by_the_next(tmp_path, monkeypatch):
    """KeyboardInterrupt between two parts of a frame: the close sends the rest first, so the
    process never sees a torn frame and the file holds every row."""
    real_writev, calls = os.writev, []

    def interrupted_writev(fd, views):
        calls.append(len(views))
        if len(calls) == 1:  # the first batch: part of its header goes out...
            return real_writev(fd, [bytes(views[0])[:5]])
        if len(calls) == 2:  # ...then Ctrl-C lands while the write waits
            raise KeyboardInterrupt
        return real_writev(fd, views)

    recorder = rec.Recorder(tmp_path / "a.mcap", META, writer_process=True)
    monkeypatch.setattr(writer_process.os, "writev", interrupted_writev)
    with pytest.raises(KeyboardInterrupt):
        for tick in range(300):
            fill(recorder.rows.next_row(tick * 0.002, tick), rec.LOOP, random_values(rec.LOOP))
            recorder.commit()
    recorder.close()
    log = rec.read_log(tmp_path / "a.mcap")
    assert not log.truncated
    assert [m["tick"] for m in log.messages(rec.LOOP)] == list(range(recorder.rows.count))


_KILLED_SIM_LOOP = """
import os, sys, time
from crane_hil.recording import rows
from crane_hil.recording.log import Recorder
layout = rows.LAYOUT
recorder = Recorder(sys.argv[1], {"backend": "sim", "period": 0.002}, writer_process=True)
os.write(1, f"start {time.monotonic()!r}\\n".encode())
q = layout.slice("/joint_state", "q")
present = layout.present["/joint_state"]
k = 0
while True:
    time.sleep(2e-4)
    row = recorder.rows.next_row(k * 0.002, k)
    row[present] = 1.0
    row[q] = 0.0
    recorder.commit()
    os.write(1, f"{k} {time.monotonic()!r}\\n".encode())
    k += 1
"""


@pytest.mark.realtime  # the 100 ms hand-over is a wall-clock promise
def test_sigkilled_loop_the_writer_process_finishes_the_file(tmp_path):
    path = tmp_path / "killed.mcap"
    due = kill_and_collect(_KILLED_SIM_LOOP, path)
    deadline = time.monotonic() + 30
    while (log := rec.read_log(path)).truncated:  # the writer process finishes on its own
        assert time.monotonic() < deadline, "the writer process did not finish the file"
        time.sleep(0.05)
    ticks = [m["tick"] for m in log.messages(rec.JOINT_STATE)]
    assert ticks == list(range(len(ticks)))
    assert len(ticks) >= max(due) + 1


def test_a_batch_cut_by_ctrl_c_in_process_is_written_once(tmp_path):
    """Encoding in the loop's process: KeyboardInterrupt in the middle of a batch's messages. The
    close writes the rest of that batch and the rows after it; none is written twice or lost."""
    recorder = rec.Recorder(tmp_path / "a.mcap", META)
    sink = recorder._out._file
    real_publish, calls = sink.publish, []

    def interrupted_publish(topic, stamp, data):
        calls.append(topic)
        if len(calls) == 100:  # inside the first batch's messages
            raise KeyboardInterrupt
        real_publish(topic, stamp, data)

    sink.publish = interrupted_publish
    with pytest.raises(KeyboardInterrupt):
        for tick in range(600):
            row = recorder.rows.next_row(tick * 0.002, tick)
            fill(row, rec.LOOP, random_values(rec.LOOP))
            fill(row, rec.SENSOR, random_values(rec.SENSOR))
            recorder.commit()
    assert recorder.rows.count < 600  # the interrupt came from a commit's batch
    for tick in range(recorder.rows.count, recorder.rows.count + 10):  # the run's stop ticks
        fill(recorder.rows.next_row(tick * 0.002, tick), rec.LOOP, random_values(rec.LOOP))
    recorder.close()
    log = rec.read_log(tmp_path / "a.mcap")
    assert not log.truncated
    assert [m["tick"] for m in log.messages(rec.LOOP)] == list(range(recorder.rows.count))
    assert [m["tick"] for m in log.messages(rec.SENSOR)] == list(range(recorder.rows.count - 10))


def test_ctrl_c_while_the_pipe_is_full_cuts_no_frame_and_writes_every_row_once(tmp_path):
    """The writer process stopped (SIGSTOP) so that the pipe fills and the run waits for room;
    Ctrl-C then: KeyboardInterrupt comes out of the commit at once, the close hands the rest over
    once the process goes on, and the file holds every tick exactly once."""
    recorder = rec.Recorder(tmp_path / "a.mcap", META, writer_process=True)
    child = recorder._out._process
    os.kill(child.pid, signal.SIGSTOP)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            for tick in range(100_000):  # 1 kB a row: the 1 MiB pipe fills within ~5,000
                fill(recorder.rows.next_row(tick * 0.002, tick), rec.LOOP, random_values(rec.LOOP))
                recorder.commit()
        assert recorder.rows.count < 100_000
    finally:
        timer.join()
        os.kill(child.pid, signal.SIGCONT)
    recorder.close()
    log = rec.read_log(tmp_path / "a.mcap")
    assert not log.truncated
    assert [m["tick"] for m in log.messages(rec.LOOP)] == list(range(recorder.rows.count))


def test_the_writer_process_takes_the_pipe_before_the_encodings_imports():
    """Its entry point imports only the standard library before it reads the pipe: numpy, orjson
    and the MCAP writer take 150-220 ms to import here, longer than a simulated run takes to fill
    the pipe (the loop then waited on it)."""
    import subprocess
    import sys

    heavy = "{'numpy', 'orjson', 'foxglove', 'crane_hil.recording.writer_process'}"
    probe = f"import sys, crane_hil.recording.writer_main; print(sorted({heavy} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_pipe_reader_holds_what_came_in_order_and_stops_at_its_limit():
    """What is written is taken in order; with nothing taken the reader stops at its limit, so a
    writer that falls behind holds the loop back as the pipe did; the end is b''."""
    import fcntl

    from crane_hil.recording.pipe_reader import READ_BYTES, PipeReader

    read_end, write_end = os.pipe()
    limit = 256 << 10
    reader = PipeReader(read_end, max_held=limit).start()
    try:
        assert reader.take(0.01) is None  # nothing came
        os.set_blocking(write_end, False)
        pipe_size = fcntl.fcntl(write_end, fcntl.F_GETPIPE_SZ)
        data = bytes(range(256)) * 16  # 4 KiB
        sent = bytearray()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                sent += data[: os.write(write_end, data)]
            except BlockingIOError:
                if reader._held >= limit:  # the reader stopped reading: the pipe stays full
                    break
                time.sleep(0.001)
        assert reader._held >= limit
        assert len(sent) <= limit + READ_BYTES + pipe_size
        os.set_blocking(write_end, True)
        os.close(write_end)
        write_end = -1
        taken = bytearray()
        while chunk := reader.take(30):
            taken += chunk
        assert taken == sent
        assert reader.take(0.01) == b""  # and it stays ended
    finally:
        if write_end >= 0:
            os.close(write_end)
        os.close(read_end)

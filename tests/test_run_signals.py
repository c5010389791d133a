"""Signals during `crane-hil run --sim --realtime`: the run stops the motors, closes the recording
and exits 130 (SIGINT), 143 (SIGTERM) or 129 (SIGHUP: the terminal went away); the log is readable
up to the signal."""

import json
import signal
import subprocess
import sys
import time

import pytest

from crane_hil.recording.log import read_log


def _ignore_sigint() -> None:  # as a shell without job control starts a background command
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize(
    ("sig", "code", "started_ignoring_sigint"),
    [(signal.SIGINT, 130, False), (signal.SIGTERM, 143, False), (signal.SIGHUP, 129, False),
     (signal.SIGINT, 130, True)],  # `kill -INT` reaches a driver started in a script's background
)
def test_signal_stops_the_run_and_keeps_the_recording(sig, code, started_ignoring_sigint, tmp_path):
    log = tmp_path / "run.mcap"
    # a run far longer than the test, so the signal lands mid-run however slow the host; so long
    # a run also shows that reserving its rows does not let the arm fall before the start
    proc = subprocess.Popen([sys.executable, "-m", "crane_hil", "run", "--sim", "--realtime",
                             "--duration", "600", "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            preexec_fn=_ignore_sigint if started_ignoring_sigint else None)
    deadline = time.monotonic() + 60
    while not (log.exists() and log.stat().st_size > 200_000):  # ~0.3 s of ticks recorded
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline
        time.sleep(0.02)
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    # a controlled stop (IEC 60204-1 category 2): the simulated servos hold the arm
    assert "arm held by the servos' position control" in err and "Traceback" not in err
    recording = read_log(log)
    assert not recording.truncated
    ticks = recording.topics["/joint_state"]
    kinds = [e["kind"] for e in recording.topics["/events"]]
    assert kinds[-1] == "stop" and "interrupted by signal" in [e["message"] for e in
                                                                recording.topics["/events"]]
    # nothing recorded before the signal is lost: every tick that ran up to the last one is there
    # (the loop skips deadlines that passed, so tick numbers may jump; each tick that ran has its
    # /loop timing and its /joint_state row)
    assert ticks[-1]["t"] > 0.1
    ran = [m["tick"] for m in recording.topics["/loop"]]
    numbers = [m["tick"] for m in ticks]
    assert numbers == sorted(set(numbers))
    assert set(ran) <= set(numbers) and numbers[: len(ran)] == ran
    assert time.monotonic() - sent < 30


def test_a_sigkilled_run_is_summarised_as_cut_not_completed(tmp_path):
    # the writer process outlives the run's process and finishes the file, footer included; with
    # no stop event the run still did not complete, and its summary must not say so
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "crane_hil", "run", "--sim", "--realtime",
                             "--duration", "600", "--log", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.monotonic() + 60
    while not (log.exists() and log.stat().st_size > 200_000):  # ~0.3 s of ticks recorded
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.kill()
    proc.communicate(timeout=30)
    while (recording := read_log(log)).truncated:  # the writer process finishes on its own
        assert time.monotonic() < deadline + 30, "the writer process did not finish the file"
        time.sleep(0.05)
    assert "stop" not in [e["kind"] for e in recording.topics["/events"]]
    out = tmp_path / "killed.json"
    done = subprocess.run([sys.executable, "-m", "crane_hil", "export", str(log), "--summary",
                           str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads(out.read_text())
    assert summary["ended"] == "log cut" and summary["ended_at_t"] is None
    assert summary["truncated"] is False and summary["e_ss_z"] is None
    last = recording.topics["/joint_state"][-1]["t"]
    assert summary["steady_state_note"].startswith(
        f"none: the run ended without a stop event (its log is cut at {last:.3f} s), ")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_the_summary_is_written_waits_for_it(sig, code, tmp_path, monkeypatch, capsys):
    """The run is over (arm held, recording closed) when the summary is computed: a signal then
    waits until the summary is printed and written, then gives its exit code. It used to arrive
    after the run's handlers were put back: SIGTERM killed the process with no summary."""
    import os

    from crane_hil.cli import main
    from crane_hil.recording import summary as summary_module

    summarize = summary_module.summarize_recorder

    def summarize_then_signalled(recorder):
        os.kill(os.getpid(), sig)  # delivered here, in the main thread, as from a terminal
        return summarize(recorder)

    monkeypatch.setattr(summary_module, "summarize_recorder", summarize_then_signalled)
    log = tmp_path / "run.mcap"
    code_seen = main(["run", "--sim", "--duration", "0.2", "--log", str(log)])
    err = capsys.readouterr().err
    assert code_seen == code, err
    assert "while the summary was written; it is complete" in err
    summary = json.loads(log.with_suffix(".summary.json").read_text())
    assert summary["ended"] == "completed" and summary["ticks"] == 101
    assert signal.getsignal(signal.SIGTERM) is not None  # the handlers are put back

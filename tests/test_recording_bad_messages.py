"""Recordings whose JSON messages crane-hil's readers cannot use (another tool or version wrote
them): export, plot and the summary stop with one LogReadError line naming the file, the topic and
the field, never a KeyError / ValueError / IndexError / TypeError traceback. Found by an audit of
bad input. The files are written with the ``mcap`` package's own writer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from crane_hil.recording import log as rec
from crane_hil.recording.summary import summarize

PERIOD = 0.002


def _joint_state(k: int) -> dict:
    return {
        "t": k * PERIOD,
        "tick": k,
        "q": [0.1] * 7,
        "dq": [0.0] * 7,
        "current": [0.0] * 7,
        "hardware_error": [0] * 7,
    }


def write_mcap(path: Path, messages: list[tuple[str, object]]) -> Path:
    """``messages``: (topic, JSON value) in order, one channel per topic."""
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start()
        channels: dict[str, int] = {}
        for i, (topic, value) in enumerate(messages):
            if topic not in channels:
                schema = writer.register_schema(topic, "jsonschema", b"{}")
                channels[topic] = writer.register_channel(topic, "json", schema)
            writer.add_message(channels[topic], i, json.dumps(value).encode(), i)
        writer.finish()
    return path


META = {"crane_hil_version": "0", "backend": "sim", "period": PERIOD, "started_at": "now"}
TICKS = [(rec.JOINT_STATE, _joint_state(k)) for k in range(3)]


def _without_t(message: dict) -> dict:
    return {key: value for key, value in message.items() if key != "t"}


BAD = {
    "no t": (
        [(rec.META, META), (rec.JOINT_STATE, _without_t(_joint_state(0))), *TICKS],
        "/joint_state message 1: no field t (the run time, s)",
    ),
    "string value": (
        [(rec.META, META), *TICKS, (rec.JOINT_STATE, {**_joint_state(3), "q": ["x"] * 7})],
        "/joint_state message 4: q[0] = 'x': must be number or null",
    ),
    "string t": (
        [(rec.META, META), (rec.JOINT_STATE, {**_joint_state(0), "t": "0.0"}), *TICKS],
        "/joint_state message 1: t = '0.0': must be number",
    ),
    "short array": (
        [(rec.META, META), (rec.JOINT_STATE, {**_joint_state(0), "dq": [0.0, 0.0]})],
        "/joint_state message 1: dq has 2 items: must have 7",
    ),
    "meta not an object": ([(rec.META, [1, 2, 3]), *TICKS], "/meta message 1: not a JSON object: [1, 2, 3]"),
    "config not an object": (
        [(rec.META, {**META, "config": "none"}), *TICKS],
        "/meta message 1: config = 'none': must be object",
    ),
    "beta1 a string": (
        [(rec.META, {**META, "config": {"injury": {"beta1": "22.7", "beta2": 3.7}}}), *TICKS],
        "/meta message 1: config.injury.beta1 = '22.7': must be number",
    ),
    "l_index short": (
        [(rec.META, {**META, "config": {"control": {"l_index": [1.0, 2.0]}}}), *TICKS],
        "/meta message 1: config.control.l_index has 2 items: must have at least 6",
    ),
    "detected_at a string": (
        [
            (rec.META, META),
            *TICKS,
            (rec.EVENTS, {"t": 0.004, "kind": "fault", "message": "x", "data": {"detected_at": "soon"}}),
        ],
        "/events message 1: data.detected_at = 'soon': must be number or null",
    ),
}


@pytest.mark.parametrize("name", BAD)
def test_read_log_names_the_file_topic_and_field(name, tmp_path):
    messages, expected = BAD[name]
    path = write_mcap(tmp_path / "bad.mcap", messages)
    with pytest.raises(rec.LogReadError) as info:
        summarize(rec.read_log(path))
    assert str(info.value) == f"{path}: {expected}"


@pytest.mark.parametrize("command", ["export", "plot"])
@pytest.mark.parametrize("name", ["no t", "string value", "short array", "meta not an object"])
def test_export_and_plot_give_one_line_exit_1(command, name, tmp_path):
    messages, expected = BAD[name]
    path = write_mcap(tmp_path / "bad.mcap", messages)
    out = ["--csv", str(tmp_path / "x.csv")] if command == "export" else ["--out", str(tmp_path / "p")]
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", command, str(path), *out],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert expected in done.stderr and str(path) in done.stderr


def test_a_well_formed_file_from_another_writer_reads(tmp_path):
    path = write_mcap(tmp_path / "good.mcap", [(rec.META, META), *TICKS])
    summary = summarize(rec.read_log(path))
    assert summary["ticks"] == 3 and summary["backend"] == "sim"

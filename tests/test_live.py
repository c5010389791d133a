"""``crane-hil run --sim --live`` as a user runs it, watched by a plain WebSocket client.

The client speaks the Foxglove WebSocket protocol by hand (``websockets``, no Foxglove code): it
offers both subprotocols, reads ``serverInfo`` and ``advertise``, subscribes and decodes a message.
The run is simulated (no wall-clock deadlines to miss on a loaded host) and long, and is stopped
with Ctrl-C once the checks are done; every wait has a generous timeout and none is a sleep.
"""

from __future__ import annotations

import json
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading

import pytest

from crane_hil.recording import log as rec

websockets_sync = pytest.importorskip("websockets.sync.client")

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
TIMEOUT = 60.0  # s: readiness and each message; generous for a loaded 2-core host


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line)
    out.put(None)


def _wait_for(lines: queue.Queue, text: str, seen: list[str]) -> str:
    while True:
        line = lines.get(timeout=TIMEOUT)
        if line is None:
            raise AssertionError(f"the run ended before printing {text!r}: {''.join(seen)}")
        seen.append(line)
        if text in line:
            return line


def _json_op(ws, op: str) -> dict:
    while True:
        frame = ws.recv(timeout=TIMEOUT)
        if isinstance(frame, str) and json.loads(frame)["op"] == op:
            return json.loads(frame)


def test_live_view_serves_the_recording_channels_and_the_arm(tmp_path):
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "crane_hil",
            "run",
            "--sim",
            "--duration",
            "600",
            "--live",
            "--live-port",
            str(port),
            "--log",
            str(tmp_path / "live.mcap"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc.stderr, lines), daemon=True).start()
    seen: list[str] = []
    try:
        ready = _wait_for(lines, "live view: ws://", seen)
        assert f"ws://127.0.0.1:{port}" in ready
        with websockets_sync.connect(
            f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=TIMEOUT
        ) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            info = _json_op(ws, "serverInfo")
            assert info["name"] == "crane-hil"
            advertised = _json_op(ws, "advertise")["channels"]
            by_topic = {channel["topic"]: channel for channel in advertised}
            recorded = set(rec.TOPICS)
            assert recorded | {"/tf", "/scene"} <= set(by_topic)
            joint_state = by_topic[rec.JOINT_STATE]
            assert joint_state["encoding"] == "json"
            assert joint_state["schemaEncoding"] == "jsonschema"
            assert json.loads(joint_state["schema"])["properties"]["q"]["minItems"] == 7
            assert by_topic["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert by_topic["/scene"]["schemaName"] == "foxglove.SceneUpdate"

            subscriptions = {1: rec.JOINT_STATE, 2: "/tf"}
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": sub, "channelId": by_topic[topic]["id"]}
                            for sub, topic in subscriptions.items()
                        ],
                    }
                )
            )
            got: dict[str, bytes] = {}
            while len(got) < len(subscriptions):
                frame = ws.recv(timeout=TIMEOUT)
                if isinstance(frame, bytes) and frame[0] == 1:  # opcode 1: message data
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    got.setdefault(subscriptions[sub], frame[13:])
                    assert log_time > 1_600_000_000 * 10**9  # the wall clock, not 1970
            state = json.loads(got[rec.JOINT_STATE])
            assert len(state["q"]) == 7 and state["tick"] >= 0
            assert len(got["/tf"]) > 100  # ten link poses, protobuf-encoded
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=TIMEOUT) == 130
        _wait_for(lines, "live view: sent", seen)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_live_options_need_live_and_a_valid_port(tmp_path):
    for args, message in (
        (["--live-port", "9000"], "--live-port needs --live"),
        (["--live", "--live-port", "70000"], "0..65535"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "crane_hil", "run", "--sim", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2
        assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_frame_poses_put_the_tcp_where_forward_kinematics_does():
    import numpy as np

    from crane_hil.model.postures import START_POSTURE_DEG
    from crane_hil.model.robot import RobotModel
    from crane_hil.recording.live import TF_FRAMES

    model = RobotModel.from_mjcf()
    q = np.deg2rad(START_POSTURE_DEG)
    poses = dict(zip(TF_FRAMES, model.frame_poses(q, TF_FRAMES), strict=True))
    position, rotation = model.fk(q)
    assert np.allclose(poses["tcp"][0], position, atol=1e-12)
    assert np.allclose(poses["tcp"][0], [0.32043, 0.0, 0.15942], atol=5e-4)  # the article's TCP
    for _, quaternion in poses.values():
        assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-12
    x, y, z, w = poses["tcp"][1]  # tool z points down: R[2, 2] = 1 - 2(x^2 + y^2) = -1
    assert 1.0 - 2.0 * (x * x + y * y) == pytest.approx(rotation[2, 2], abs=1e-12)

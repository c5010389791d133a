"""A live view of a run over the Foxglove WebSocket protocol (foxglove-sdk), as a recording sink.

:class:`LiveView` is a :class:`~crane_hil.recording.log.RecordSink`: the recorder calls it from its
writer side (never from the tick) with every message it writes, the same JSON bytes that go into
the MCAP file, and the view only appends them to a bounded queue (no encoding, no socket). A
publisher thread drains the queue into one foxglove-sdk channel per recording topic (same names,
same JSON schemas) and, from ``/joint_state``, adds what Foxglove's 3D panel needs to
show the arm moving:

- ``/tf`` (``foxglove.FrameTransforms``): the pose of every link of the controller's Pinocchio
  model (``base``, ``link1`` .. ``link6``, ``flange``, ``impactor``, ``tcp``) in the frame ``world``;
- ``/scene`` (``foxglove.SceneUpdate``): the arm as a line through its joint origins to the TCP,
  and the dummy block on the force sensor.

Both are sent at most ``scene_rate`` times a second of run time (the joint states themselves go out
at the loop rate). When the queue is full (no client keeps up, or the publisher thread does not get
the interpreter often enough) new messages are dropped and counted, never waited for:
``dropped`` at the end says how many. The foxglove-sdk server also keeps a per-client backlog
(1024 messages) and drops the oldest for a client that reads too slowly; those drops happen inside
the SDK and are not counted here.

Message times (``log_time``) are the recording's own: ns since the Unix epoch.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from crane_hil.errors import CraneHilError
from crane_hil.recording import log as rec

#: dummy block on the force sensor (sim/clamp_scene.xml): centre x, y and top z, half sizes, m
_DUMMY_CENTRE_XY = (0.32043, 0.0)
_DUMMY_TOP_Z = 0.070
_DUMMY_HALF = (0.025, 0.025, 0.015)
#: the model's frames sent on /tf, base to tool
TF_FRAMES = ("base", "link1", "link2", "link3", "link4", "link5", "link6", "flange", "impactor", "tcp")
WORLD_FRAME = "world"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"


#: q (rad, (7,)), frame names -> per frame ((x, y, z), (qx, qy, qz, qw)) in the base frame
FramePoses = Callable[[np.ndarray, tuple[str, ...]], list[tuple[tuple[float, ...], tuple[float, ...]]]]


class LiveViewError(CraneHilError):
    """The live view cannot start (foxglove-sdk missing, address in use): exit code 1."""


def _import_foxglove():
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as exc:
        raise LiveViewError(
            "--live needs foxglove-sdk, which is not installed: pip install 'foxglove-sdk>=0.30,<1'"
        ) from exc
    return foxglove, channels, messages


class LiveView:
    """Serves a run on ``ws://host:port`` while it happens. Use as a recorder sink; ``close()`` at
    the end (idempotent). ``port`` is the port actually bound (``port=0`` picks a free one).

    frame_poses: ``frame_poses(q, names)`` -> per frame ((x, y, z) m, (qx, qy, qz, qw)) in the
        base frame, e.g. a :meth:`crane_hil.model.robot.RobotModel.frame_poses` of a model of its
        own (it is called from the publisher thread); None: no /tf and /scene.
    queue_size: messages held for the publisher thread; beyond it new messages are dropped.
    scene_rate: /tf and /scene per second of run time, Hz.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        frame_poses: FramePoses | None = None,
        queue_size: int = 8192,
        scene_rate: float = 50.0,
    ) -> None:
        foxglove, channels, messages = _import_foxglove()

        self._fg, self._msg = foxglove, messages
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        # every topic a recording can have, from the start: a Foxglove layout finds its topics
        # before the run writes them (and a clean run never writes /fault_log)
        for topic, schema in rec.TOPICS.items():
            self.add_channel(topic, schema["title"], json.dumps(schema).encode())
        self._tf = channels.FrameTransformsChannel(TF_TOPIC, context=self._context)
        self._scene = channels.SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        try:
            self._server = foxglove.start_server(
                name="crane-hil", host=host, port=port, context=self._context
            )
        except Exception as exc:  # the SDK raises its own RuntimeError for a bind failure
            raise LiveViewError(f"cannot serve the live view on {host}:{port}: {exc}") from exc
        self.host = host
        self.port = int(self._server.port)
        self._frame_poses = frame_poses
        self._queue: deque[tuple[str, int, bytes]] = deque()
        self.queue_size = int(queue_size)
        self._scene_period_ns = int(1e9 / scene_rate)
        self._last_scene_ns = -self._scene_period_ns
        self.offered = 0
        self.dropped = 0
        self.sent = 0
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._publish, name="crane-hil-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # the sink side (the recorder's writer) ----------------------------------------------------

    def add_channel(self, topic: str, schema_name: str, schema_json: bytes) -> None:
        """A channel for ``topic`` with the recording's JSON schema (once per topic)."""
        if topic in self._channels:
            return
        schema = self._fg.Schema(name=schema_name, encoding=rec.SCHEMA_ENCODING, data=schema_json)
        self._channels[topic] = self._fg.Channel(
            topic, message_encoding=rec.MESSAGE_ENCODING, schema=schema, context=self._context
        )

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Queue one recorded message for the live view, or count it dropped if the queue is full."""
        self.offered += 1
        if len(self._queue) >= self.queue_size:
            self.dropped += 1
            return
        self._queue.append((topic, log_time_ns, data))

    # the publisher thread -----------------------------------------------------------------------

    def _publish(self) -> None:
        queue = self._queue
        while True:
            try:
                topic, stamp, data = queue.popleft()
            except IndexError:
                if self._stop.is_set():
                    return
                self._stop.wait(0.005)
                continue
            channel = self._channels.get(topic)
            if channel is not None:
                channel.log(data, log_time=stamp)
                self.sent += 1
            if (
                topic == rec.JOINT_STATE
                and stamp - self._last_scene_ns >= self._scene_period_ns
                and self._frame_poses is not None
                and (self._tf.has_sinks() or self._scene.has_sinks())
            ):
                self._last_scene_ns = stamp
                self._publish_arm(json.loads(data)["q"], stamp)

    def _publish_arm(self, q: list[float | None], stamp: int) -> None:
        if any(value is None for value in q):  # a non-finite state was recorded as null
            return
        m = self._msg
        timestamp = m.Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000)
        upright = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        transforms, origins = [], []
        poses = self._frame_poses(np.asarray(q, dtype=float), TF_FRAMES)
        for name, ((x, y, z), (qx, qy, qz, qw)) in zip(TF_FRAMES, poses, strict=True):
            transforms.append(
                m.FrameTransform(
                    timestamp=timestamp,
                    parent_frame_id=WORLD_FRAME,
                    child_frame_id=name,
                    translation=m.Vector3(x=x, y=y, z=z),
                    rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
                )
            )
            origins.append((x, y, z))
        self._tf.log(m.FrameTransforms(transforms=transforms), log_time=stamp)
        arm = m.SceneEntity(
            timestamp=timestamp,
            frame_id=WORLD_FRAME,
            id="arm",
            lines=[
                m.LinePrimitive(
                    points=[m.Point3(x=x, y=y, z=z) for x, y, z in origins],
                    thickness=0.012,
                    color=m.Color(r=0.9, g=0.9, b=0.95, a=1.0),
                )
            ],
            spheres=[
                m.SpherePrimitive(
                    pose=m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=upright),
                    size=m.Vector3(x=0.02, y=0.02, z=0.02),
                    color=m.Color(r=0.2, g=0.5, b=0.9, a=1.0),
                )
                for x, y, z in origins
            ],
        )
        dummy = m.SceneEntity(
            timestamp=timestamp,
            frame_id=WORLD_FRAME,
            id="dummy",
            cubes=[
                m.CubePrimitive(
                    pose=m.Pose(
                        position=m.Vector3(
                            x=_DUMMY_CENTRE_XY[0], y=_DUMMY_CENTRE_XY[1], z=_DUMMY_TOP_Z - _DUMMY_HALF[2]
                        ),
                        orientation=upright,
                    ),
                    size=m.Vector3(x=2 * _DUMMY_HALF[0], y=2 * _DUMMY_HALF[1], z=2 * _DUMMY_HALF[2]),
                    color=m.Color(r=0.95, g=0.6, b=0.3, a=0.8),
                )
            ],
        )
        self._scene.log(m.SceneUpdate(entities=[arm, dummy]), log_time=stamp)

    # lifecycle ----------------------------------------------------------------------------------

    def close(self, timeout: float = 5.0) -> None:
        """Send what is queued (up to ``timeout`` s), then stop the server. Idempotent; the
        recorder calls it when it closes."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout)
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

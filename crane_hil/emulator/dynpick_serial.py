"""A byte-level DynPick WEF-6A200 on a pseudo-terminal, backed by a plant's sensor wrench.

The emulator opens a pty, keeps its slave end open (the master reads EIO once every slave fd is
closed) and in raw mode, and answers the single-character commands a WEF-6A200 understands
(facts/dynpick-force-sensor.md 1.3): ``R`` one record, ``S``/``E`` start/stop streaming, ``O``
offset reset, ``p`` sensitivities, ``V`` version text, ``T`` temperature, ``nF`` filter points
(``0F`` asks).
Records carry ``plant.sensor_wrench()`` in counts with a realistic unloaded offset, Gaussian noise
and quantisation (:func:`~crane_hil.transport.dynpick.protocol.wrench_to_counts`).

Assumptions where the sources are silent [inference]: the ``V`` text below is made up (no real
reply is public); after ``nF`` the emulator sends a stray 3-byte echo (S1's changelog reports stray
bytes after configuration commands, without their content); ``S`` streams at ``stream_rate_hz``.
"""

from __future__ import annotations

import collections
import errno
import math
import os
import select
import threading
import time
from collections.abc import Callable

import numpy as np

from crane_hil.emulator.server import PtyServer
from crane_hil.profiles.dynpick import DynPickProfile, load_dynpick_profile
from crane_hil.sim.interface import Plant
from crane_hil.transport.dynpick.protocol import (
    encode_record,
    encode_sensitivity_reply,
    wrench_to_counts,
)

DEFAULT_VERSION_TEXT = "DynPick WEF-6A200-4-RCD\r\ncrane-hil emulator, firmware EMU-1.0\r\n"
FAULT_KINDS = ("silent", "freeze", "saturate", "garble")

WrenchSource = Plant | Callable[[], np.ndarray]


def _read_wrench(source: WrenchSource) -> np.ndarray:
    if isinstance(source, Plant):
        with source.lock:
            return np.asarray(source.sensor_wrench(), dtype=float)
    return np.asarray(source(), dtype=float)


def default_offsets(profile: DynPickProfile, seed: int) -> np.ndarray:
    """Unloaded counts per axis, drawn within zero_count +- zero_tolerance (the datasheet band)."""
    rng = np.random.default_rng(seed + 7919)
    span = profile.zero_tolerance
    return profile.zero_count + rng.integers(-span, span + 1, 6)


class DynPickSensingElement:
    """The sensor's analogue side and its faults: wrench -> (6,) counts, shared by both emulators.

    source: a :class:`Plant` (read under ``plant.lock``) or a callable returning (6,) = (F [N],
    M [N*m]) in the sensor frame. offset_counts: (6,) unloaded counts (default: drawn in the
    datasheet band, not 8192). noise_counts: Gaussian noise, counts (standard deviation).
    """

    def __init__(
        self,
        source: WrenchSource,
        profile: DynPickProfile,
        noise_counts: float = 1.0,
        offset_counts=None,
        seed: int = 0,
        sensitivity=None,
    ) -> None:
        self.source = source
        self.profile = profile
        self.noise_counts = float(noise_counts)
        self.sensitivity = np.array(
            profile.sensitivity if sensitivity is None else sensitivity, dtype=float
        )
        self.offset = np.array(
            default_offsets(profile, seed) if offset_counts is None else offset_counts, dtype=float
        )
        if self.offset.shape != (6,) or self.sensitivity.shape != (6,):
            raise ValueError("offset_counts and sensitivity must have 6 entries")
        self.filter_points = 1
        self._rng = np.random.default_rng(seed)
        self._history: collections.deque[np.ndarray] = collections.deque(maxlen=8)
        self._lock = threading.Lock()
        self._faults: dict[str, dict] = {}
        self._garble_turn = 0
        self.last_counts: np.ndarray | None = None

    # --- faults ---
    def inject(self, kind: str, **options) -> None:
        """Start a fault: "silent" (no answers), "freeze" (repeat the last record), "saturate"
        (``axis`` 0..5, ``level`` "high" or "low"), "garble" (corrupt the next ``count``
        replies)."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        if kind == "saturate":
            axis, level = int(options.get("axis", 2)), options.get("level", "high")
            if not 0 <= axis <= 5 or level not in ("high", "low"):
                raise ValueError("saturate needs axis 0..5 and level 'high' or 'low'")
            with self._lock:
                self._faults.setdefault("saturate", {})[axis] = level
            return
        if kind == "garble":
            count = options.get("count", 1)
            if not (count == math.inf or float(count).is_integer()) or count < 1:
                raise ValueError(f"garble needs a whole count >= 1 or math.inf (all), got {count!r}")
            # math.inf (count=all): every reply from now on; a count is whole, so it reaches 0
            options = {"count": count if count == math.inf else int(count)}
        with self._lock:
            self._faults[kind] = options

    def clear_faults(self, kind: str | None = None) -> None:
        with self._lock:
            if kind is None:
                self._faults.clear()
            else:
                self._faults.pop(kind, None)

    def fault(self, kind: str) -> bool:
        with self._lock:
            return kind in self._faults

    def take_garble(self) -> bool:
        """True if this reply is to be corrupted (uses up one of the ``count``)."""
        with self._lock:
            garble = self._faults.get("garble")
            if not garble:
                return False
            garble["count"] -= 1
            if garble["count"] <= 0:
                del self._faults["garble"]
            return True

    # --- sensing ---
    def counts(self) -> np.ndarray:
        """The next sample's (6,) counts: offset + S*w, moving average, noise, saturation faults."""
        if self.fault("freeze") and self.last_counts is not None:
            return self.last_counts
        linear = self.offset + self.sensitivity * _read_wrench(self.source)
        self._history.append(linear)
        averaged = np.mean(list(self._history)[-self.filter_points :], axis=0)
        noise = self.noise_counts / np.sqrt(self.filter_points)
        counts = wrench_to_counts(np.zeros(6), self.profile, averaged, self._rng, noise)
        with self._lock:
            for axis, level in self._faults.get("saturate", {}).items():
                counts[axis] = self.profile.max_count if level == "high" else 0
        self.last_counts = counts
        return counts

    def hardware_zero(self) -> None:
        """``O``: the present load reads as the nominal zero from now on."""
        load = self.sensitivity * _read_wrench(self.source)
        self.offset = np.rint(self.profile.zero_count - load)
        self._history.clear()

    def garble_bytes(self, frame: bytes) -> bytes:
        """One of three corruptions, in turn: a bad hex digit, a lost LF, a truncated record."""
        choice, self._garble_turn = self._garble_turn % 3, self._garble_turn + 1
        if choice == 0:
            return frame[:5] + b"G" + frame[6:]
        if choice == 1:
            return frame[:-1]
        return frame[:12] + b"\r\n"


class DynPickSerialEmulator(PtyServer):
    """A WEF-6A200 on a pty. ``start()`` returns the slave path a driver opens; ``stop()`` ends it.

    plant: a :class:`Plant` or a callable giving the sensor-frame wrench (6,). noise_counts,
    offset_counts, seed: see :class:`DynPickSensingElement`. sensitivity: (6,) LSB/unit the
    emulated sensor has (default the profile's); sensitivities_reply: whether it answers ``p``
    (some models do not). temperature: degC for ``T``. stream_rate_hz: records/s after ``S``.
    ``received`` counts the commands seen (e.g. ``"O"``).
    """

    thread_name = "dynpick-serial-emulator"
    blocking_master = False

    def __init__(
        self,
        plant: WrenchSource,
        profile: str | DynPickProfile = "dynpick_wef6a200",
        noise_counts: float = 1.0,
        offset_counts=None,
        seed: int = 0,
        sensitivities_reply: bool = True,
        version_text: str = DEFAULT_VERSION_TEXT,
        sensitivity=None,
        temperature: float = 25.0,
        stream_rate_hz: float = 1000.0,
    ) -> None:
        super().__init__()
        self.profile = (
            profile if isinstance(profile, DynPickProfile) else load_dynpick_profile(profile)
        )
        self.element = DynPickSensingElement(
            plant, self.profile, noise_counts, offset_counts, seed, sensitivity
        )
        self.sensitivities_reply = sensitivities_reply
        self.version_text = version_text
        self.temperature = float(temperature)
        self.stream_period = 1.0 / float(stream_rate_hz)
        self.received: collections.Counter[str] = collections.Counter()
        self.dropped_bytes = 0
        self.streaming = False
        self._record_number = 0
        self._last_frame: bytes | None = None
        self._pending_digit: str | None = None

    def inject(self, kind: str, **options) -> None:
        """Fault hook: see :meth:`DynPickSensingElement.inject` ("silent", "freeze", "saturate",
        "garble")."""
        self.element.inject(kind, **options)

    def clear_faults(self, kind: str | None = None) -> None:
        self.element.clear_faults(kind)

    # --- the thread ---
    def _serve(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, next_frame - now) if self.streaming else 0.02
            ready, _, _ = select.select([self._master], [], [], wait)
            if ready:
                try:
                    data = os.read(self._master, 256)
                except BlockingIOError:
                    data = b""
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        raise
                    data = b""  # no slave open right now: nothing to answer
                    time.sleep(0.005)
                was_streaming = self.streaming
                for byte in data:
                    self._command(chr(byte))
                if self.streaming and not was_streaming:
                    next_frame = time.monotonic()
            if self.streaming and time.monotonic() >= next_frame:
                self._send_record()
                next_frame += self.stream_period
                if time.monotonic() - next_frame > self.stream_period:
                    next_frame = time.monotonic() + self.stream_period  # fell behind: no burst

    def _command(self, char: str) -> None:
        if char in "\r\n ":
            return
        self.received[char] += 1
        if self._pending_digit is not None:
            digit, self._pending_digit = self._pending_digit, None
            if char == "F":
                self._filter_command(int(digit))
                return
        if char.isdigit():
            self._pending_digit = char
            return
        if self.element.fault("silent"):
            if char in "SE":
                self.streaming = char == "S"
            return
        if char == "R":
            self._send_record()
        elif char == "S":
            self.streaming = True
        elif char == "E":
            self.streaming = False
        elif char == "O":
            self.element.hardware_zero()
        elif char == "p":
            if self.sensitivities_reply:
                self._write(encode_sensitivity_reply(self.element.sensitivity))
        elif char == "V":
            self._write(self.version_text.encode("ascii", "replace"))
        elif char == "T":
            self._write(f"{round(self.temperature * 16) & 0xFFFF:04X}\r\n".encode("ascii"))

    def _filter_command(self, points: int) -> None:
        if self.element.fault("silent"):
            return
        if points == 0:
            self._write(f"{self.element.filter_points}\r\n".encode("ascii"))
        elif points in self.profile.filter_points:
            self.element.filter_points = points
            self._write(f"{points}\r\n".encode("ascii"))  # the stray bytes S1 flushes

    def _send_record(self) -> None:
        if self.element.fault("silent"):
            return
        if self.element.fault("freeze") and self._last_frame is not None:
            frame = self._last_frame
        else:
            frame = encode_record(self._record_number, self.element.counts())
            self._record_number = (self._record_number + 1) % 10
            self._last_frame = frame
        if self.element.take_garble():
            frame = self.element.garble_bytes(frame)
        self._write(frame)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._master, view)
            except (BlockingIOError, OSError):
                self.dropped_bytes += len(view)  # host not reading: the pty buffer is full
                return
            view = view[written:]

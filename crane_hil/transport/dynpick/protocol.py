"""DynPick wire format and count conversion, shared by the drivers, the emulators and the simulated
sensor (facts/dynpick-force-sensor.md section 1).

Serial data record (reply to ``R``, and each frame of ``S``), 27 bytes, no checksum::

    N HHHH HHHH HHHH HHHH HHHH HHHH CR LF     N: record number 0..9; H: hex, Fx Fy Fz Mx My Mz

Counts are 14-bit (0..16383) with the nominal zero at 8192; SI values are [facts 1.5]::

    F_i = (count_i - zero_i) / S_i      S_i in LSB/N (forces), LSB/(N*m) (moments)
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

from crane_hil.errors import ConfigError
from crane_hil.profiles.dynpick import CanLayout, DynPickProfile
from crane_hil.transport.base import WrenchSample
from crane_hil.vectors import cross3

RECORD_LENGTH = 27
_TERMINATOR = b"\r\n"
_HEX = frozenset(b"0123456789abcdefABCDEF")
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


@dataclass(frozen=True)
class Record:
    """One parsed data record: ``number`` 0..9 and the six raw ``counts`` (Fx Fy Fz Mx My Mz)."""

    number: int
    counts: tuple[int, int, int, int, int, int]


def encode_record(record_number: int, counts) -> bytes:
    """The 27-byte record a DynPick sends: digit, 6 x 4 uppercase hex digits, CR LF."""
    values = [int(c) for c in counts]
    if len(values) != 6:
        raise ValueError(f"a record carries 6 counts, got {len(values)}")
    if not 0 <= record_number <= 9:
        raise ValueError(f"record number must be 0..9, got {record_number}")
    if any(not 0 <= v <= 0xFFFF for v in values):
        raise ValueError(f"counts must fit 4 hex digits, got {values}")
    return f"{record_number}{''.join(f'{v:04X}' for v in values)}\r\n".encode("ascii")


def decode_record(line: bytes, max_count: int | None = 16383) -> Record | None:
    """Parse one complete record (27 bytes ending in CR LF); None if it is not a valid record.

    Lowercase hex is accepted. Counts above ``max_count`` (a 14-bit sensor never sends them) make
    the record invalid; ``max_count=None`` accepts any 16-bit value.
    """
    if len(line) != RECORD_LENGTH or line[-2:] != _TERMINATOR:
        return None
    digit, body = line[0], line[1:25]
    if not 0x30 <= digit <= 0x39 or not _HEX.issuperset(body):
        return None
    counts = tuple(int(body[i : i + 4], 16) for i in range(0, 24, 4))
    if max_count is not None and max(counts) > max_count:
        return None
    return Record(digit - 0x30, counts)  # type: ignore[arg-type]


class RecordParser:
    """Incremental parser for a byte stream of records: resynchronises on CR LF.

    ``feed(data)`` returns the complete valid records found so far, oldest first. Every LF ends a
    line; a line whose last 27 bytes are a valid record yields it (leading garbage before it counts
    as one malformed chunk); any other line counts as malformed and yields nothing. Bytes that pile
    up without an LF for longer than a few records are dropped and counted too. ``malformed`` is
    the running count of such rejected chunks; ``records`` the count of good ones.
    """

    def __init__(self, max_count: int | None = 16383, max_pending: int = 4 * RECORD_LENGTH) -> None:
        self.max_count = max_count
        self.max_pending = max_pending
        self.malformed = 0
        self.records = 0
        self._pending = bytearray()

    def feed(self, data: bytes) -> list[Record]:
        self._pending += data
        out: list[Record] = []
        while (end := self._pending.find(b"\n")) >= 0:
            line = bytes(self._pending[: end + 1])
            del self._pending[: end + 1]
            record = decode_record(line[-RECORD_LENGTH:], self.max_count)
            if record is None:
                self.malformed += 1
                continue
            if len(line) > RECORD_LENGTH:
                self.malformed += 1
            out.append(record)
        if len(self._pending) > self.max_pending:
            # no LF for several record lengths: keep only what could still be the start of one
            del self._pending[: -(RECORD_LENGTH - 1)]
            self.malformed += 1
        self.records += len(out)
        return out

    def reset(self) -> None:
        """Forget a partial line (after a flush of the port)."""
        self._pending.clear()


def wrench_to_counts(
    wrench,
    profile: DynPickProfile,
    offset,
    rng: np.random.Generator | None = None,
    noise_counts: float = 0.0,
    sensitivity=None,
) -> np.ndarray:
    """What a DynPick reports for a wrench: counts = round(offset + S * wrench + noise).

    wrench: (6,) = (F [N], M [N*m]) in the sensor frame. offset: (6,) raw counts at zero load
    (nominally ``profile.zero_count``). noise_counts: standard deviation of Gaussian noise, counts
    (needs ``rng``). sensitivity: (6,) LSB per unit, default ``profile.sensitivity``.
    Returns (6,) ints, quantised and clipped to 0..max_count.
    """
    return np.array(wrench_to_record(wrench, profile, offset, rng, noise_counts, sensitivity), dtype=np.int64)


def wrench_to_record(
    wrench,
    profile: DynPickProfile,
    offset,
    rng: np.random.Generator | None = None,
    noise_counts: float = 0.0,
    sensitivity=None,
    *,
    noise: list[float] | None = None,
) -> tuple[int, ...]:
    """:func:`wrench_to_counts` as the tuple of six ints a record carries (the same numbers).

    Six-long vectors cost less on Python floats than as arrays: per axis round(offset + S * F +
    noise) (round and np.rint both round half to even), clipped to 0..max_count; a non-finite
    count (round refuses it) takes the array operations, whatever they make of it. ``noise``: the
    six noise values (counts) already drawn, in place of ``rng`` and ``noise_counts`` (a caller
    that draws ``rng.normal(0, noise_counts, 6)`` for many records at once).
    """
    base = _floats(offset)
    gains = _floats(profile.sensitivity if sensitivity is None else sensitivity)
    if noise is None and noise_counts > 0.0:
        if rng is None:
            raise ValueError("noise_counts > 0 needs an rng (np.random.default_rng(seed))")
        noise = rng.normal(0.0, noise_counts, 6).tolist()
    load = _floats(wrench)
    lengths = (len(load), len(base), len(gains)) + (() if noise is None else (len(noise),))
    if lengths != (6,) * len(lengths):
        raise ValueError(f"wrench, offset, sensitivity and noise must have 6 values each, got {lengths}")
    return record_counts(load, base, gains, noise, profile.max_count)


def record_counts(
    load: list[float], offset: list[float], gains: list[float], noise: list[float] | None, top: int
) -> tuple[int, ...]:
    """The counts of one record, the formula of :func:`wrench_to_record` on its own: six Python
    floats each of the wrench, the offset, the sensitivity and the noise (or None), the largest
    count. For a caller that holds them so (the simulated sensor, every tick); their lengths are
    not checked here (:func:`wrench_to_record` checks a caller's, a zip's ``strict`` costs more
    than the record's arithmetic)."""
    try:
        # (zip without a keyword: passing strict=, even False, costs a keyword parse per record)
        if noise is not None:
            terms = zip(offset, gains, load, noise)  # noqa: B905
            counts = tuple([round(o + s * f + n) for o, s, f, n in terms])
        else:
            counts = tuple([round(o + s * f) for o, s, f in zip(offset, gains, load)])  # noqa: B905
    except (ValueError, OverflowError):  # NaN or an infinity
        raw = np.add(np.multiply(gains, load), offset)
        if noise is not None:
            raw += noise
        # np.minimum(np.maximum()) is np.clip without its wrapper's cost
        return tuple(np.minimum(np.maximum(np.rint(raw), 0.0), top).astype(np.int64).tolist())
    if min(counts) >= 0 and max(counts) <= top:  # nothing to clip (the common case)
        return counts
    return tuple([min(max(c, 0), top) for c in counts])


def counts_to_wrench(counts, zero, profile: DynPickProfile, sensitivity=None) -> np.ndarray:
    """(count - zero) / S [facts 1.5]: (6,) = (F [N], M [N*m]) in the sensor frame.

    counts, zero: (6,) counts; sensitivity: (6,) LSB per unit, default ``profile.sensitivity``.
    """
    sens = profile.sensitivity if sensitivity is None else np.asarray(sensitivity, dtype=float)
    return (np.asarray(counts, dtype=float) - np.asarray(zero, dtype=float)) / sens


def encode_sensitivity_reply(sensitivity) -> bytes:
    """The ASCII reply to ``p``: six decimals separated by commas, then CR LF (facts 1.3)."""
    return (",".join(f"{float(s):.3f}" for s in sensitivity) + "\r\n").encode("ascii")


def parse_sensitivity_reply(reply: bytes) -> np.ndarray | None:
    """Six positive numbers from a ``p`` reply, (6,) LSB/N x3, LSB/(N*m) x3; None if not exactly
    six positive finite numbers (a model without ``p`` answers nothing or something else)."""
    numbers = _NUMBER.findall(reply)
    if len(numbers) != 6:
        return None
    values = np.array([float(n) for n in numbers])
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        return None
    return values


# --- CAN payloads (layout from the profile: no public WACOH CAN specification exists) ---


def encode_can_payloads(counts, layout: CanLayout) -> list[tuple[int, bytes]]:
    """(arbitration ID, payload) of each response frame carrying these six counts."""
    per = layout.values_per_frame
    wire = [int(c) - layout.wire_offset for c in counts]
    return [
        (can_id, struct.pack(layout.frame_format, *wire[i * per : (i + 1) * per]))
        for i, can_id in enumerate(layout.response_ids)
    ]


def decode_can_payload(data: bytes, layout: CanLayout) -> tuple[int, ...] | None:
    """Counts carried by one response frame's payload; None if its length does not match."""
    if len(data) != layout.frame_length:
        return None
    return tuple(v + layout.wire_offset for v in struct.unpack(layout.frame_format, data))


# --- what both drivers do with counts: tare, saturation, mounting ---


class WrenchConverter:
    """Raw counts -> :class:`WrenchSample`: tare, sensitivity, saturation flags, mounting.

    Mounting (from configuration): ``rotation`` (3, 3) takes sensor-frame vectors into the base
    frame; ``offset`` (3,) m is the sensor origin relative to the point the torque is wanted about,
    in base coordinates. Then F_base = R F_s and M_base = R M_s + offset x F_base. Identity mounting
    keeps the sensor's own frame (z up): pressing down on its top plate gives negative z, the force
    the robot exerts on the environment (the loop's convention).
    """

    def __init__(
        self, profile: DynPickProfile, sensitivity=None, rotation=None, offset=None
    ) -> None:
        self.profile = profile
        self._saturation = (profile.saturation_low, profile.saturation_high)
        self._sensitivity = _readonly(
            profile.sensitivity if sensitivity is None else sensitivity, (6,)
        )
        self._sensitivity_list = self._sensitivity.tolist()
        self.rotation = _rotation(np.eye(3) if rotation is None else rotation)
        self.offset = _readonly(
            (0.0, 0.0, 0.0) if offset is None else offset, (3,), "mounting_offset"
        )
        self._has_offset = bool(np.any(self.offset))
        # R v is v itself for the identity mounting (finite v), so sample() skips the products
        self._identity = bool(np.array_equal(self.rotation, np.eye(3)))
        self._plain = self._identity and not self._has_offset  # a sample is the tared counts
        self.set_zero(np.full(6, float(profile.zero_count)))

    @property
    def sensitivity(self) -> np.ndarray:
        """LSB/N x3, LSB/(N*m) x3 (6,), read-only."""
        return self._sensitivity

    @property
    def zero(self) -> np.ndarray:
        """The raw counts that read as zero wrench (6,), read-only (:meth:`set_zero` sets it)."""
        return self._zero

    def set_zero(self, zero) -> None:
        """Raw counts that read as zero wrench from now on, (6,)."""
        self._zero = _readonly(zero, (6,))
        self._zero_list = self._zero.tolist()

    def saturated(self, counts) -> tuple[bool, ...]:
        """Per axis, whether the raw count sits at a saturation threshold (<= low or >= high)."""
        values = counts if isinstance(counts, tuple) else np.asarray(counts).tolist()
        low, high = self._saturation
        if low < min(values) and max(values) < high and len(values) == 6:  # the common case
            return _NONE_SATURATED
        return tuple(bool(c <= low or c >= high) for c in values)

    def sample(self, t: float, counts) -> WrenchSample:
        """The sample of one record's six raw counts (a sequence or an int array; a tuple of
        Python ints, as records carry them, goes to :meth:`sample_record`: the same numbers)."""
        if isinstance(counts, tuple) and len(counts) == 6:
            return self.sample_record(t, counts)
        return self._sample_array(t, counts)  # (the wrong number of counts fails there)

    def sample_record(self, t: float, counts: tuple[int, ...]) -> WrenchSample:
        """The sample of a record's six counts as a tuple of Python ints (six: a decoded record,
        or :meth:`sample`, which checks); with the identity mounting on Python floats ((c - zero)
        / S, the array operations' numbers)."""
        if not self._plain:
            return self._sample_array(t, counts)
        terms = zip(counts, self._zero_list, self._sensitivity_list)  # noqa: B905 (six each)
        wrench = np.array([(c - z) / s for c, z, s in terms])
        # one read-only array: force and torque are its halves (read-only views); setflags's
        # positional form skips the keyword parsing
        wrench.setflags(False)
        low, high = self._saturation
        saturated = _NONE_SATURATED if low < min(counts) and max(counts) < high else self.saturated(counts)
        # its halves are read-only views of the read-only array
        return WrenchSample.read_only(float(t), wrench[:3], wrench[3:], saturated, counts)

    def _sample_array(self, t: float, counts) -> WrenchSample:
        counts = np.asarray(counts)
        if counts.shape != (6,):
            raise ValueError(f"a record has 6 counts, got shape {counts.shape}")
        if counts.dtype.kind != "i":  # whole numbers in another type: raw stays ints
            counts = counts.astype(np.int64)
        wrench = np.subtract(counts, self.zero)  # counts_to_wrench, inlined
        wrench /= self.sensitivity
        if self._identity:
            force, torque = wrench[:3], wrench[3:]
        else:
            force = self.rotation @ wrench[:3]
            torque = self.rotation @ wrench[3:]
        if self._has_offset:
            torque = torque + cross3(self.offset, force)
        raw = tuple(counts.tolist())
        return WrenchSample.trusted(float(t), force, torque, self.saturated(raw), raw)


_NONE_SATURATED = (False,) * 6


def _floats(values) -> list[float]:
    """A vector as a list of Python floats (a list is taken as one already)."""
    return values if type(values) is list else np.asarray(values, dtype=float).tolist()


def _readonly(values, shape: tuple[int, ...], name: str = "value") -> np.ndarray:
    out = np.array(values, dtype=float, copy=True)
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ConfigError(f"{name} must be {shape} finite numbers, got {values!r}")
    out.setflags(write=False)
    return out


def _rotation(matrix) -> np.ndarray:
    r = _readonly(matrix, (3, 3), "mounting_rotation")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ConfigError(
            "mounting_rotation must be a proper rotation matrix (R R^T = I, det R = +1)"
        )
    return r

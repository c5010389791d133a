"""DynPick force-sensor profiles (``firmware_profiles/dynpick_*.toml``) as frozen, validated data.

One profile describes one sensor model on one transport: the serial link (baud, record shape) or the
CAN layout (IDs, payload format), and what both share: the 14-bit count range with its nominal zero,
the saturation thresholds and the sensitivities (LSB/N, LSB/(N*m)). Sources:
``shared/facts/dynpick-force-sensor.md``; each TOML file cites them per section.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crane_hil.errors import ProfileError
from crane_hil.profiles._toml import load_toml, profile_path, reject_unknown, take

DEFAULT_SERIAL_PROFILE = "dynpick_wef6a200"
DEFAULT_CAN_PROFILE = "dynpick_can"
AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
_TRANSPORTS = ("serial", "can")


@dataclass(frozen=True)
class CanLayout:
    """How one sample travels over CAN (hypothetical for DynPick: see ``dynpick_can.toml``).

    request_id / request_data: the frame that asks for one sample.
    zero_data: payload of the offset-reset request (same ID).
    response_ids: the frames that make up one sample, in order (forces, then moments).
    frame_format: ``struct`` format of each response payload (e.g. ">3h").
    wire_offset: added to each decoded value to give the 0..max_count count.
    """

    bitrate: int
    is_extended_id: bool
    request_id: int
    request_data: bytes
    zero_data: bytes
    response_ids: tuple[int, ...]
    frame_format: str
    wire_offset: int

    @property
    def values_per_frame(self) -> int:
        return len(struct.unpack(self.frame_format, bytes(struct.calcsize(self.frame_format))))

    @property
    def frame_length(self) -> int:
        """Data length (bytes) of each response frame."""
        return struct.calcsize(self.frame_format)


@dataclass(frozen=True)
class DynPickProfile:
    """One DynPick model on one transport.

    zero_count: nominal unloaded count (8192); max_count: largest count (16383, 14 bits).
    zero_tolerance: the unloaded output may sit anywhere in zero_count +- this (datasheet via S8).
    sensitivity: (6,) read-only, LSB/N for Fx Fy Fz, LSB/(N*m) for Mx My Mz.
    sensitivity_placeholder: True when the shipped sensitivities are not this model's own figures.
    saturation_low / saturation_high: a raw count <= low or >= high is flagged saturated.
    rated_force [N], rated_torque [N*m]: the model's rated range (informational).
    baud, other_bauds: serial link (None / () for a CAN profile); can: the CAN layout or None.
    """

    name: str
    model: str
    transport: str
    path: Path
    zero_count: int
    max_count: int
    zero_tolerance: int
    sensitivity: np.ndarray
    sensitivity_placeholder: bool
    sensitivity_origin: str
    saturation_low: int
    saturation_high: int
    rated_force: float
    rated_torque: float
    hardware_zero_repeats: int
    hardware_zero_pause: float
    filter_points: tuple[int, ...]
    baud: int | None = None
    other_bauds: tuple[int, ...] = ()
    record_length: int = 27
    can: CanLayout | None = None


def load_dynpick_profile(name: str | Path = DEFAULT_SERIAL_PROFILE) -> DynPickProfile:
    """Load and validate a DynPick profile by name (file stem in ``firmware_profiles/``) or path.

    Raises :class:`~crane_hil.errors.ProfileError` naming the file, the key and what is allowed.
    """
    if isinstance(name, Path) or str(name).endswith(".toml"):
        path = Path(name)
        if not path.is_file():
            raise ProfileError(f"sensor profile file {path} does not exist")
    else:
        path = profile_path(str(name), "sensor")
    data = load_toml(path)
    reject_unknown(
        data,
        {"profile", "link", "record", "counts", "saturation", "sensitivity", "commands", "can"},
        str(path),
    )
    head = _section(data, "profile", path)
    reject_unknown(head, {"name", "model", "vendor", "transport", "source"}, f"{path}: [profile]")
    transport = take(head, "transport", str, f"{path}: [profile]")
    if transport not in _TRANSPORTS:
        raise ProfileError(f"{path}: [profile] transport {transport!r}; allowed: serial, can")

    counts = _section(data, "counts", path)
    where = f"{path}: [counts]"
    reject_unknown(counts, {"bits", "zero", "max", "zero_tolerance"}, where)
    bits = take(counts, "bits", int, where)
    max_count = take(counts, "max", int, where)
    zero = take(counts, "zero", int, where)
    zero_tolerance = take(counts, "zero_tolerance", int, where)
    if max_count != 2**bits - 1:
        raise ProfileError(f"{where}: max = {max_count} must be 2**bits - 1 = {2**bits - 1}")
    if not 0 < zero < max_count:
        raise ProfileError(f"{where}: zero = {zero} must lie strictly inside 0..{max_count}")
    if not 0 <= zero_tolerance < min(zero, max_count - zero):
        raise ProfileError(f"{where}: zero_tolerance = {zero_tolerance} leaves no range")

    sat = _section(data, "saturation", path)
    where = f"{path}: [saturation]"
    reject_unknown(sat, {"low", "high", "rated_force", "rated_torque"}, where)
    low = take(sat, "low", int, where)
    high = take(sat, "high", int, where)
    if not 0 <= low < zero < high <= max_count:
        raise ProfileError(f"{where}: need 0 <= low < zero ({zero}) < high <= max ({max_count})")
    rated_force = _positive(take(sat, "rated_force", float, where), "rated_force", where)
    rated_torque = _positive(take(sat, "rated_torque", float, where), "rated_torque", where)

    sens = _section(data, "sensitivity", path)
    where = f"{path}: [sensitivity]"
    reject_unknown(sens, {"force", "torque", "placeholder", "source"}, where)
    values = [*_triple(sens, "force", where), *_triple(sens, "torque", where)]
    sensitivity = np.array(values, dtype=float)
    sensitivity.setflags(write=False)

    cmds = _section(data, "commands", path)
    where = f"{path}: [commands]"
    reject_unknown(cmds, {"hardware_zero_repeats", "hardware_zero_pause_s", "filter_points"}, where)
    repeats = take(cmds, "hardware_zero_repeats", int, where)
    pause = take(cmds, "hardware_zero_pause_s", float, where)
    filter_points = tuple(take(cmds, "filter_points", list, where))
    if repeats < 1 or pause < 0:
        raise ProfileError(f"{where}: hardware_zero_repeats >= 1 and hardware_zero_pause_s >= 0")
    if not filter_points or any(not isinstance(n, int) or not 1 <= n <= 9 for n in filter_points):
        raise ProfileError(f"{where}: filter_points must be digits 1..9, got {filter_points!r}")

    common: dict[str, Any] = dict(
        name=take(head, "name", str, f"{path}: [profile]"),
        model=take(head, "model", str, f"{path}: [profile]"),
        transport=transport,
        path=path,
        zero_count=zero,
        max_count=max_count,
        zero_tolerance=zero_tolerance,
        sensitivity=sensitivity,
        sensitivity_placeholder=take(sens, "placeholder", bool, f"{path}: [sensitivity]"),
        sensitivity_origin=take(sens, "source", str, f"{path}: [sensitivity]"),
        saturation_low=low,
        saturation_high=high,
        rated_force=rated_force,
        rated_torque=rated_torque,
        hardware_zero_repeats=repeats,
        hardware_zero_pause=pause,
        filter_points=filter_points,
    )
    if transport == "serial":
        if "can" in data:
            raise ProfileError(f"{path}: a serial profile has no [can] section")
        return DynPickProfile(**common, **_serial_link(data, path))
    if "link" in data or "record" in data:
        raise ProfileError(f"{path}: a CAN profile has no [link] or [record] section")
    return DynPickProfile(**common, can=_can_layout(data, path, max_count))


def _serial_link(data: dict[str, Any], path: Path) -> dict[str, Any]:
    link = _section(data, "link", path)
    where = f"{path}: [link]"
    reject_unknown(link, {"baud", "bytesize", "parity", "stopbits", "other_bauds"}, where)
    baud = _positive(take(link, "baud", int, where), "baud", where)
    other = tuple(take(link, "other_bauds", list, where))
    if any(not isinstance(b, int) or b <= 0 for b in other):
        raise ProfileError(f"{where}: other_bauds must be positive integers, got {other!r}")
    if (
        take(link, "bytesize", int, where),
        take(link, "parity", str, where),
        take(link, "stopbits", int, where),
    ) != (8, "N", 1):
        raise ProfileError(f"{where}: the DynPick link is 8N1 (bytesize 8, parity N, stopbits 1)")
    record = _section(data, "record", path)
    where = f"{path}: [record]"
    reject_unknown(record, {"length", "axes", "hex_digits"}, where)
    length = take(record, "length", int, where)
    axes = tuple(take(record, "axes", list, where))
    digits = take(record, "hex_digits", int, where)
    if axes != AXES or digits != 4 or length != 1 + 6 * 4 + 2:
        raise ProfileError(
            f"{where}: the record is N + 6 x 4 hex digits (axes {', '.join(AXES)}) + CR LF"
            " = 27 bytes"
        )
    return dict(baud=baud, other_bauds=tuple(sorted(set(other) | {baud})), record_length=length)


def _can_layout(data: dict[str, Any], path: Path, max_count: int) -> CanLayout:
    can = _section(data, "can", path)
    where = f"{path}: [can]"
    reject_unknown(
        can,
        {
            "bitrate",
            "is_extended_id",
            "request_id",
            "request_data",
            "zero_data",
            "response_ids",
            "frame_format",
            "wire_offset",
        },
        where,
    )
    extended = take(can, "is_extended_id", bool, where)
    id_limit = 1 << (29 if extended else 11)
    ids = [take(can, "request_id", int, where), *take(can, "response_ids", list, where)]
    if any(not isinstance(i, int) or not 0 <= i < id_limit for i in ids):
        raise ProfileError(f"{where}: CAN IDs must be integers below {id_limit:#x}, got {ids!r}")
    if len(set(ids)) != len(ids):
        raise ProfileError(f"{where}: request_id and response_ids must all differ")
    fmt = take(can, "frame_format", str, where)
    try:
        size = struct.calcsize(fmt)
        per_frame = len(struct.unpack(fmt, bytes(size)))
    except struct.error as exc:
        raise ProfileError(f"{where}: frame_format {fmt!r} is not a struct format: {exc}") from None
    if size > 8 or per_frame * (len(ids) - 1) != 6:
        raise ProfileError(
            f"{where}: frame_format {fmt!r} ({per_frame} values, {size} bytes) x "
            f"{len(ids) - 1} frames must carry 6 values in at most 8 bytes per frame"
        )
    offset = take(can, "wire_offset", int, where)
    if not 0 <= offset <= max_count:
        raise ProfileError(f"{where}: wire_offset must lie in 0..{max_count}")
    return CanLayout(
        bitrate=_positive(take(can, "bitrate", int, where), "bitrate", where),
        is_extended_id=extended,
        request_id=ids[0],
        request_data=_hex_bytes(can, "request_data", where),
        zero_data=_hex_bytes(can, "zero_data", where),
        response_ids=tuple(ids[1:]),
        frame_format=fmt,
        wire_offset=offset,
    )


def _section(data: dict[str, Any], key: str, path: Path) -> dict[str, Any]:
    section = data.get(key)
    if not isinstance(section, dict):
        raise ProfileError(f"{path}: missing table [{key}]")
    return section


def _triple(table: dict[str, Any], key: str, where: str) -> list[float]:
    values = take(table, key, list, where)
    if len(values) != 3 or any(
        isinstance(v, bool) or not isinstance(v, int | float) or v <= 0 for v in values
    ):
        raise ProfileError(
            f"{where}: {key} must be 3 positive numbers (LSB per unit), got {values!r}"
        )
    return [float(v) for v in values]


def _positive(value, key: str, where: str):
    if value <= 0:
        raise ProfileError(f"{where}: {key} = {value!r} must be positive")
    return value


def _hex_bytes(table: dict[str, Any], key: str, where: str) -> bytes:
    text = take(table, key, str, where)
    try:
        out = bytes.fromhex(text)
    except ValueError:
        raise ProfileError(f'{where}: {key} = {text!r} must be hex bytes, e.g. "52"') from None
    if len(out) > 8:
        raise ProfileError(f"{where}: {key} holds {len(out)} bytes; a CAN frame holds at most 8")
    return out

"""Dynamixel Protocol 2.0 framing for the emulator: CRC-16, byte stuffing, parsing, building.

Written from the e-Manual (facts/dynamixel-x-series.md sec. 2); the driver does not use it (it
frames with dynamixel-sdk), so the emulator is an independent check of the SDK.

Packet layout (sec. 2.1, 2.2)::

    instruction: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H
    status:      FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | PARAM... | CRC_L CRC_H

LEN counts INST..CRC after stuffing; the CRC covers the header through the last parameter, as sent.

The parser tolerates the Python SDK's unstuffed transmissions (sec. 3.6): it frames by LEN and
only ever turns ``FF FF FD FD`` back into ``FF FF FD``; a raw ``FF FF FD`` in a payload is kept.
(A payload that really holds ``FF FF FD FD`` and was sent unstuffed is ambiguous; a real device
reads it the same way, i.e. loses the second FD.)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
STATUS = 0x55
MAX_LEN = 1024

# instructions (sec. 2.3)
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93
FAST_BULK_READ = 0x9A

# status error numbers (sec. 2.4)
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ALERT = 0x80


def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_table()


def crc16(data: bytes | bytearray | Iterable[int], crc: int = 0) -> int:
    """Protocol 2.0 CRC-16 (poly 0x8005, init 0, MSB first, no reflection, no final XOR)."""
    table = _CRC_TABLE
    for byte in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def add_stuffing(body: bytes) -> bytes:
    """Insert an FD after every ``FF FF FD`` in ``body`` (INST..last param) [2.6].

    The scan includes the three bytes before the body (``00 ID LEN``... cannot form FF FF, so the
    body alone is scanned); the inserted FD does not start a new match.
    """
    if b"\xff\xff\xfd" not in body:
        return bytes(body)
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def remove_stuffing(body: bytes) -> bytes:
    """Turn every ``FF FF FD FD`` back into ``FF FF FD`` (the inverse of :func:`add_stuffing`)."""
    if b"\xff\xff\xfd\xfd" not in body:
        return bytes(body)
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        byte = body[i]
        out.append(byte)
        if byte == 0xFD and i + 1 < n and body[i + 1] == 0xFD and len(out) >= 3 \
                and out[-3] == 0xFF and out[-2] == 0xFF:
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, body: bytes, stuff: bool = True) -> bytes:
    """Frame ``body`` (INST [ERR] PARAM...) for ``dxl_id``: header, LEN, optional stuffing, CRC."""
    if stuff:
        body = add_stuffing(body)
    length = len(body) + 2
    head = HEADER + bytes((dxl_id, length & 0xFF, length >> 8)) + body
    crc = crc16(head)
    return head + bytes((crc & 0xFF, crc >> 8))


def build_instruction(dxl_id: int, instruction: int, params: bytes = b"",
                      stuff: bool = True) -> bytes:
    """An instruction packet (for tests and tools)."""
    return build_packet(dxl_id, bytes((instruction,)) + bytes(params), stuff)


def build_status(dxl_id: int, error: int, params: bytes = b"", stuff: bool = True) -> bytes:
    """A status packet: INST 0x55, error byte, parameters."""
    return build_packet(dxl_id, bytes((STATUS, error)) + bytes(params), stuff)


def build_fast_sync_status(blocks: list[tuple[int, int, bytes]], stuff: bool = True) -> bytes:
    """One Fast Sync Read reply for ``blocks`` = [(id, error, data), ...] in request order [2.7].

    Layout: ``FF FF FD 00 FE LEN 55 | ERR1 ID1 D1 CRC1 | ... | ERRn IDn Dn CRC``; each device
    appends its block followed by a running CRC; the last CRC is the packet CRC. The running CRCs
    are computed here over the unstuffed prefix (the exact firmware rule is UNVERIFIED; the SDK
    ignores them). With ``stuff`` the body is stuffed as a whole; the Python SDK's GroupSyncRead
    cannot un-stuff that (facts sec. 3.6).
    """
    n_params = 1 + sum(len(data) + 4 for _, _, data in blocks)  # LEN before stuffing, = 1 + N(L+4)
    frame = bytearray(HEADER + bytes((BROADCAST_ID, (n_params + 2) & 0xFF, (n_params + 2) >> 8)))
    frame.append(STATUS)
    crc, done = 0, 0
    for i, (dxl_id, error, data) in enumerate(blocks):
        frame += bytes((error, dxl_id)) + bytes(data)
        if i < len(blocks) - 1:
            crc = crc16(frame[done:], crc)  # running CRC of the unstuffed prefix (SDK ignores it)
            frame += bytes((crc & 0xFF, crc >> 8))
            done = len(frame) - 2
    body = bytes(frame[7:])
    if stuff:
        body = add_stuffing(body)
    return build_packet(BROADCAST_ID, body, stuff=False)


@dataclass(frozen=True)
class Packet:
    """A parsed packet: ``body`` is INST..last param after de-stuffing; ``crc_ok`` tells whether
    the received CRC matched (a bad-CRC packet is still returned, so a device can count it)."""

    dxl_id: int
    body: bytes
    crc_ok: bool = True

    @property
    def instruction(self) -> int:
        return self.body[0]

    @property
    def params(self) -> bytes:
        return self.body[1:]

    @property
    def error(self) -> int:
        """Error byte (status packets only)."""
        return self.body[1]

    @property
    def status_params(self) -> bytes:
        return self.body[2:]


class PacketParser:
    """Incremental Protocol 2.0 deframer: feed bytes, get complete packets.

    Resynchronises on ``FF FF FD 00`` (a reserved byte other than 00 is not a header, which also
    skips ``FF FF FD FD``); frames by LEN; checks the CRC over the bytes as received; de-stuffs.
    A LEN below 3 or above 1024 drops the header and searches again.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.crc_errors = 0
        self.discarded_bytes = 0

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        packets: list[Packet] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                keep = 3 if len(buf) >= 3 else len(buf)  # a header may straddle two reads
                self.discarded_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.discarded_bytes += start
                del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_LEN:
                self.discarded_bytes += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                break
            frame = bytes(buf[:total])
            del buf[:total]
            crc_ok = crc16(frame[:-2]) == (frame[-2] | (frame[-1] << 8))
            if not crc_ok:
                self.crc_errors += 1
            packets.append(Packet(frame[4], remove_stuffing(frame[7:-2]), crc_ok))
        return packets

    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

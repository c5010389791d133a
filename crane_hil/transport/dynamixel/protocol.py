"""The Protocol 2.0 packet CRC, and a dynamixel-sdk packet handler that computes it (and skips a
no-op) sooner than the SDK's own, for the driver.

The CRC is CRC-16 with polynomial 0x8005, initial value 0, most significant bit first, no
reflection and no final XOR (the ROBOTIS e-Manual's Protocol 2.0 page). dynamixel-sdk computes it
one byte per turn of a Python loop; a bus cycle of the CRANE-X7 (Sync Write of seven Goal Currents, the
Fast Sync Read request and its 106-byte reply) runs that loop about 170 times. Here it runs once
per two bytes, from a 65536-entry table, with the bytes unpacked to 16-bit words in C: about a
third of the time.

Two bytes at a time holds because the CRC register is 16 bits wide and the CRC linear: shifting
the bytes ``b0, b1`` through register ``c`` leaves ``S(S(c ^ (b0 << 8 | b1)))``, where ``S`` is
one byte's shift of a zero byte, so the table is ``S(S(x))`` for every 16-bit ``x``.

The emulator keeps its own byte-by-byte CRC, written from the manual
(:mod:`crane_hil.emulator.protocol2`), so it still checks the driver's packets independently.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

from dynamixel_sdk.protocol2_packet_handler import (
    PKT_INSTRUCTION,
    PKT_LENGTH_H,
    PKT_LENGTH_L,
    Protocol2PacketHandler,
)

_POLY = 0x8005


def _byte_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


#: one byte's step: crc' = ((crc << 8) & 0xFFFF) ^ BYTE_TABLE[(crc >> 8) ^ byte]
BYTE_TABLE = _byte_table()
#: two bytes' step: crc' = PAIR_TABLE[crc ^ (b0 << 8 | b1)]; index h << 8 | l of S(S(x)) is
#: ((T[h] & 0xFF) << 8) ^ T[l ^ (T[h] >> 8)] with T = BYTE_TABLE
PAIR_TABLE = [((th & 0xFF) << 8) ^ BYTE_TABLE[lo ^ (th >> 8)]
              for th in BYTE_TABLE for lo in range(256)]
_WORDS: dict[int, struct.Struct] = {}


def crc16(data: bytes | bytearray | Iterable[int], crc: int = 0) -> int:
    """The Protocol 2.0 CRC of ``data`` (bytes, or ints 0..255), continuing from ``crc``."""
    if not isinstance(data, bytes | bytearray):
        data = bytes(data)
    n = len(data)
    words = _WORDS.get(n >> 1)
    if words is None:
        words = _WORDS[n >> 1] = struct.Struct(f">{n >> 1}H")
    pairs = PAIR_TABLE
    for word in words.unpack_from(data):
        crc = pairs[crc ^ word]
    if n & 1:
        crc = ((crc << 8) & 0xFFFF) ^ BYTE_TABLE[(crc >> 8) ^ data[-1]]
    return crc


#: FF FF FD, the header, which byte stuffing breaks up wherever it appears in a packet's body
_HEADER = b"\xff\xff\xfd"


class FastPacketHandler(Protocol2PacketHandler):
    """dynamixel-sdk's Protocol 2.0 packet handler with the same bytes on the wire, sooner.

    * ``updateCRC``: :func:`crc16` (tests/test_dxl_packet_handler.py checks it against the SDK's
      on random packets of every length);
    * ``addStuffing``: the SDK's rewrites the packet in place with the same bytes when nothing
      needs stuffing, through a 1024-entry scratch list; here a packet without ``FF FF FD`` in
      its body is returned as it is, and one with it goes to the SDK's method unchanged.

    Profiled, the two took about 40 % of the SDK's CPU time in a bus cycle of the CRANE-X7; with
    them the driver's whole cycle costs 0.77-0.96 of the bare SDK's (``tools/bench_bus.py``).
    """

    def updateCRC(self, crc_accum, data_blk_ptr, data_blk_size):  # noqa: N802 - SDK API
        try:
            return crc16(bytes(data_blk_ptr[:data_blk_size]), crc_accum)
        except (TypeError, ValueError):  # not ints 0..255: the SDK's own loop, as it would
            return super().updateCRC(crc_accum, data_blk_ptr, data_blk_size)

    def addStuffing(self, packet):  # noqa: N802 - SDK API
        # the SDK scans from LENGTH_L (an FD at INSTRUCTION can close an FF FF there) to the
        # last parameter: packet[PKT_LENGTH_L : PKT_INSTRUCTION + length - 2]
        length = packet[PKT_LENGTH_L] | (packet[PKT_LENGTH_H] << 8)
        if _HEADER not in bytes(packet[PKT_LENGTH_L:PKT_INSTRUCTION + length - 2]):
            return packet
        return super().addStuffing(packet)

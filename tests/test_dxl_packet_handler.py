"""The driver's packet handler: the same CRC and the same bytes on the wire as dynamixel-sdk's."""

from __future__ import annotations

import random

import dynamixel_sdk as sdk
import pytest
from test_dxl_protocol import CRC_VECTORS

from crane_hil.transport.dynamixel.protocol import FastPacketHandler, crc16


class WirePort:
    """What txPacket needs of a PortHandler; keeps the bytes written."""

    def __init__(self) -> None:
        self.is_using = False
        self.written: list[bytes] = []

    def clearPort(self) -> None:  # noqa: N802 - SDK API
        pass

    def writePort(self, packet) -> int:  # noqa: N802 - SDK API
        self.written.append(bytes(packet))
        return len(packet)

    def setPacketTimeout(self, packet_length) -> None:  # noqa: N802 - SDK API
        pass


@pytest.mark.parametrize(("packet", "crc"), CRC_VECTORS)
def test_crc_vectors_of_the_manual(packet, crc):
    value = crc16(bytes.fromhex(packet))
    assert bytes((value & 0xFF, value >> 8)) == bytes.fromhex(crc)


def test_crc_equals_the_sdks_for_every_length_and_start_value():
    sdk_crc = sdk.Protocol2PacketHandler().updateCRC
    rng = random.Random(7)
    for n in range(260):  # odd and even lengths, empty included
        for _ in range(4):
            data = [rng.randrange(256) for _ in range(n)]
            start = rng.randrange(1 << 16)
            assert crc16(bytes(data), start) == sdk_crc(start, data, n), (n, start)


def test_update_crc_reads_only_the_given_prefix_like_the_sdk():
    data = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x99, 0x99]
    assert FastPacketHandler().updateCRC(0, data, 12) == sdk.Protocol2PacketHandler().updateCRC(
        0, data, 12) == 0x5D65


def test_values_that_are_not_bytes_get_the_sdks_own_loop():
    data = [1, 2, 300, 4]  # not a byte: bytes() refuses it, the SDK's loop masks it
    assert FastPacketHandler().updateCRC(0, data, 4) == sdk.Protocol2PacketHandler().updateCRC(
        0, data, 4)


def _sync_write(ph, params: list[int]) -> bytes:
    port = WirePort()
    assert ph.syncWriteTxOnly(port, 102, 2, params, len(params)) == sdk.COMM_SUCCESS
    return port.written[-1]


@pytest.mark.parametrize("counts", [
    [0] * 7,
    [-3, 3, -1, 1, 0, 500, -500],             # FD FF, FF FF: no header in the body
    [-1, -1, -1, -1, -1, -1, -1],
    [1234, -1234, 32767, -32768, 7, -7, 0],
])
def test_goal_current_sync_writes_are_byte_identical(counts):
    params = []
    for dxl_id, c in zip(range(2, 9), counts, strict=True):
        c &= 0xFFFF
        params += (dxl_id, c & 0xFF, c >> 8)
    assert _sync_write(FastPacketHandler(), params) == _sync_write(sdk.PacketHandler(2.0), params)


def test_a_body_with_the_header_goes_through_the_sdks_stuffing_unchanged():
    # FF FF FD inside the parameters: the SDK's addStuffing builds a stuffed copy, which its
    # txPacket then drops (it ignores the return value), so the packet goes out unstuffed
    # (facts: dynamixel-sdk 4.1.0 quirks); the handler keeps that behaviour exactly
    params = [2, 0xFF, 0xFF, 0xFD, 0x01, 0x02]
    fast = FastPacketHandler()
    assert fast.addStuffing(_packet(params)) != _packet(params)  # the stuffed copy, as the SDK's
    assert _sync_write(fast, params) == _sync_write(sdk.PacketHandler(2.0), params)
    assert b"\xff\xff\xfd\x01" in _sync_write(fast, params)


def _packet(params: list[int]) -> list[int]:
    length = len(params) + 7
    return [0xFF, 0xFF, 0xFD, 0x00, 0xFE, length & 0xFF, length >> 8, 0x83, 102, 0, 2, 0,
            *params, 0, 0]


def _read_request(ph) -> bytes:
    port = WirePort()
    assert ph.syncReadTx(port, 126, 10, list(range(2, 9)), 7, True) == sdk.COMM_SUCCESS
    return port.written[-1]


def test_fast_sync_read_requests_are_byte_identical():
    assert _read_request(FastPacketHandler()) == _read_request(sdk.PacketHandler(2.0))

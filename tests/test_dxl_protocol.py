"""Protocol 2.0 framing of the emulator: CRC vectors (facts sec. 2.5), stuffing, parsing."""

from __future__ import annotations

import dynamixel_sdk as sdk
import pytest

from crane_hil.emulator import protocol2 as p2

H = "FF FF FD 00 "

# (packet without CRC, CRC bytes as sent) from facts/dynamixel-x-series.md sec. 2.5
CRC_VECTORS = [
    (H + "01 03 00 01", "19 4E"),
    (H + "FE 03 00 01", "31 42"),
    (H + "01 07 00 55 00 06 04 26", "65 5D"),
    (H + "01 07 00 02 84 00 04 00", "1D 15"),
    (H + "01 08 00 55 00 A6 00 00 00", "8C C0"),
    (H + "01 09 00 03 74 00 00 02 00 00", "CA 89"),
    (H + "01 04 00 55 00", "A1 0C"),
    (H + "FE 09 00 82 84 00 04 00 01 02", "CE FA"),
    (H + "FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00", "82 87"),
    (H + "01 03 00 08", "2F 4E"),
]


@pytest.mark.parametrize(("packet", "crc"), CRC_VECTORS)
def test_crc_vectors(packet, crc):
    value = p2.crc16(bytes.fromhex(packet))
    assert bytes((value & 0xFF, value >> 8)) == bytes.fromhex(crc)


def test_crc_agrees_with_sdk_on_arbitrary_data():
    data = bytes(range(256)) * 3
    assert p2.crc16(data) == sdk.Protocol2PacketHandler().updateCRC(0, list(data), len(data))


def test_crc_continues_from_a_prefix():
    data = bytes.fromhex(CRC_VECTORS[-2][0])
    assert p2.crc16(data[7:], p2.crc16(data[:7])) == p2.crc16(data)


def test_build_packets_match_the_manual():
    assert p2.build_instruction(1, p2.PING) == bytes.fromhex(H + "01 03 00 01 19 4E")
    assert p2.build_status(1, 0, bytes.fromhex("06 04 26")) == bytes.fromhex(
        H + "01 07 00 55 00 06 04 26 65 5D")


@pytest.mark.parametrize(("raw", "stuffed"), [
    ("55 00 01 FF FF FD", "55 00 01 FF FF FD FD"),                       # at the end
    ("55 00 FF FF FD FD 00", "55 00 FF FF FD FD FD 00"),                 # FF FF FD FD present
    ("FF FF FD FF FF FD FF FF FD", "FF FF FD FD FF FF FD FD FF FF FD FD"),  # several in a row
    ("FF FF FF FD", "FF FF FF FD FD"),                                   # FF before the pattern
    ("FF FD FF FF", "FF FD FF FF"),                                      # no full pattern
    ("", ""),
])
def test_stuffing_edge_cases(raw, stuffed):
    raw_b, stuffed_b = bytes.fromhex(raw), bytes.fromhex(stuffed)
    assert p2.add_stuffing(raw_b) == stuffed_b
    assert p2.remove_stuffing(stuffed_b) == raw_b


def test_stuffing_round_trip_exhaustive_short_payloads():
    alphabet = (0x00, 0xFD, 0xFF)
    payloads = [b""]
    for _ in range(7):
        payloads = [p + bytes((b,)) for p in payloads for b in alphabet]
        for payload in payloads:
            assert p2.remove_stuffing(p2.add_stuffing(payload)) == payload


def test_parser_reads_stuffed_packet_and_counts_len_after_stuffing():
    params = bytes.fromhex("74 00 FF FF FD 00")
    packet = p2.build_instruction(1, p2.WRITE, params)
    assert packet[5] == 1 + len(params) + 1 + 2  # INST + params + stuffed FD + CRC
    (parsed,) = p2.PacketParser().feed(packet)
    assert parsed.crc_ok and parsed.instruction == p2.WRITE and parsed.params == params


def test_parser_accepts_the_sdk_unstuffed_transmission():
    # facts sec. 3.6: write4ByteTxOnly(1, 116, 0x00FDFFFF) goes out unstuffed, LEN 9
    wire = bytes.fromhex(H + "01 09 00 03 74 00 FF FF FD 00 C9 07")
    (parsed,) = p2.PacketParser().feed(wire)
    assert parsed.crc_ok
    assert parsed.params == bytes.fromhex("74 00 FF FF FD 00")


def test_parser_handles_split_reads_garbage_and_resync():
    a = p2.build_instruction(3, p2.READ, bytes.fromhex("84 00 04 00"))
    b = p2.build_instruction(4, p2.PING)
    bad = bytearray(p2.build_instruction(5, p2.PING))
    bad[-1] ^= 0x55
    stream = b"\x00\xff\xff" + a + bytes(bad) + b"\xff\xff\xfd\xfd" + b
    parser = p2.PacketParser()
    got = []
    for i in range(len(stream)):
        got += parser.feed(stream[i:i + 1])
    assert [(p.dxl_id, p.crc_ok) for p in got] == [(3, True), (5, False), (4, True)]
    assert parser.crc_errors == 1 and parser.pending() < 4


def test_parser_skips_impossible_length():
    junk = bytes.fromhex(H + "01 FF FF")  # LEN 65535 > 1024
    good = p2.build_instruction(2, p2.PING)
    assert [p.dxl_id for p in p2.PacketParser().feed(junk + good)] == [2]


def test_fast_sync_status_layout():
    blocks = [(2, 0, bytes.fromhex("01 02 03 04")), (3, 0x80, bytes.fromhex("05 06 07 08"))]
    packet = p2.build_fast_sync_status(blocks, stuff=False)
    assert packet[4] == 0xFE
    assert packet[5] | packet[6] << 8 == 1 + 2 * (4 + 4)  # LEN = 1 + N(L+4), facts sec. 2.7
    assert len(packet) == 8 + 2 * (4 + 4)
    assert packet[7] == 0x55
    assert packet[8:10] == bytes((0, 2)) and packet[16:18] == bytes((0x80, 3))
    assert p2.crc16(packet[:-2]) == packet[-2] | packet[-1] << 8

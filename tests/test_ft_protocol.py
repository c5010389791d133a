"""DynPick profile, record parser/encoder and count conversion (no I/O)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from crane_hil.errors import ConfigError, ProfileError
from crane_hil.profiles.dynpick import load_dynpick_profile
from crane_hil.transport.dynpick.protocol import (
    RecordParser,
    WrenchConverter,
    counts_to_wrench,
    decode_can_payload,
    encode_can_payloads,
    encode_record,
    encode_sensitivity_reply,
    parse_sensitivity_reply,
    wrench_to_counts,
    wrench_to_record,
)

# The frame the facts' pty check received from a DynPick-shaped emulator (facts 4).
REAL_SHAPE = b"020F520001F0B200020102000\r\n"
ZERO_RECORD = b"0200020002000200020002000\r\n"


@pytest.fixture(scope="module")
def profile():
    return load_dynpick_profile()


def test_serial_profile_figures(profile):
    assert (profile.zero_count, profile.max_count, profile.baud) == (8192, 16383, 921600)
    assert profile.saturation_low < 8192 - 655 and profile.saturation_high > 8192 + 655
    assert profile.sensitivity.shape == (6,)
    assert not profile.sensitivity.flags.writeable
    assert profile.sensitivity_placeholder
    assert 115200 in profile.other_bauds and 9600 in profile.other_bauds
    assert profile.hardware_zero_repeats == 3
    # the rated range must fit the 14-bit span even at the worst datasheet offset
    assert profile.rated_force * profile.sensitivity[:3].max() < 8192 - 655
    assert profile.rated_torque * profile.sensitivity[3:].max() < 8192 - 655


def test_can_profile_layout():
    p = load_dynpick_profile("dynpick_can")
    assert p.transport == "can" and p.baud is None
    assert p.can.is_extended_id is False
    assert p.can.frame_length == 6 and p.can.values_per_frame == 3
    assert len(p.can.response_ids) == 2 and p.can.request_data == b"R"


def _write_profile(tmp_path, replace: tuple[str, str]):
    text = load_dynpick_profile().path.read_text()
    assert replace[0] in text
    path = tmp_path / "custom.toml"
    path.write_text(text.replace(*replace))
    return path


@pytest.mark.parametrize(
    "replace, message",
    [
        (("max = 16383", "max = 16000"), "2**bits - 1"),
        (("baud = 921600", "baud = 921600\nflow = true"), "unknown key(s) 'flow'"),
        (("force = [24.9, 24.6, 24.5]", "force = [24.9, 0.0, 24.5]"), "3 positive numbers"),
        (("low = 16", "low = 9000"), "need 0 <= low < zero"),
        (('parity = "N"', 'parity = "E"'), "8N1"),
    ],
)
def test_profile_validation_names_the_problem(tmp_path, replace, message):
    path = _write_profile(tmp_path, replace)
    with pytest.raises(ProfileError, match=re.escape(message)) as info:
        load_dynpick_profile(path)
    assert str(path) in str(info.value)


def test_unknown_profile_lists_known():
    with pytest.raises(ProfileError, match="dynpick_wef6a200"):
        load_dynpick_profile("no_such_sensor")


def test_encode_record_shape():
    assert encode_record(0, [8192] * 6) == ZERO_RECORD
    frame = encode_record(7, [0x20F5, 0x2000, 0x1F0B, 0x2000, 0x2010, 0x3FFF])
    assert len(frame) == 27 and frame.startswith(b"7") and frame.endswith(b"3FFF\r\n")
    with pytest.raises(ValueError):
        encode_record(10, [0] * 6)


def test_parser_good_records():
    parser = RecordParser()
    records = parser.feed(REAL_SHAPE + ZERO_RECORD)
    assert [r.number for r in records] == [0, 0]
    assert records[0].counts == (0x20F5, 0x2000, 0x1F0B, 0x2000, 0x2010, 0x2000)
    assert records[1].counts == (8192,) * 6
    assert parser.malformed == 0


def test_parser_record_split_across_reads():
    parser = RecordParser()
    stream = encode_record(3, [1, 2, 3, 4, 5, 6]) + encode_record(4, [7, 8, 9, 10, 11, 12])
    out = []
    for i in range(0, len(stream), 5):
        out += parser.feed(stream[i : i + 5])
    assert [(r.number, r.counts) for r in out] == [
        (3, (1, 2, 3, 4, 5, 6)),
        (4, (7, 8, 9, 10, 11, 12)),
    ]
    assert parser.malformed == 0


def test_parser_lowercase_hex():
    record = RecordParser().feed(b"5" + b"1abc" * 6 + b"\r\n")
    assert record[0].counts == (0x1ABC,) * 6


@pytest.mark.parametrize(
    "bad",
    [
        b"garbage bytes\r\n",  # garbage
        REAL_SHAPE[:14] + b"\r\n",  # truncated record
        b"\x00\xff\x13" + REAL_SHAPE[:20] + b"\n",  # binary junk, then a torn record
        REAL_SHAPE[:5] + b"G" + REAL_SHAPE[6:],  # non-hex digit
        b"X" + REAL_SHAPE[1:],  # record number not a digit
        REAL_SHAPE[:-2] + b"\n\n",  # CR missing (and an empty line)
        b"0" + b"FFFF" * 6 + b"\r\n",  # above 14 bits: not a DynPick count
    ],
)
def test_parser_rejects_and_counts_bad_lines(bad):
    parser = RecordParser()
    assert parser.feed(bad) == []
    assert parser.malformed >= 1
    # the stream resynchronises: the next good record parses
    assert parser.feed(ZERO_RECORD)[0].counts == (8192,) * 6


def test_parser_missing_line_feed_loses_only_the_torn_record():
    parser = RecordParser()
    torn = encode_record(1, [100] * 6)[:-1]  # CR but no LF
    records = parser.feed(torn + encode_record(2, [200] * 6))
    assert [(r.number, r.counts) for r in records] == [(2, (200,) * 6)]
    assert parser.malformed == 1


def test_parser_counts_every_bad_chunk():
    parser = RecordParser()
    stream = (
        b"xx\r\n"
        + ZERO_RECORD
        + REAL_SHAPE[:10]
        + b"\r\n"
        + b"0"
        + b"zzzz" * 6
        + b"\r\n"
        + REAL_SHAPE
    )
    records = parser.feed(stream)
    assert len(records) == 2 and parser.malformed == 3 and parser.records == 2


def test_parser_drops_endless_garbage_without_lf():
    parser = RecordParser()
    assert parser.feed(b"A" * 500) == []
    assert parser.malformed == 1
    assert parser.feed(b"\r\n" + ZERO_RECORD)[-1].counts == (8192,) * 6


def test_counts_round_trip_within_half_a_count(profile):
    wrench = np.array([3.1, -150.0, 42.0, 1.5, -3.9, 0.02])
    offset = np.array([8342, 8230, 8055, 8134, 8192, 8436])  # KobeKosen's no-load offsets
    counts = wrench_to_counts(wrench, profile, offset)
    assert counts.dtype.kind == "i"
    back = counts_to_wrench(counts, offset, profile)
    assert np.all(np.abs(back - wrench) <= 0.5 / profile.sensitivity + 1e-12)


def test_counts_clip_to_the_14_bit_range(profile):
    counts = wrench_to_counts([1e4, -1e4, 0, 0, 0, 0], profile, [8192] * 6)
    assert counts[0] == profile.max_count and counts[1] == 0


def test_python_float_paths_match_the_array_operations_bit_for_bit(profile):
    """The record path (wrench_to_record, sample() of a tuple) gives exactly what the array
    operations give: round(offset + S F + noise) with half to even, clipping, then (c - zero) / S."""
    rng = np.random.default_rng(7)
    converter = WrenchConverter(profile)
    converter.set_zero(np.full(6, 8190.37))
    for k in range(500):
        wrench = rng.normal(0.0, 10.0 ** rng.uniform(-3, 3.5), 6)  # up to far beyond the range
        offset = 8192.0 + rng.integers(-400, 400, 6) + (0.5 if k % 4 == 0 else 0.0)
        axis = k % 6  # a wrench that lands exactly on half a count
        wrench[axis] = (np.rint(wrench[axis] * profile.sensitivity[axis]) + 0.5) / profile.sensitivity[axis]
        seed, noise = int(rng.integers(1 << 30)), 0.0 if k % 3 == 0 else 1.0
        raw = offset + profile.sensitivity * wrench
        if noise:
            raw = raw + np.random.default_rng(seed).normal(0.0, noise, 6)
        expected = np.minimum(np.maximum(np.rint(raw), 0.0), profile.max_count).astype(np.int64)
        record = wrench_to_record(wrench, profile, offset, np.random.default_rng(seed), noise)
        assert all(type(c) is int for c in record) and list(record) == expected.tolist()
        counts = wrench_to_counts(wrench, profile, offset, np.random.default_rng(seed), noise)
        assert np.array_equal(counts, expected)
        from_array, from_record = converter.sample(0.0, expected), converter.sample(0.0, record)
        for name in ("force", "torque"):
            a, b = getattr(from_array, name), getattr(from_record, name)
            assert np.array_equal(a.view(np.int64), b.view(np.int64))
        assert from_array.saturated == from_record.saturated and from_array.raw == from_record.raw


def test_noise_has_the_requested_spread(profile):
    rng = np.random.default_rng(1)
    samples = np.array(
        [wrench_to_counts(np.zeros(6), profile, [8192.4] * 6, rng, 2.0) for _ in range(3000)]
    )
    assert np.allclose(samples.std(axis=0), 2.0, rtol=0.1)
    assert np.allclose(samples.mean(axis=0), 8192.4, atol=0.15)


def test_sensitivity_reply_round_trip():
    s6 = b"65.470,65.440,65.080,1638.500,1639.250,1640.750\r\n"  # S6's default reply
    assert parse_sensitivity_reply(s6).tolist() == [65.47, 65.44, 65.08, 1638.5, 1639.25, 1640.75]
    values = [24.9, 24.6, 24.5, 1664.7, 1639.7, 1638.0]
    assert parse_sensitivity_reply(encode_sensitivity_reply(values)).tolist() == values
    assert parse_sensitivity_reply(b"") is None
    assert parse_sensitivity_reply(b"1,2,3,4,5\r\n") is None
    assert parse_sensitivity_reply(b"1,2,3,4,5,-6\r\n") is None


def test_can_payload_round_trip():
    layout = load_dynpick_profile("dynpick_can").can
    counts = (0, 8192, 16383, 100, 9000, 8191)
    frames = encode_can_payloads(counts, layout)
    assert [i for i, _ in frames] == list(layout.response_ids)
    assert frames[0][1] == bytes.fromhex("e000 0000 1fff")  # big-endian int16, count - 8192
    assert (
        decode_can_payload(frames[0][1], layout) + decode_can_payload(frames[1][1], layout)
        == counts
    )
    assert decode_can_payload(frames[0][1][:-1], layout) is None


def test_converter_mounting_and_sign(profile):
    sens = profile.sensitivity
    push_down = [8192, 8192, 8192 - round(5 * sens[2]), 8192, 8192, 8192]
    identity = WrenchConverter(profile)
    assert identity.sample(0.0, push_down).force[2] == pytest.approx(-5.0, abs=0.5 / sens[2])
    flipped = WrenchConverter(profile, rotation=np.diag([1.0, -1.0, -1.0]))
    assert flipped.sample(0.0, push_down).force[2] == pytest.approx(5.0, abs=0.5 / sens[2])
    # torque shifted by offset x force: 1 N along x, sensor 0.1 m above the reference point
    along_x = [8192 + round(sens[0]), 8192, 8192, 8192, 8192, 8192]
    shifted = WrenchConverter(profile, offset=(0.0, 0.0, 0.1)).sample(0.0, along_x)
    fx = round(sens[0]) / sens[0]
    assert shifted.force == pytest.approx([fx, 0.0, 0.0])
    assert shifted.torque == pytest.approx([0.0, 0.1 * fx, 0.0], abs=1e-12)
    with pytest.raises(ConfigError, match="rotation"):
        WrenchConverter(profile, rotation=np.diag([1.0, 1.0, -1.0]))


def test_converter_saturation_flags(profile):
    conv = WrenchConverter(profile)
    counts = [
        0,
        profile.saturation_low,
        profile.saturation_low + 1,
        8192,
        profile.saturation_high,
        profile.max_count,
    ]
    assert conv.sample(0.0, counts).saturated == (True, True, False, False, True, True)


def test_a_non_finite_wrench_gives_what_the_array_operations_make_of_it(profile):
    offset = [8192.0] * 6
    for bad in (np.nan, np.inf, -np.inf, 1e308):
        wrench = np.array([1.0, bad, 0.0, 0.0, bad, 0.0])
        with np.errstate(invalid="ignore", over="ignore"):
            raw = offset + profile.sensitivity * wrench
            expected = np.minimum(np.maximum(np.rint(raw), 0.0), profile.max_count).astype(np.int64)
            record = wrench_to_record(wrench, profile, offset)
        assert list(record) == expected.tolist()


@pytest.mark.parametrize("length", [1, 5, 7])
def test_a_wrong_number_of_values_or_counts_is_refused(profile, length):
    """The per-record formulas trust their six values; the public entry points check them."""
    with pytest.raises(ValueError, match="6 values"):
        wrench_to_record(np.zeros(length), profile, [8192] * 6)
    with pytest.raises(ValueError, match="6 values"):
        wrench_to_record(np.zeros(6), profile, [8192] * length)
    with pytest.raises(ValueError, match="6 counts"):
        WrenchConverter(profile).sample(0.0, (8192,) * length)
    with pytest.raises(ValueError, match="6 counts"):
        WrenchConverter(profile).sample(0.0, np.full(length, 8192))

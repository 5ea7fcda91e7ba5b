"""The Flock of Birds record codec: record encoding, and the framing decoder under line
faults and random bytes."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import ParameterError
from runtime.drivers.bird_codec import (
    PHASING_BIT,
    RECORD_SIZE,
    RecordDecoder,
    decode_record,
    encode_position_angles,
)

FS = (36.0, 72.0)


def pos_in(fs):
    return st.floats(-fs, fs * (1 - 1 / 8192), allow_nan=False)


angle = st.floats(-180.0, 180.0, exclude_max=True, allow_nan=False)


def wrap_deg(d):
    return (d + 180.0) % 360.0 - 180.0


@st.composite
def pose_and_scale(draw):
    fs = draw(st.sampled_from(FS))
    return fs, [draw(pos_in(fs)) for _ in range(3)] + [draw(angle) for _ in range(3)]


# ---------------------------------------------------------------- encoding and decoding


@settings(max_examples=500, deadline=None)
@given(pose_and_scale())
def test_round_trip_to_the_resolution(case):
    fs, v = case
    raw = encode_position_angles(*v, full_scale_in=fs)
    rec = decode_record(raw, fs)
    got = [rec.x_in, rec.y_in, rec.z_in, rec.azimuth_deg, rec.elevation_deg, rec.roll_deg]
    for i in range(3):
        assert abs(got[i] - v[i]) <= fs / 16384 + 1e-12  # half a step of fs / 8192
    for i in range(3, 6):
        assert abs(wrap_deg(got[i] - v[i])) <= 180.0 / 16384 + 1e-12
    assert encode_position_angles(*got, full_scale_in=fs) == raw  # decoded values are exact


@settings(max_examples=300, deadline=None)
@given(pose_and_scale())
def test_phasing_bit_on_exactly_the_first_byte(case):
    fs, v = case
    raw = encode_position_angles(*v, full_scale_in=fs)
    assert len(raw) == RECORD_SIZE
    assert raw[0] & PHASING_BIT
    assert not any(b & PHASING_BIT for b in raw[1:])


def test_manual_example_words():
    """The worked example of the Ascension manuals (laserBIRD guide, RS232 data format):
    bytes C8 08 / 51 19 / 59 2A give the words 0x1120, 0x3344, 0x5564."""
    raw = bytes([0xC8, 0x08, 0x51, 0x19, 0x59, 0x2A]) + bytes(6)
    rec = decode_record(raw, 36)
    assert rec.x_in == pytest.approx(0x1120 * 36 / 32768)
    assert rec.y_in == pytest.approx(0x3344 * 36 / 32768)
    assert rec.z_in == pytest.approx(0x5564 * 36 / 32768)
    assert encode_position_angles(rec.x_in, rec.y_in, rec.z_in, 0, 0, 0)[:6] == raw[:6]


def test_signs_scales_and_order():
    raw = encode_position_angles(-36.0, 18.0, -9.0, 90.0, -45.0, -180.0)
    rec = decode_record(raw)
    assert (rec.x_in, rec.y_in, rec.z_in) == (-36.0, 18.0, -9.0)
    assert (rec.azimuth_deg, rec.elevation_deg, rec.roll_deg) == (90.0, -45.0, -180.0)
    assert raw[:2] == bytes([0x80, 0x40])  # -36 in = 0x8000: LS byte 0 + phasing, MS 0x40
    rec72 = decode_record(encode_position_angles(70.0, 0, 0, 0, 0, 0, full_scale_in=72), 72)
    assert rec72.x_in == pytest.approx(70.0, abs=72 / 16384)
    assert decode_record(encode_position_angles(0, 0, 0, 180.0, 540.0, -190.0)).azimuth_deg \
        == -180.0  # angles wrap into [-180, 180)


@pytest.mark.parametrize("bad", [dict(x_in=36.0), dict(y_in=-36.1), dict(z_in=math.nan),
                                 dict(az_deg=math.inf)])
def test_encode_refuses_what_the_record_cannot_carry(bad):
    v = dict(x_in=0.0, y_in=0.0, z_in=0.0, az_deg=0.0, el_deg=0.0, roll_deg=0.0) | bad
    with pytest.raises(ParameterError):
        encode_position_angles(**v)
    with pytest.raises(ParameterError):
        encode_position_angles(0, 0, 0, 0, 0, 0, full_scale_in=48)


# ---------------------------------------------------------------- the framing decoder


def random_records(n, seed, fs=36.0):
    rng = random.Random(seed)
    return [encode_position_angles(*(rng.uniform(-fs, fs * 0.999) for _ in range(3)),
                                   *(rng.uniform(-180, 179.9) for _ in range(3)),
                                   full_scale_in=fs) for _ in range(n)]


def corrupt(records, seed, p_drop=0.0, p_dup=0.0, p_flip=0.0):
    rng = random.Random(seed)
    out = bytearray()
    for b in b"".join(records):
        if rng.random() < p_drop:
            continue
        if rng.random() < p_flip:
            b ^= PHASING_BIT
        out.append(b)
        if rng.random() < p_dup:
            out.append(b)
    return bytes(out)


def feed_in_chunks(dec, data, seed):
    rng = random.Random(seed)
    out, i = [], 0
    while i < len(data):
        n = rng.randint(1, 40)
        out += dec.feed(data[i:i + n], t=float(i))
        i += n
    return out + dec.flush()


def test_clean_stream_decodes_every_record_without_resync():
    recs = random_records(500, 1)
    dec = RecordDecoder()
    got = feed_in_chunks(dec, b"".join(recs), 2)
    assert [r.raw for r in got] == recs
    assert dec.resyncs == 0 and dec.discarded_bytes == 0 and dec.records == 500


def test_last_record_waits_for_confirmation():
    a, b = random_records(2, 3)
    dec = RecordDecoder()
    assert dec.feed(a, t=1.0) == [] and dec.has_pending and dec.pending_t == 1.0
    got = dec.feed(b[:1], t=2.0)  # the next record's phasing byte confirms the first
    assert [r.raw for r in got] == [a] and got[0].t == 1.0
    assert dec.feed(b[1:]) == []
    assert [r.raw for r in dec.flush()] == [b] and dec.flush() == []


def test_doubled_last_byte_is_caught():
    a, b = random_records(2, 4)
    dec = RecordDecoder()
    got = dec.feed(a + a[-1:] + b) + dec.flush()
    assert [r.raw for r in got] == [b]
    assert dec.resyncs == 1 and dec.discarded_bytes == 13


@pytest.mark.parametrize("faults", [dict(p_drop=0.01), dict(p_dup=0.01), dict(p_flip=0.005),
                                    dict(p_drop=0.003, p_flip=0.003)],
                         ids=["drop", "dup", "flip", "drop+flip"])
def test_faulty_stream_resyncs_and_never_returns_a_wrong_record(faults):
    sent = random_records(3000, 5)
    data = corrupt(sent, 6, **faults)
    dec = RecordDecoder()
    got = feed_in_chunks(dec, data, 7)
    sent_set = set(sent)
    assert all(r.raw in sent_set for r in got), "a record not sent was returned"
    # in order, each at most once
    idx = {raw: i for i, raw in enumerate(sent)}
    order = [idx[r.raw] for r in got]
    assert order == sorted(set(order))
    assert dec.resyncs > 10
    assert len(got) > 0.6 * len(sent)


def test_what_framing_cannot_see():
    """A lost and a doubled byte in the same record cancel out: the protocol has no checksum
    (the supervisor's plausibility checks must catch such a record)."""
    a, b = random_records(2, 8)
    bad = a[:3] + a[4:8] + a[7:]  # byte 3 lost, byte 7 doubled: still 12 bytes
    got = RecordDecoder().feed(bad + b)
    assert len(got) == 1 and got[0].raw != a


@settings(max_examples=2000, deadline=None)
@given(st.lists(st.binary(max_size=64), max_size=8))
def test_random_bytes_never_raise(chunks):
    dec = RecordDecoder()
    got = []
    for c in chunks:
        got += dec.feed(c)
    got += dec.flush()
    for r in got:  # whatever comes out is framed as a record
        assert len(r.raw) == RECORD_SIZE and r.raw[0] & PHASING_BIT
        assert not any(b & PHASING_BIT for b in r.raw[1:])
        assert abs(r.x_in) <= 36 and abs(r.azimuth_deg) <= 180
    assert dec.resyncs >= 0 and dec.discarded_bytes >= 0
    # the split does not matter
    whole = RecordDecoder()
    assert [r.raw for r in whole.feed(b"".join(chunks)) + whole.flush()] == [r.raw for r in got]


"""The Flock of Birds POSITION/ANGLES protocol: record encoding, the framing decoder under
line faults and random bytes, the calibration, and the driver on a bare pseudo-terminal."""

from __future__ import annotations

import math
import os
import random
import time
import tty

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import CradleError, ParameterError
from runtime.drivers.flock_of_birds import (
    INCH,
    PHASING_BIT,
    RECORD_SIZE,
    BirdRecord,
    Calibration,
    FlockOfBirdsDriver,
    RecordDecoder,
    TrackerError,
    TrackerLost,
    TrackerTimeout,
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


# ---------------------------------------------------------------- calibration

CAL = dict(plane_axes=["x", "-z"], rotation=0.3, translation=[0.2, -0.1], phi_angle="roll",
           phi_sign=-1, phi_offset=0.1)


def test_calibration_dict_round_trip_and_defaults():
    c = Calibration.from_dict(CAL)
    assert Calibration.from_dict(c.to_dict()) == c
    assert Calibration.from_dict(None) == Calibration() == Calibration.from_dict({})
    rec = decode_record(encode_position_angles(10.0, -5.0, 3.0, 30.0, 0, 0))
    x, y, phi = Calibration().to_bed(rec)
    assert (x, y) == pytest.approx((rec.x_in * INCH, rec.y_in * INCH))
    assert phi == pytest.approx(math.radians(rec.azimuth_deg))


@pytest.mark.parametrize("bad", [dict(plane_axes=["x", "x"]), dict(plane_axes=["x"]),
                                 dict(plane_axes="xy"), dict(plane_axes=["x", "w"]),
                                 dict(rotation="0"), dict(translation=[0.0]),
                                 dict(translation=5), dict(phi_angle="yaw"), dict(phi_sign=2),
                                 dict(phi_offset=math.nan), dict(scale=1.0), [1, 2]])
def test_calibration_refuses_bad_configuration(bad):
    with pytest.raises(ParameterError):
        Calibration.from_dict(bad)


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1),
       st.sampled_from(["azimuth", "elevation", "roll"]), st.sampled_from([1, -1]),
       st.sampled_from([("x", "y"), ("-y", "z"), ("z", "-x")]))
def test_calibration_inverse(x, y, phi, which, sign, axes):
    c = Calibration(plane_axes=axes, rotation=-0.7, translation=(0.05, 0.1), phi_angle=which,
                    phi_sign=sign, phi_offset=0.2)
    s = c.to_sensor(x, y, phi, out_of_plane_in=4.0)
    rec = BirdRecord(*s, raw=b"")
    x2, y2, phi2 = c.to_bed(rec)
    assert (x2, y2) == pytest.approx((x, y), abs=1e-12)
    assert math.remainder(phi2 - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------- driver on a bare pty


@pytest.fixture
def bare_pty():
    """A pseudo-terminal with nobody serving it: ``(master_fd, slave_path)``."""
    m, s = os.openpty()
    tty.setraw(s)
    yield m, os.ttyname(s)
    for fd in (m, s):
        try:
            os.close(fd)
        except OSError:
            pass


def test_point_times_out_on_a_silent_tracker(bare_pty):
    m, path = bare_pty
    drv = FlockOfBirdsDriver(path, timeout=0.05)
    with pytest.raises(TrackerTimeout) as e:
        drv.point()
    assert isinstance(e.value, TrackerError) and isinstance(e.value, CradleError)
    assert os.read(m, 16) == b"BB"  # two tries
    assert drv.read_latest() is None
    drv.close()
    drv.close()
    with pytest.raises(TrackerLost):
        drv.read_latest()


def test_commands_are_the_documented_bytes(bare_pty):
    m, path = bare_pty
    with FlockOfBirdsDriver(path, timeout=0.02) as drv:
        drv.select_position_angles()
        drv.start_stream()
        assert drv.streaming
        assert drv.stop_stream() is None
        assert not drv.streaming
        assert os.read(m, 16) == b"Y@B" == bytes([0x59, 0x40, 0x42])


def poll_until(drv, ok, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = drv.read_latest()
        if ok(s):
            return s
        time.sleep(0.001)
    raise AssertionError("nothing read in time")


def test_driver_reads_records_written_to_the_line(bare_pty):
    m, path = bare_pty
    cal = Calibration.from_dict(CAL)
    ser = serial.Serial(path, timeout=0)
    drv = FlockOfBirdsDriver(ser, calibration=cal, guard_s=0.002)
    drv.max_jump_m = drv.max_jump_rad = math.inf   # random records jump: framing only here
    a, b = random_records(2, 9)
    os.write(m, a)
    os.write(m, b[:5])
    first = poll_until(drv, lambda s: s is not None)  # 'a' is confirmed by b's phasing byte
    assert (first.x, first.y, first.phi) == cal.to_bed(decode_record(a))
    os.write(m, b[5:])  # b completes; it has no successor: accepted once quiet for guard_s
    second = poll_until(drv, lambda s: s is not first)
    assert (second.x, second.y, second.phi) == cal.to_bed(decode_record(b))
    assert second.t > first.t
    drv.close()
    assert ser.is_open  # a port passed in stays open
    ser.close()


def test_open_failure_is_a_tracker_error(tmp_path):
    with pytest.raises(TrackerError):
        FlockOfBirdsDriver(str(tmp_path / "no-such-tty"))
    with pytest.raises(ParameterError):
        FlockOfBirdsDriver(str(tmp_path / "x"), full_scale_in=48)


def test_plausibility_gate_drops_a_jumping_record_and_follows_a_real_move(bare_pty):
    """A corrupted record that passes the framing (lost + duplicated byte) jumps: the
    streamed reading drops it; two consecutive records that agree are a real move."""
    m, path = bare_pty
    cal = Calibration.from_dict(CAL)
    ser = serial.Serial(path, timeout=0)
    drv = FlockOfBirdsDriver(ser, calibration=cal, guard_s=0.002)
    base = encode_position_angles(5.0, 1.0, 8.0, 10.0, 0.0, 0.0)
    jump = encode_position_angles(15.0, 1.0, 8.0, 10.0, 0.0, 0.0)   # 10 inches away
    os.write(m, base + base)
    first = poll_until(drv, lambda s: s is not None)
    os.write(m, jump + base)
    time.sleep(0.05)
    s = poll_until(drv, lambda s: s is not first)
    assert (s.x, s.y, s.phi) == (first.x, first.y, first.phi)   # the jump was dropped
    assert drv.implausible == 1
    os.write(m, jump + jump + jump)                                # the patient really moved
    moved = poll_until(drv, lambda s: abs(s.x - first.x) > 0.1 or abs(s.y - first.y) > 0.1)
    assert moved is not None
    drv.close()
    ser.close()

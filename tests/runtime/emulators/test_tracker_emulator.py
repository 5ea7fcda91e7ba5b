"""End to end over a real pseudo-terminal: the emulated Flock of Birds served by
:class:`TrackerEmulator`, read by :class:`FlockOfBirdsDriver` (POINT, STREAM, line faults,
hang-up)."""

from __future__ import annotations

import math
import os
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import CradleError, ParameterError
from runtime.drivers.bird_calibration import INCH, Calibration
from runtime.drivers.bird_codec import decode_record
from runtime.drivers.flock_of_birds import FlockOfBirdsDriver, TrackerLost
from runtime.emulators.tracker_emulator import TrackerEmulator

CAL = Calibration.from_dict(dict(plane_axes=["x", "-z"], rotation=0.3,
                                 translation=[0.2, -0.1], phi_angle="roll", phi_sign=-1,
                                 phi_offset=0.1))
POS_TOL = 36 / 8192 * INCH  # one step of the 36 in scale [m] (rounding is half of it per axis)
PHI_TOL = math.radians(180 / 8192)


class Pose:
    """A settable true pose, safe to read from the emulator's thread."""

    def __init__(self, p=(0.1, 0.3, 0.2)):
        self._lock = threading.Lock()
        self._p = tuple(p)

    def set(self, p):
        with self._lock:
            self._p = tuple(p)

    def __call__(self):
        with self._lock:
            return self._p


def close_to(sample, p):
    return (abs(sample.x - p[0]) <= POS_TOL and abs(sample.y - p[1]) <= POS_TOL
            and abs(math.remainder(sample.phi - p[2], 2 * math.pi)) <= PHI_TOL)


@pytest.fixture(scope="module")
def served():
    """One emulator and one driver for the fault-free tests of this module."""
    pose = Pose()
    em = TrackerEmulator(pose, CAL, rate_hz=200.0).start()
    drv = FlockOfBirdsDriver(em.slave_path, calibration=CAL, timeout=0.5)
    drv.select_position_angles()
    yield pose, em, drv
    drv.close()
    em.stop()


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-1.5, 1.5))
def test_point_gives_the_emulated_pose(served, x, y, phi):
    pose, em, drv = served
    pose.set((x, y, phi))
    t0 = time.monotonic()
    s = drv.point()
    assert t0 <= s.t <= time.monotonic()
    assert close_to(s, (x, y, phi)), (s, (x, y, phi))


def test_stream_read_latest_follows_the_pose(served):
    pose, em, drv = served
    pose.set((0.05, 0.25, -0.3))
    drv.start_stream()
    try:
        seen = []
        end = time.monotonic() + 0.25
        while time.monotonic() < end:
            s = drv.read_latest()
            if s is not None and (not seen or s.t != seen[-1].t):
                seen.append(s)
            time.sleep(0.001)
        assert len(seen) >= 10  # 200 Hz for 0.25 s: 50 expected
        assert all(close_to(s, (0.05, 0.25, -0.3)) for s in seen[1:])
        pose.set((-0.1, 0.2, 0.4))  # the stream follows a new pose
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not close_to(drv.read_latest(), (-0.1, 0.2, 0.4)):
            time.sleep(0.001)
        assert close_to(drv.read_latest(), (-0.1, 0.2, 0.4))
        assert all(b - a > 0 for a, b in zip((s.t for s in seen), (s.t for s in seen[1:])))
    finally:
        drv.stop_stream()
    assert not em.streaming
    n = em.records_sent
    time.sleep(0.05)
    assert em.records_sent == n  # STREAM really ended
    assert bytes(em.commands)[:1] == b"Y" and b"@" in bytes(em.commands)


def test_stream_at_50_hz(served):
    pose, em, drv = served
    em2 = TrackerEmulator(Pose((0.0, 0.2, 0.0)), CAL, rate_hz=50.0).start()
    try:
        with FlockOfBirdsDriver(em2.slave_path, calibration=CAL) as d2:
            d2.start_stream()
            ts = []
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                s = d2.read_latest()
                if s is not None and (not ts or s.t != ts[-1]):
                    ts.append(s.t)
                time.sleep(0.002)
            d2.stop_stream()
        gaps = [b - a for a, b in zip(ts, ts[1:])]
        assert 8 <= len(ts) <= 17  # 15 expected in 0.3 s
        assert sum(gaps) / len(gaps) == pytest.approx(0.02, rel=0.3)
    finally:
        em2.stop()


@pytest.mark.parametrize("faults", [dict(p_drop=0.01, p_flip=0.01), dict(p_dup=0.02)],
                         ids=["drop+flip", "dup"])
def test_faulty_line_no_wrong_measurement(faults):
    t0 = time.monotonic()

    def moving():  # every record different
        t = time.monotonic() - t0
        return 0.1 * math.sin(3 * t), 0.25 + 0.05 * math.cos(2 * t), 0.5 * math.sin(t)

    em = TrackerEmulator(moving, CAL, rate_hz=500.0, seed=11, **faults).start()
    try:
        drv = FlockOfBirdsDriver(em.slave_path, calibration=CAL, guard_s=0.002)
        drv.start_stream()
        samples = []
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            s = drv.read_latest()
            if s is not None and (not samples or s.t != samples[-1].t):
                samples.append(s)
            time.sleep(0.0005)
        drv.stop_stream()
        sent = {CAL.to_bed(decode_record(raw)) for raw in em.sent_records()}
        assert len(samples) > 20  # 500 Hz for 0.6 s, a record per read
        assert all((s.x, s.y, s.phi) in sent for s in samples), "a wrong measurement"
        assert drv.decoder.resyncs > 0
        assert em.bytes_dropped + em.bytes_flipped + em.bytes_duplicated > 0
        drv.close()
    finally:
        em.stop()


def test_hang_up_raises_tracker_lost():
    em = TrackerEmulator(Pose(), CAL).start()
    try:
        drv = FlockOfBirdsDriver(em.slave_path, calibration=CAL)
        drv.start_stream()
        end = time.monotonic() + 2.0
        while drv.read_latest() is None and time.monotonic() < end:
            time.sleep(0.001)
        assert drv.latest is not None
        em.hang_up()
        with pytest.raises(TrackerLost) as e:
            drv.read_latest()
        assert isinstance(e.value, CradleError) and e.value.exit_code == 5
        assert "stop the bed" in e.value.one_line()
        with pytest.raises(TrackerLost):
            drv.point()
        drv.close()
    finally:
        em.stop()


def test_hang_up_during_a_blocking_point():
    em = TrackerEmulator(Pose(), CAL).start()
    try:
        drv = FlockOfBirdsDriver(em.slave_path, calibration=CAL, timeout=2.0)
        em.mute = True  # the bird goes silent
        threading.Timer(0.05, em.hang_up).start()
        t = time.monotonic()
        with pytest.raises(TrackerLost):
            drv.point()
        assert time.monotonic() - t < 1.0
        drv.close()
    finally:
        em.stop()


def test_mute_bird_times_out_and_recovers():
    from runtime.drivers.flock_of_birds import TrackerTimeout

    em = TrackerEmulator(Pose((0.0, 0.2, 0.1)), CAL).start()
    try:
        with FlockOfBirdsDriver(em.slave_path, calibration=CAL, timeout=0.05) as drv:
            em.mute = True
            with pytest.raises(TrackerTimeout):
                drv.point()
            em.mute = False
            assert close_to(drv.point(), (0.0, 0.2, 0.1))
    finally:
        em.stop()


def test_start_stop_are_clean():
    before = threading.active_count()
    em = TrackerEmulator(Pose(), rate_hz=100.0)
    with pytest.raises(RuntimeError):
        _ = em.slave_path
    em.start()
    path = em.slave_path
    assert path.startswith("/dev/")
    with pytest.raises(RuntimeError):
        em.start()
    fds = (em._master, em._slave, em._wake_r, em._wake_w)
    em.stop()
    em.stop()
    assert threading.active_count() == before
    for fd in fds:
        with pytest.raises(OSError):
            os.fstat(fd)


def test_emulator_clips_out_of_range_and_checks_parameters():
    em = TrackerEmulator(Pose((5.0, 0.0, 0.0)))  # 5 m: beyond the 36 in range
    rec = decode_record(em.record())
    assert rec.x_in == pytest.approx(36.0, abs=0.01) and em.saturated == 1
    for bad in (dict(p_drop=1.5), dict(rate_hz=0.0), dict(full_scale_in=40)):
        with pytest.raises(ParameterError):
            TrackerEmulator(Pose(), **bad)


def test_drop_every_loses_every_nth_byte():
    """``drop_every=37``: the deterministically lossy line of issue 10 (a third of the
    12-byte records lose a byte)."""
    emu = TrackerEmulator(lambda: (0.0, 0.1, 0.0))
    emu.set_faults(drop_every=37)
    rec = bytes(range(12))
    sent = b"".join(emu._faulty(rec) for _ in range(37))
    assert len(sent) == 37 * 12 - 12 and emu.bytes_dropped == 12
    with pytest.raises(ParameterError):
        emu.set_faults(drop_every=-1)

"""The Flock of Birds driver on a bare pseudo-terminal: the command bytes, timeouts, reading
records from the line, open failures and the plausibility gate."""

from __future__ import annotations

import math
import os
import random
import time
import tty

import pytest
import serial

from planner.errors import CradleError, ParameterError
from runtime.drivers.bird_calibration import Calibration
from runtime.drivers.bird_codec import decode_record, encode_position_angles
from runtime.drivers.flock_of_birds import FlockOfBirdsDriver, TrackerError, TrackerLost, TrackerTimeout

CAL = dict(plane_axes=["x", "-z"], rotation=0.3, translation=[0.2, -0.1], phi_angle="roll",
           phi_sign=-1, phi_offset=0.1)
"""The calibration of ``test_bird_calibration.py``."""


def random_records(n, seed, fs=36.0):
    """As in ``test_bird_codec.py``: ``n`` random records."""
    rng = random.Random(seed)
    return [encode_position_angles(*(rng.uniform(-fs, fs * 0.999) for _ in range(3)),
                                   *(rng.uniform(-180, 179.9) for _ in range(3)),
                                   full_scale_in=fs) for _ in range(n)]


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


def test_a_second_driver_on_the_same_tracker_port_is_refused(bare_pty):
    """One program at a time on the tracker's port (:mod:`runtime.drivers.port_lock`)."""
    _, path = bare_pty
    first = FlockOfBirdsDriver(path)
    try:
        with pytest.raises(TrackerError, match="in use") as info:
            FlockOfBirdsDriver(path)
        assert "another program has it open" in info.value.one_line()
    finally:
        first.close()
    FlockOfBirdsDriver(path).close()            # free again once the first is closed

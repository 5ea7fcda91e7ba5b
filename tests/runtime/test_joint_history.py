"""The encoders' recent readings: the joints at a tracker record's own time."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.joint_history import HISTORY_LENGTH, JointHistory, history_length


def test_the_joints_between_two_readings_are_interpolated():
    h = JointHistory()
    h.add(0.00, [0.0, 0.0, 0.0, 0.0])
    h.add(0.01, [0.1, -0.2, 1.0, 2.0])
    h.add(0.02, [0.3, -0.2, 1.0, 4.0])
    assert h.at(0.005) == pytest.approx([0.05, -0.1, 0.5, 1.0])
    assert h.at(0.015) == pytest.approx([0.2, -0.2, 1.0, 3.0])
    assert h.at(0.01) == pytest.approx([0.1, -0.2, 1.0, 2.0])


def test_outside_the_history_the_nearest_reading():
    h = JointHistory(length=3)
    assert h.at(1.0) is None
    for k in range(5):
        h.add(0.01 * k, [float(k)] * 4)
    assert len(h) == 3                         # the oldest dropped
    assert h.at(-1.0) == pytest.approx([2.0] * 4)
    assert h.at(0.5) == pytest.approx([4.0] * 4)


def test_a_repeated_or_older_reading_is_ignored_and_results_are_copies():
    h = JointHistory()
    h.add(0.01, [1.0, 1.0, 1.0, 1.0])
    h.add(0.01, [9.0, 9.0, 9.0, 9.0])
    h.add(0.005, [7.0, 7.0, 7.0, 7.0])
    assert len(h) == 1
    q = h.at(0.01)
    q[:] = 5.0
    assert h.at(0.01) == pytest.approx([1.0] * 4)
    src = np.array([2.0, 2.0, 2.0, 2.0])
    h.add(0.02, src)
    src[:] = 0.0
    assert h.at(0.02) == pytest.approx([2.0] * 4)


def test_a_time_that_is_not_a_number_reads_the_newest_and_is_not_kept():
    h = JointHistory()
    h.add(0.0, [0.0] * 4)
    h.add(0.01, [1.0] * 4)
    h.add(float("nan"), [9.0] * 4)
    assert len(h) == 2
    assert h.at(float("nan")) == pytest.approx([1.0] * 4)
    assert h.at(float("inf")) == pytest.approx([1.0] * 4)


def test_the_history_reaches_as_far_back_as_a_record_may_be_old():
    assert history_length(0.1, 0.01) == HISTORY_LENGTH          # the supervisor's default
    assert history_length(0.5, 0.01) == 52
    assert history_length(0.5, 0.02) == HISTORY_LENGTH + 11
    assert history_length(float("inf"), 0.01) == HISTORY_LENGTH
    h = JointHistory(history_length(0.5, 0.01))
    for k in range(100):
        h.add(0.01 * k, [float(k)] * 4)
    assert h.at(0.99 - 0.45) == pytest.approx([54.0] * 4)       # 0.45 s back: still there


def test_the_velocity_is_the_difference_over_the_last_readings():
    h = JointHistory()
    assert h.velocity(2) is None
    h.add(0.00, [0.0, 0.0, 0.0, 0.0])
    assert h.velocity(2) is None                          # one reading: no difference
    h.add(0.01, [0.01, 0.0, 0.1, -0.1])
    assert h.velocity(2) == pytest.approx([1.0, 0.0, 10.0, -10.0])    # the two there are
    h.add(0.02, [0.03, 0.0, 0.2, -0.2])
    h.add(0.03, [0.06, 0.0, 0.3, -0.3])
    assert h.velocity(2) == pytest.approx([2.5, 0.0, 10.0, -10.0])    # 0.01 -> 0.03 s
    assert h.velocity(1) == pytest.approx([3.0, 0.0, 10.0, -10.0])

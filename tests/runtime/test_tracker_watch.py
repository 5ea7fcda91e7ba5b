"""The watch of a tracker that no longer follows the body (runtime.tracker_watch), on
synthetic records: a reading that stands still, or repeats itself, while the joints move the
body is told; one that follows, lags (a push holding the body back) or a bed at rest is not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.interface import TrackerSample
from runtime.tracker_watch import (
    HOLD_RECORDS,
    MIN_RECORDS,
    REPEAT_RECORDS,
    TrackerFollowWatch,
    WindowSlope,
    motion_measure,
)

DT = 0.02                       # the 50 Hz tracker
RATE = math.radians(1.7) / 0.3  # the default turn's inclination rate [rad/s]
J = np.eye(4)                   # dp/dq: the joints move as the pose does


def feed(watch, n, reading_of, q_of, t0=0.0):
    """Feed ``n`` records; the first reason returned, with its record index, or None."""
    for k in range(n):
        t = t0 + k * DT
        x, y, phi = reading_of(t)
        reason = watch.update(TrackerSample(t, x, y, phi), q_of(t), J)
        if reason:
            return k, reason
    return None


def turning(t):
    return np.array([0.0, 0.0, RATE * t, 0.0])


def test_the_measure_and_the_slope():
    assert motion_measure(np.array([0.005, 0.0, 0.0])) == pytest.approx(1.0)
    assert motion_measure(np.array([0.003, 0.004, math.radians(1.0)])) == pytest.approx(math.sqrt(2))
    # the running slope of a sliding window is the least-squares fit of the window, also
    # after many records and a re-anchoring
    rng = np.random.default_rng(0)
    fit, window = WindowSlope(), []
    for k in range(1000):
        t = 100.0 + k * DT
        row = (0.3 + 0.01 * t + rng.normal(0, 1e-3), -0.2 * t, math.sin(t))
        window.append((t, row))
        fit.add(t, row)
        if len(window) > 15:
            fit.drop(*window.pop(0))
        if fit.needs_refresh(t):
            fit.refresh(window)
        if k % 97 == 0 and len(window) > 2:
            ts = np.array([w[0] for w in window])
            ys = np.array([w[1] for w in window])
            assert fit.slope() == pytest.approx(np.polyfit(ts, ys, 1)[0], rel=1e-7, abs=1e-9)
    empty = WindowSlope()
    empty.add(1.0, (1.0, 2.0, 3.0))
    assert empty.slope() == (0.0, 0.0, 0.0)
    empty.add(1.0, (2.0, 2.0, 3.0))             # two records at one time: no spread
    assert empty.slope() == (0.0, 0.0, 0.0)


def test_a_reading_that_follows_the_body_or_lags_under_a_push_is_never_taken_for_frozen():
    rng = np.random.default_rng(1)
    for share in (1.0, 0.4):          # 0.4: the demo's push holding the body back (measured)
        watch = TrackerFollowWatch()
        def reading(t, share=share):
            return (rng.normal(0, 5e-4), rng.normal(0, 5e-4),
                    share * RATE * t + rng.normal(0, math.radians(0.1)))

        assert feed(watch, 300, reading, turning) is None
        assert not watch.doubtful


def test_a_bed_at_rest_is_never_a_frozen_tracker():
    watch = TrackerFollowWatch()
    assert feed(watch, 200, lambda t: (0.01, 0.02, 0.3), lambda t: np.ones(4)) is None
    assert not watch.doubtful and not watch.repeating


def test_a_noisy_reading_that_stands_still_while_the_joints_turn_the_body_stops_the_bed():
    rng = np.random.default_rng(2)
    watch = TrackerFollowWatch()
    frozen_at = 1.0

    def reading(t):
        phi = RATE * min(t, frozen_at)
        return (rng.normal(0, 5e-4), rng.normal(0, 5e-4), phi + rng.normal(0, math.radians(0.1)))

    k, reason = feed(watch, 200, reading, turning)
    t_stop = k * DT
    assert frozen_at + (MIN_RECORDS + HOLD_RECORDS - 2) * DT < t_stop < frozen_at + 0.6
    assert reason.startswith("tracker not following the body: in 0.")
    assert "the tracker read 0.0 deg" in reason or "the tracker read 0.1 deg" in reason
    assert "fallen off the chest" in reason


def test_a_reading_that_repeats_itself_is_doubtful_at_once_and_then_stops_the_bed():
    watch = TrackerFollowWatch()
    frozen_at = 1.0
    reading = lambda t: (0.0, 0.0, RATE * min(t, frozen_at))   # noqa: E731
    assert feed(watch, 51, reading, turning) is None            # up to the freeze
    doubts = []
    for k in range(1, 40):
        t = frozen_at + k * DT
        reason = watch.update(TrackerSample(t, *reading(t)), turning(t), J)
        doubts.append(watch.doubtful)
        if reason:
            break
    # repeated from the freeze on; the joints need 0.3 deg of motion (about 3 records) too
    assert not any(doubts[:REPEAT_RECORDS - 1]) and all(doubts[REPEAT_RECORDS + 1:])
    assert reason is not None and reason.startswith("tracker repeating itself: the very same reading")
    assert k <= REPEAT_RECORDS + 2 + HOLD_RECORDS


def test_a_record_seen_twice_or_not_finite_changes_nothing():
    watch = TrackerFollowWatch()
    rec = TrackerSample(0.0, 0.0, 0.0, 0.0)
    watch.update(rec, np.zeros(4), J)
    watch.update(rec, np.ones(4), J)
    assert len(watch._records) == 1
    assert watch.update(TrackerSample(0.02, math.nan, 0.0, 0.0), np.zeros(4), J) is None
    assert len(watch._records) == 1
    # nor does a Jacobian that is not finite
    assert watch.update(TrackerSample(0.04, 0.0, 0.0, 0.0), np.zeros(4),
                        np.full((4, 4), math.nan)) is None
    assert len(watch._records) == 1


def test_a_slower_tracker_is_watched_too():
    """A 20 Hz tracker has six or seven records in the window (found in session 21: with
    ten required, the watch gave no verdict at 20 Hz, and the observer took the frozen
    reading for slip): frozen, it is told within 0.6 s; followed, never."""
    dt = 0.05
    rng = np.random.default_rng(3)
    for frozen_at, expect in ((1.0, True), (None, False)):
        watch = TrackerFollowWatch()
        reason = None
        for k in range(100):
            t = k * dt
            phi = RATE * (t if frozen_at is None else min(t, frozen_at))
            reason = watch.update(TrackerSample(t, rng.normal(0, 5e-4), rng.normal(0, 5e-4),
                                                phi + rng.normal(0, math.radians(0.1))),
                                  turning(t), J)
            if reason:
                break
        assert (reason is not None) is expect
        if expect:
            assert t < frozen_at + 0.6 and reason.startswith("tracker not following the body")

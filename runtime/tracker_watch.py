"""A tracker that no longer follows the body: its reading stands still while the joints
move the body.

A sensor fallen off the chest keeps sending, with fresh times and its own noise, the pose
of wherever it lies. The freshness check (:class:`runtime.supervisor.Supervisor`) cannot
see it: the records keep coming. The pose check sees it only once the plan has moved on by
15 mm or 6 degrees, and the slip observer (:mod:`runtime.slip_observer`) reads the sheet
moving under a body that seems to stand still as slip. Measured on the virtual bed (the
demo's scenario, the default turn, ``[tracker] freeze_at_s`` 1 to 4 s; session 21): a
"slip" was detected 0.6-0.8 s after the freeze in 5 of 6 runs, and the rest of the turn
re-planned from the pose the tracker invented in 4 of them, before the pose check stopped
the bed.

So, over the tracker records of the last :data:`WINDOW_S` (each with the joints measured at
its own time, :class:`runtime.joint_history.JointHistory`), the reading's motion — the
least-squares slope of ``(x, y, phi)`` times the window, so that its noise averages out — is
compared with the motion the joints made, by the model's Jacobian ``dp = (dq/dp)^-1 dq``
(the tick function's, :mod:`runtime.tick_model`), both in one measure, ``|(dx, dy)| /``
:data:`POSITION_SCALE_M` ``+ |dphi| /`` :data:`ANGLE_SCALE_RAD` combined as a Euclidean
norm. Where the joints moved the body by at least :data:`MIN_MOTION` of it and the reading
by less than :data:`STILL_FRACTION` of that and less than :data:`STILL_MAX`, for
:data:`HOLD_RECORDS` records in a row, the tracker no longer follows the body.

Measured, over 0.3 s windows, the default turn at 1.7 deg and 1.7 mm per window: a frozen
reading moved 0.13-1.0 mm and 0.00-0.21 deg (about 0.1 of the measure); a slipping patient's
moved on (at 20 and 35 % of the planned friction, kinetic friction equal to static: where
the body's turning slowed to 0.2-0.4 deg the sheet carried it 12-25 mm sideways, at least
1.8 of the measure). A slip in which the body stands quite still while the joints move
would be taken for a tracker that does not follow it: a plain controlled stop, no re-plan,
the safe side.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .interface import TrackerSample

WINDOW_S = 0.3
"""The records compared [s] (15 of the 50 Hz tracker)."""
MIN_RECORDS = 5
"""Fewest records in the window for a verdict [-] (a 20 Hz tracker has 6 or 7 in it)."""
MIN_SPAN_S = 0.2
"""Shortest time the window's records must span for a verdict [s]."""
POSITION_SCALE_M = 0.005
"""5 mm of the body's motion count as much as :data:`ANGLE_SCALE_RAD` of its turning."""
ANGLE_SCALE_RAD = math.radians(1.0)
"""1 deg of the body's turning counts as :data:`POSITION_SCALE_M` [rad]."""
MIN_MOTION = 1.0
"""The joints must have moved the body by this much of the measure (1 deg or 5 mm) in the
window for a verdict [-]: ten times the reading's noise in it (the demo tracker's 0.5 mm
and 0.1 deg: about 0.1 over 15 records)."""
STILL_FRACTION = 0.2
"""The reading moved less than this fraction of what the joints made the body move [-]."""
HOLD_RECORDS = 5
"""Records in a row the verdict must hold [-] (0.1 s of the 50 Hz tracker)."""
REPEAT_RECORDS = 3
"""Bit-identical readings in a row that make the reading doubtful [-] (with
:data:`REPEAT_MOTION`)."""
REPEAT_MOTION = 0.3
"""... while the joints moved the body this much in the measure [-] (0.3 deg or 1.5 mm)."""
STILL_MAX = 0.35
"""... and less than this in the measure at all [-] (0.35 deg, or 1.75 mm): still within the
reading's noise. Measured on the virtual bed: a frozen reading moved at most 0.1 of what the
joints made the body move; one that tracks, as little as 0.39 of it while the demo's push
held the body back (size 90-110 %, mass 80-120 %), and a slipping patient's, under that
push, 0.21 of it (kinetic friction equal to static at half the planned friction, the 110 %
patient) but then 0.53 in the measure, the sheet carrying the body sideways."""


def motion_measure(dp: np.ndarray) -> float:
    """``sqrt((|(dx, dy)| / POSITION_SCALE_M)^2 + (dphi / ANGLE_SCALE_RAD)^2)`` of a pose
    change ``dp = (dx, dy, dphi, ...)`` [m, m, rad] [-]."""
    return float(math.hypot(math.hypot(dp[0], dp[1]) / POSITION_SCALE_M,
                            dp[2] / ANGLE_SCALE_RAD))


def least_squares_slope(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The least-squares slope of each column of ``y`` (n x k) over the times ``t`` (n)
    [units of y per s]: ``sum (t - mean t)(y - mean y) / sum (t - mean t)^2``; zero when
    the times do not spread."""
    dt = t - t.mean()
    den = float(dt @ dt)
    if not den > 0.0:
        return np.zeros(y.shape[1])
    return (dt @ (y - y.mean(axis=0))) / den


class TrackerFollowWatch:
    """Whether the tracker's reading still follows the body (the module docstring).
    :meth:`update` once per tick."""

    def __init__(self):
        self._records: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._t_last: float | None = None
        self.still = 0
        """Records in a row at which the reading stood still while the body moved [-]."""
        self._repeat_reading: np.ndarray | None = None
        self._repeat_q: np.ndarray | None = None
        self._repeats = 0
        self._repeat_motion = 0.0
        self.last: tuple[float, float] | None = None
        """The last verdict's ``(moved by the joints, moved in the reading)`` in the
        measure [-] (None: no verdict yet)."""

    @property
    def repeating(self) -> bool:
        """Whether the last :data:`REPEAT_RECORDS` readings were bit-identical while the
        joints moved the body by at least :data:`REPEAT_MOTION` in the measure meanwhile (a
        real reading moves with the body by at least its resolution and its noise)."""
        return self._repeat_motion >= REPEAT_MOTION and self._repeats >= REPEAT_RECORDS

    @property
    def doubtful(self) -> bool:
        """Whether at the last record the reading stood still while the joints moved the
        body (by at least :data:`MIN_MOTION`; less than :data:`STILL_FRACTION` of that and
        :data:`STILL_MAX`): the executor does not take the slip observer's alarm for slip
        then. Found in session 21: with a noise-free tracker frozen 2 s into the default
        turn the observer alarmed 0.22 s after the freeze, at the record from which the
        reading stood still so, 0.08 s before this watch stopped the bed."""
        if self.repeating:
            return True
        if self.last is None:
            return False
        joints, seen = self.last
        return joints >= MIN_MOTION and seen < min(STILL_FRACTION * joints, STILL_MAX)

    def _track_repeats(self, reading: np.ndarray, q: np.ndarray, dq_dp: np.ndarray) -> None:
        if self._repeat_q is None or not np.array_equal(reading, self._repeat_reading):
            self._repeat_reading, self._repeat_q = reading, q.copy()
            self._repeats, self._repeat_motion = 1, 0.0
            return
        self._repeats += 1
        try:
            self._repeat_motion = motion_measure(np.linalg.solve(dq_dp, q - self._repeat_q))
        except np.linalg.LinAlgError:
            self._repeat_motion = 0.0

    def update(self, record: TrackerSample, q: np.ndarray, dq_dp: np.ndarray) -> str | None:
        """The reason to stop, or None, after the tracker's ``record``, the joints ``q``
        [rad] at its time and the tick's Jacobian ``dq/dp`` (4 x 4) at the measured state.
        A record seen before (the same time) changes nothing."""
        if record.t == self._t_last:
            return None
        self._t_last = record.t
        reading = np.array([record.x, record.y, record.phi], float)
        q = np.asarray(q, float)
        if not (np.all(np.isfinite(reading)) and np.all(np.isfinite(q))):
            return None
        dq_dp = np.asarray(dq_dp, float)
        self._track_repeats(reading, q, dq_dp)
        recs = self._records
        recs.append((record.t, reading, q.copy()))
        while recs and record.t - recs[0][0] > WINDOW_S + 1e-9:
            recs.popleft()
        if len(recs) < MIN_RECORDS:
            self.still, self.last = 0, None
            return None
        try:
            by_joints = np.linalg.solve(dq_dp, recs[-1][2] - recs[0][2])
        except np.linalg.LinAlgError:
            return None
        ts = np.array([r[0] for r in recs])
        span = ts[-1] - ts[0]
        if span < MIN_SPAN_S - 1e-9:
            self.still, self.last = 0, None
            return None
        slope = least_squares_slope(ts, np.array([r[1] for r in recs]))
        joints, seen = motion_measure(by_joints), motion_measure(slope * span)
        self.last = (joints, seen)
        if self.doubtful:
            self.still += 1
        else:
            self.still = 0
        if self.still < HOLD_RECORDS:
            return None
        if self.repeating:
            return (f"tracker repeating itself: the very same reading in {self._repeats} "
                    f"records while the joints moved the body by the model (fallen off the "
                    f"chest, or its driver stuck?)")
        return (f"tracker not following the body: in {span:.2f} s the joints turned it "
                f"{math.degrees(abs(by_joints[2])):.1f} deg and moved it "
                f"{1e3 * math.hypot(by_joints[0], by_joints[1]):.0f} mm by the model, the "
                f"tracker read {math.degrees(abs(slope[2] * span)):.1f} deg and "
                f"{1e3 * math.hypot(slope[0], slope[1]) * span:.0f} mm (fallen off the "
                "chest?)")

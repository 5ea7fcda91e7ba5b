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
(the tick function's, :mod:`runtime.tick_model`; the executor inverts it once a tick), both
in one measure, :func:`motion_measure`: ``|(dx, dy)| /`` :data:`POSITION_SCALE_M` and
``|dphi| /`` :data:`ANGLE_SCALE_RAD` combined as a Euclidean norm. Where the joints moved
the body by at least :data:`MIN_MOTION` of it and the reading by less than
:data:`STILL_FRACTION` of that and less than :data:`STILL_MAX`, for :data:`HOLD_RECORDS`
records in a row, the tracker no longer follows the body.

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


class WindowSlope:
    """The least-squares slope of ``(x, y, phi)`` over a sliding window of records [per s],
    ``(sum d y - sum d sum y / n) / (sum d^2 - (sum d)^2 / n)`` with ``d`` the time from an
    anchor, from running sums (a record added and one dropped cost a few operations: the 15
    records of a window summed afresh each time took 20 us, a NumPy fit more). The sums are
    recomputed, from a new anchor, every :data:`REANCHOR_S`, so that rounding does not
    accumulate."""

    REANCHOR_S = 5.0

    def __init__(self):
        self._anchor = 0.0
        self._n = 0
        self._s = [0.0] * 8          # sum d, sum d^2, sum y (3), sum d y (3)

    def _add(self, t: float, row: tuple[float, float, float], sign: float) -> None:
        d = t - self._anchor
        s = self._s
        s[0] += sign * d
        s[1] += sign * d * d
        for j in range(3):
            s[2 + j] += sign * row[j]
            s[5 + j] += sign * d * row[j]
        self._n += 1 if sign > 0 else -1

    def refresh(self, records) -> None:
        """Sums afresh over ``records`` (``(t, row, ...)``), anchored at the first."""
        self._anchor = records[0][0] if records else 0.0
        self._n, self._s = 0, [0.0] * 8
        for r in records:
            self._add(r[0], r[1], 1.0)

    def add(self, t: float, row: tuple[float, float, float]) -> None:
        self._add(t, row, 1.0)

    def drop(self, t: float, row: tuple[float, float, float]) -> None:
        self._add(t, row, -1.0)

    def needs_refresh(self, t: float) -> bool:
        return t - self._anchor > self.REANCHOR_S

    def slope(self) -> tuple[float, float, float]:
        """The slope of each of the three columns; zeros when the times do not spread."""
        n, s = self._n, self._s
        if n < 2:
            return (0.0, 0.0, 0.0)
        den = s[1] - s[0] * s[0] / n
        if not den > 0.0:
            return (0.0, 0.0, 0.0)
        return ((s[5] - s[0] * s[2] / n) / den, (s[6] - s[0] * s[3] / n) / den,
                (s[7] - s[0] * s[4] / n) / den)


class TrackerFollowWatch:
    """Whether the tracker's reading still follows the body (the module docstring).
    :meth:`update` once per tick."""

    def __init__(self):
        self._records: deque[tuple[float, tuple[float, float, float], np.ndarray]] = deque()
        self._slope = WindowSlope()
        self._t_last: float | None = None
        self.still = 0
        """Records in a row at which the reading stood still while the body moved [-]."""
        self._repeat_reading: tuple[float, float, float] | None = None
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

    def _track_repeats(self, reading: tuple[float, float, float], q: np.ndarray,
                       dp_dq: np.ndarray) -> None:
        if self._repeat_q is None or reading != self._repeat_reading:
            self._repeat_reading, self._repeat_q = reading, q
            self._repeats, self._repeat_motion = 1, 0.0
            return
        self._repeats += 1
        self._repeat_motion = motion_measure((dp_dq @ (q - self._repeat_q)).tolist())

    def update(self, record: TrackerSample, q: np.ndarray, dp_dq: np.ndarray) -> str | None:
        """The reason to stop, or None, after the tracker's ``record``, the joints ``q``
        [rad] at its time and the inverse ``dp/dq = (dq/dp)^-1`` (4 x 4) of the tick's
        Jacobian at the measured state. A record seen before (the same time), or one
        that is not finite, changes nothing."""
        t = record.t
        if t == self._t_last:
            return None
        self._t_last = t
        reading = (float(record.x), float(record.y), float(record.phi))
        q = np.array(q, float)           # a copy: kept in the window
        dp_dq = np.asarray(dp_dq, float)
        if not (all(map(math.isfinite, reading)) and np.isfinite(q).all()
                and np.isfinite(dp_dq).all()):
            return None
        self._track_repeats(reading, q, dp_dq)
        recs, fit = self._records, self._slope
        recs.append((t, reading, q))
        fit.add(t, reading)
        while recs and t - recs[0][0] > WINDOW_S + 1e-9:
            old = recs.popleft()
            fit.drop(old[0], old[1])
        if fit.needs_refresh(t):
            fit.refresh(recs)
        span = t - recs[0][0]
        if len(recs) < MIN_RECORDS or span < MIN_SPAN_S - 1e-9:
            self.still, self.last = 0, None
            return None
        by_joints = (dp_dq @ (q - recs[0][2])).tolist()
        slope = fit.slope()
        seen_dp = (slope[0] * span, slope[1] * span, slope[2] * span)
        joints, seen = motion_measure(by_joints), motion_measure(seen_dp)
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
                f"tracker read {math.degrees(abs(seen_dp[2])):.1f} deg and "
                f"{1e3 * math.hypot(seen_dp[0], seen_dp[1]):.0f} mm (fallen off the "
                "chest?)")

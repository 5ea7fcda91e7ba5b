"""The encoders' recent readings: the joints at a tracker record's own time, and the joints'
measured velocity.

A tracker record is measured at its time ``t`` and arrives later (the magnetic tracker's
latency, 20 ms on the virtual bed, and its period, 20 ms at 50 Hz), while each encoder
reading is the joints of the present tick. Quantities that combine the two, as the slip
observer's sheet state ``l(p, beta1, q)`` (:mod:`runtime.slip_observer`), are only
consistent for the joints at the record's time: paired with the present joints, a pose
20 ms old reads as a change of the sheet while the joints move (along the planned 30-degree
turn, up to 0.33 mm: ``tests/runtime/test_slip_observer.py``). On the virtual bed's runs
without slip that is a small part of what the slip observer's slide test sees (its largest
rise 1.80 mm unpaired, 1.77 mm paired, on the benchmark's 200 runs).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

HISTORY_LENGTH = 16
"""Readings kept at least (160 ms at the 100 Hz control rate: beyond the 0.1 s a tracker
record may be old by the supervisor's default; the executor keeps more where its
``tracker_timeout_s`` is longer)."""


def history_length(tracker_timeout_s: float, dt: float) -> int:
    """Readings to keep so that a record as old as the supervisor lets one be
    (``tracker_timeout_s`` [s]) still finds the joints of its time at a control period of
    ``dt`` [s]: at least :data:`HISTORY_LENGTH`."""
    if not (math.isfinite(tracker_timeout_s) and math.isfinite(dt) and dt > 0):
        return HISTORY_LENGTH
    return max(HISTORY_LENGTH, int(math.ceil(tracker_timeout_s / dt)) + 2)


class JointHistory:
    """The last :data:`HISTORY_LENGTH` encoder readings ``(t [s], q [rad])``, in time order."""

    def __init__(self, length: int = HISTORY_LENGTH):
        self._t: deque[float] = deque(maxlen=length)
        self._q: deque[np.ndarray] = deque(maxlen=length)

    def add(self, t: float, q) -> None:
        """A reading at ``t`` [s]; one not later than the newest is ignored (a repeated
        reply), and so is one at a time that is not a number."""
        if not math.isfinite(t) or (self._t and t <= self._t[-1]):
            return
        self._t.append(float(t))
        self._q.append(np.array(q, float))

    def __len__(self) -> int:
        return len(self._t)

    def at(self, t: float) -> np.ndarray | None:
        """The joints at ``t`` [s]: linear between the two readings around it; the oldest
        reading before the history, the newest after it (and for a time that is not a
        number); None when empty."""
        if not self._t:
            return None
        ts = self._t
        if not math.isfinite(t) or t >= ts[-1]:
            return self._q[-1].copy()
        if t <= ts[0]:
            return self._q[0].copy()
        i = len(ts) - 1
        while ts[i - 1] > t:
            i -= 1
        t0, t1 = ts[i - 1], ts[i]
        w = (t - t0) / (t1 - t0)
        return (1.0 - w) * self._q[i - 1] + w * self._q[i]

    def velocity(self, readings: int) -> np.ndarray | None:
        """The joints' velocity [rad/s]: the difference of the newest reading and the one
        ``readings`` before it (the oldest kept, when fewer), over their times; None with
        fewer than two readings."""
        if len(self._t) < 2:
            return None
        k = max(0, len(self._t) - 1 - readings)
        dt = self._t[-1] - self._t[k]
        return (self._q[-1] - self._q[k]) / max(dt, 1e-9)

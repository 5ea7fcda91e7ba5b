"""The 6-axis pulsed-DC magnetic tracker on the upper chest (thesis 3.1.2 A), simulated:
its own rate, a latency, Gaussian noise on position and inclination, and optionally a
lossy serial line or a freeze (a sensor fallen off the chest, sending the pose of that
instant with fresh times: :attr:`SimTracker.freeze_at`).

A lossy line (:meth:`SimTracker.set_line_loss`) loses every ``drop_every``-th byte of the
stream of :data:`RECORD_BYTES`-byte POSITION/ANGLES records, as the tracker emulator's
``drop_every`` does (:class:`~runtime.emulators.tracker_emulator.TrackerEmulator`); a
record that lost a byte is lost whole (the driver resynchronises on the next record's
phasing byte), the others arrive intact and on time. With ``drop_every = 37`` that is
``12 / 37``, a third of the records, in a fixed pattern.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..interface import TrackerSample

RECORD_BYTES = 12
"""Bytes of one POSITION/ANGLES record on the line (:mod:`runtime.drivers.bird_codec`)."""


class SimTracker:
    """Samples the true sensor pose at ``rate_hz``; a record measured at ``t`` becomes
    readable at ``t + latency_s``; noise ``noise_pos_m`` [m] and ``noise_phi`` [rad] (1 sigma).
    :attr:`latest` is the newest record delivered (it stays readable, with its own time
    ``t``, until a newer one arrives); :attr:`records_lost` counts the records a lossy line
    lost."""

    def __init__(self, rate_hz: float, latency_s: float, noise_pos_m: float, noise_phi: float,
                 mount: tuple[float, float], rng: np.random.Generator,
                 freeze_at_s: float | None = None):
        self.period = 1.0 / rate_hz
        self.latency = latency_s
        self.noise_pos = noise_pos_m
        self.noise_phi = noise_phi
        self.mount = mount
        self.rng = rng
        self.next_t = 0.0
        self.pending: deque[tuple[float, TrackerSample]] = deque()
        self.latest: TrackerSample | None = None
        self.alive = True
        self.drop_every = 0
        self._bytes_sent = 0
        self.records_lost = 0
        self.freeze_at = freeze_at_s
        """From this time on [s] the records carry the sensor pose of that instant (a
        sensor fallen off the chest: it lies, with fresh times and its noise); None: never."""
        self.frozen_pose: tuple[float, float, float] | None = None

    def set_line_loss(self, drop_every: int, phase: int = 0) -> None:
        """Lose every ``drop_every``-th byte of the line (0: a clean line); ``phase`` bytes
        are counted as already sent (where in the pattern the stream starts)."""
        if isinstance(drop_every, bool) or not isinstance(drop_every, int) or drop_every < 0:
            raise ValueError(f"drop_every must be a whole number >= 0, not {drop_every!r}")
        if isinstance(phase, bool) or not isinstance(phase, int) or phase < 0:
            raise ValueError(f"phase must be a whole number >= 0, not {phase!r}")
        self.drop_every = drop_every
        self._bytes_sent = phase

    def _line_loses_next_record(self) -> bool:
        """Send one record's bytes down the line: True if one of them is dropped."""
        first = self._bytes_sent + 1
        self._bytes_sent += RECORD_BYTES
        if not self.drop_every:
            return False
        n = self.drop_every
        return (self._bytes_sent // n) > ((first - 1) // n)

    def sensor_pose(self, p) -> tuple[float, float, float]:
        """World position of the sensor and the body inclination for true pose ``p``."""
        c, s = np.cos(p[2]), np.sin(p[2])
        mx, my = self.mount
        return p[0] + c * mx - s * my, p[1] + s * mx + c * my, p[2]

    def update(self, t: float, p_true) -> None:
        """Measure if a sample is due at ``t`` and deliver what has arrived by ``t``."""
        while self.alive and t + 1e-12 >= self.next_t:
            x, y, phi = self.sensor_pose(p_true)
            if self.freeze_at is not None and self.next_t + 1e-12 >= self.freeze_at:
                if self.frozen_pose is None:
                    self.frozen_pose = (x, y, phi)
                x, y, phi = self.frozen_pose
            n = self.rng.normal(size=3)
            rec = TrackerSample(self.next_t, x + self.noise_pos * n[0], y + self.noise_pos * n[1],
                                phi + self.noise_phi * n[2])
            if self._line_loses_next_record():
                self.records_lost += 1
            else:
                self.pending.append((self.next_t + self.latency, rec))
            self.next_t += self.period
        while self.pending and self.pending[0][0] <= t + 1e-12:
            self.latest = self.pending.popleft()[1]

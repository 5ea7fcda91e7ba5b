"""The stop that answers a detected slip: the joints first turn towards more no-slip margin,
then come to rest.

When the slip observer (:mod:`runtime.slip_observer`) reports slip, the sheet is sliding over
the skin at the friction's limit: the tension ratio ``|ln(T1/T2)|`` equals what the (kinetic)
friction holds over the wrap ``pi - alpha`` (2.44 at equality). Any joint motion that would
raise the ratio the pose needs slides the sheet further, and so does a push that goes on
growing. A plain controlled stop (:class:`runtime.supervisor.ControlledStop`) only brings each
joint's speed to zero along its present direction: the rollers, wound fast mid-turn, keep
worsening the margin for the whole of their stop (measured on the virtual bed, the demo's
scenario at 50 % of the planned friction: 23 mm more slip during the stop after a 25 mm
onset, until the push's peak).

This stop instead drives the joints' velocity, as fast as the joint box allows (jerk-limited,
ruckig's velocity interface, each joint on its own), to the steepest descent of the violated
no-slip row ``g`` (:func:`planner.constraints.stage_constraints`: ``s ln(T1/T2) - mu_eff
(pi - alpha)``) in joint space, measured in the box's speeds::

    v_relief = -f * V^2 (dg/dq)^T / max_i(|V_i^2 dg/dq_i| / V_i),    dg/dq = (dg/dp) (dq/dp)^-1

with ``V = diag(vmax)`` and ``f`` = :data:`RELIEF_SPEED_FRACTION` (the fastest joint at that
fraction of its speed limit): "more wrap, less tilt", the physical answer, with the rollers,
which accelerate nine times faster than the arms, doing most of it. Once every joint has
reached that velocity the stop decelerates them to rest as the plain stop does, and holds;
the executor ends the turn sooner, with the plain stop from the command reached, where the
measured tension ratio changes sign (:meth:`SlipStop.after_measuring`: a relief beyond equal
tensions would only load the other side). Measured on the virtual bed, demo scenario, seed
0, without re-plan: 42.4 mm of slip against 49.5 mm with the plain stop at 50 % of the
planned friction, 22.6 against 28.7 mm at 35 % (the onset's jump within one plant step, 22
and 15.5 mm, is the same: no stop can undo it); the held pose keeps more margin (0.118
against 0.063, 0.044 against 0.007). The slip then ends where the push stops growing.
``dg/dp`` and ``dq/dp`` are the tick function's (:mod:`runtime.tick_model`), at the measured
state of the detecting tick: no physics is written here.

An arm whose relief would leave its range (sampled every :data:`RANGE_CHECK_STEP_S`) is given
no relief component (it only decelerates); where no relief direction exists (a zero or
non-finite gradient), or ruckig finds no trajectory, the stop is the plain one.
"""

from __future__ import annotations

import numpy as np
from ruckig import Trajectory

from planner.constraints import JointBox
from planner.params import Limits

from .supervisor import ControlledStop, velocity_trajectory

RELIEF_SPEED_FRACTION = 0.5
"""The relief velocity's fastest joint at this fraction of its speed limit [-] (measured on
the demo's scenario at 50 % of the planned friction, seed 3: 41.8 mm of slip at 0.5, 41.6 mm
at 1.0, 45.2 mm at 0.2, 48.6 mm with the plain stop)."""
RANGE_CHECK_STEP_S = 0.01
"""Sampling step of the check that the arms stay in their range [s]."""


def relief_velocity(dg_dq: np.ndarray, box: JointBox,
                    fraction: float = RELIEF_SPEED_FRACTION) -> np.ndarray | None:
    """The joint velocity [rad/s] of steepest descent of a row with gradient ``dg_dq``
    [1/rad] in the metric of the box's speeds, its fastest joint (relative to its limit) at
    ``fraction`` of its limit (the module docstring); None when the gradient is zero or not
    finite."""
    grad = np.asarray(dg_dq, float).ravel()
    if grad.shape != (4,) or not np.all(np.isfinite(grad)):
        return None
    d = -(box.vmax ** 2) * grad
    scale = float(np.max(np.abs(d) / box.vmax))
    if not scale > 0.0:
        return None
    return fraction * d / scale


class SlipStop:
    """The stop of a detected slip (the module docstring), with the interface of
    :class:`runtime.supervisor.ControlledStop`: :meth:`at` ``(q, qdot)`` at ``tau`` seconds
    into it, :attr:`duration`, then the hold. ``relief`` is the relief velocity used [rad/s]
    (None: this is the plain stop), ``q``/``v`` the measured joints [rad] and velocity
    [rad/s] it starts from, ``dg_dq`` the violated no-slip row's gradient [1/rad]."""

    def __init__(self, limits: Limits, q: np.ndarray, v: np.ndarray, dg_dq: np.ndarray,
                 reason: str, fraction: float = RELIEF_SPEED_FRACTION, side: float = 1.0):
        self.limits = limits
        self.box = box = JointBox(limits)
        self.reason = reason
        self.side = side
        """The sign of ``ln(T1/T2)`` the sheet slides with (the executor ends the relief
        where the measured ratio changes sign)."""
        self.q_hold = np.asarray(q, float).copy()
        self.relief: np.ndarray | None = relief_velocity(dg_dq, box, fraction)
        self._turn: Trajectory | None = None
        self._stop: Trajectory | None = None
        v0 = np.clip(np.asarray(v, float), -box.vmax, box.vmax)
        while self.relief is not None:
            self._turn = velocity_trajectory(box, q, v0, np.zeros(4), self.relief)
            if self._turn is None:
                self.relief = None
                break
            pos, vel, _ = self._turn.at_time(self._turn.duration)
            self._stop = velocity_trajectory(box, pos, vel, np.zeros(4), np.zeros(4))
            if self._stop is None:
                self.relief, self._turn = None, None
                break
            out = self._arms_out_of_range()
            if not out:
                break
            self.relief = self.relief.copy()
            self.relief[out] = 0.0       # that arm only decelerates
            if not np.any(self.relief):
                self.relief = None
        if self.relief is None:
            self._turn = None
            self._stop = velocity_trajectory(box, q, v0, np.zeros(4), np.zeros(4))
        self.ok = self._stop is not None

    def _arms_out_of_range(self) -> list[int]:
        """The arms (0, 1) whose position leaves ``[theta_min, theta_max]`` along the stop
        while the relief would move them further out."""
        box = self.box
        out = []
        ts = np.arange(0.0, self.duration + RANGE_CHECK_STEP_S, RANGE_CHECK_STEP_S)
        qs = np.array([self.at(t)[0] for t in ts])
        for j in (0, 1):
            if self.relief is None or self.relief[j] == 0.0:
                continue
            leaves = (qs[:, j] > box.theta_max) if self.relief[j] > 0 else (qs[:, j] < box.theta_min)
            if np.any(leaves):
                out.append(j)
        return out

    def after_measuring(self, tau: float, log_ratio: float) -> SlipStop | ControlledStop:
        """The stop to go on with after the measured ``ln(T1/T2)`` [-], ``tau`` seconds into
        this one (the time of the last command): this one, or, once the ratio has changed
        sign during the turn towards the relief, the plain controlled stop from the command
        at ``tau`` (its position, velocity and acceleration: no jump). Equal tensions are
        the most margin there is; a relief beyond would only load the other side (the
        model's ratio, which a push the model does not know makes smaller than the true
        one, changes sign first)."""
        if self.turning(tau) and log_ratio * self.side <= 0.0:
            return self.plain_from(tau)
        return self

    def plain_from(self, tau: float) -> ControlledStop:
        """The plain controlled stop from the command ``tau`` seconds into this one (its
        position, velocity and acceleration: no jump), for the same reason."""
        q, v, a = self.state(tau)
        return ControlledStop(self.limits, q, v, a, self.reason)

    def turning(self, tau: float) -> bool:
        """Whether ``tau`` seconds into the stop the joints still turn towards the relief
        velocity (before the deceleration to rest)."""
        return self._turn is not None and 0.0 <= tau < self._turn.duration

    def state(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, qdot, qddot)`` [rad, rad/s, rad/s^2] of the command ``tau`` seconds into
        the stop (where a plain stop takes over); at rest after :attr:`duration`, the
        start's joints if no trajectory was found."""
        if self._stop is None:
            return self.q_hold.copy(), np.zeros(4), np.zeros(4)
        tau = max(float(tau), 0.0)
        t_turn = self._turn.duration if self._turn is not None else 0.0
        traj, at = ((self._turn, tau) if self._turn is not None and tau < t_turn else
                    (self._stop, min(tau - t_turn, self._stop.duration)))
        pos, vel, acc = traj.at_time(at)
        return np.asarray(pos), np.asarray(vel), np.asarray(acc)

    @property
    def duration(self) -> float:
        """How long the joints move [s]; 0 when no trajectory was found (the hold)."""
        if self._stop is None:
            return 0.0
        return (self._turn.duration if self._turn is not None else 0.0) + self._stop.duration

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """The command ``(q, qdot)`` [rad, rad/s] at ``tau`` seconds into the stop (the hold
        at the rest position after :attr:`duration`; the start's joints if no trajectory)."""
        q, v, _ = self.state(tau)
        return q, (v if max(float(tau), 0.0) < self.duration else np.zeros(4))

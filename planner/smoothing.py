"""Jerk-limited, time-synchronised joint profiles through the NLP's knots (ruckig).

The PyPI build of ruckig (community version) has no offline intermediate waypoints, so the
profile is a chain of one-segment calculations: segment k starts from the exact end state
of segment k-1 and ends at knot k+1's state ``(q, qdot, qddot)``, with
``Synchronization.Time`` and a minimum duration equal to the NLP's interval. The knot
states come from the NLP's smooth p-trajectory through the model's chain rule
(:func:`planner.model.trajectory.joint_motion`, :func:`~planner.model.trajectory.joint_acceleration`),
so they are dynamically consistent and the chain hardly stretches the plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from .constraints import JointBox
from .errors import CradleError
from .params import Limits

CONTROL_RATE_HZ = 100.0
"""Default sampling rate of a plan: the executor's control rate [Hz]."""
MAX_SAMPLE_RATE_HZ = 1000.0
"""The highest sampling rate a plan may ask for [Hz] (:meth:`planner.planning.Planner.plan`;
its replay check takes as many samples: at 1e6 Hz it ran for minutes). The lowest is
:data:`CONTROL_RATE_HZ`: the samples the bed executes are at most a control period apart
(:func:`planner.checker.task_violations`' ``sample_spacing``)."""
JERK_HEADROOM = 2.0
"""Smoothing jerk limit per joint: this many times the largest jerk between the NLP's
knots (never above the joint's jerk limit)."""
JERK_FLOOR_FRACTION = 0.02
"""... and never below this fraction of the joint's jerk limit."""
STRETCH_TOLERANCE = 0.01
"""A segment longer than its knot interval by more than this fraction is calculated again
with the joints' full jerk limits, and the shorter of the two kept: the jerk cap near the
knots' own jerk (:data:`JERK_HEADROOM`) can leave ruckig's time synchronisation no duration
near the interval's (ruckig's blocked intervals of a joint's feasible durations), while a
joint that rides its speed limit needs a segment a little longer than the interval (its
knot speed is clipped to :data:`TARGET_LIMIT_FRACTION` of the limit). Measured: the re-plan
of a 17-degree turn from the pose held after a slip at 35 % of the planned friction, 100
knots, roller 2 at its speed limit for a second: 14 segments stretched 67-fold, a 3.65 s
motion smoothed to 37.5 s and refused after three NLP solves (8.3 s) though 50 knots planned
it in one; with this, 3.648 s."""
TARGET_LIMIT_FRACTION = 0.999
"""Knot rates and accelerations are clipped to this fraction of the limits: ruckig
refuses a target state outside its limits."""


class SmoothingError(CradleError):
    """ruckig could not connect knot ``segment`` to the next: ``result`` is its code."""

    exit_code = 3

    def __init__(self, segment: int, result: str):
        self.segment = segment
        self.result = result
        super().__init__(f"ruckig failed on segment {segment}: {result}",
                         hint="relax the joint limits or re-plan with more knots")


@dataclass
class SmoothProfile:
    """The chained profile: segment start times ``t_knots`` [s] (len N+1), the ruckig
    trajectories, and the total ``duration`` [s]."""

    t_knots: np.ndarray
    segments: list
    duration: float
    mirrored: bool = False
    """The segments are the mirror image's (:func:`mirror_joints`): :meth:`sample` mirrors
    them back."""

    def sample(self, rate_hz: float = CONTROL_RATE_HZ, time_scale: float = 1.0):
        """``(t, q, qdot, qddot)`` at ``rate_hz``, the last sample exactly at the end.

        With ``time_scale`` ``s >= 1`` the profile is played ``s`` times slower: the
        samples are at ``t = k / rate_hz`` on ``[0, s T]`` and are the profile's state at
        ``t / s``, ``q(t / s)``, ``qdot(t / s) / s``, ``qddot(t / s) / s^2`` (its jerk is
        ``/ s^3``): the same path, every rate divided by ``s``, every acceleration by ``s^2``.
        """
        s = float(time_scale)
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"time_scale must be a finite number > 0, not {time_scale!r}")
        duration = s * self.duration
        n = int(np.floor(duration * rate_hz + 1e-9))
        t = np.arange(n + 1) / rate_hz
        if t[-1] < duration - 1e-9:
            t = np.append(t, duration)
        q, qd, qa = (np.zeros((t.size, 4)) for _ in range(3))
        k = 0
        for i, ti in enumerate(self.original_time(t, s)):
            while k < len(self.segments) - 1 and ti > self.t_knots[k + 1]:
                k += 1
            pos, vel, acc = self.segments[k].at_time(min(max(ti - self.t_knots[k], 0.0),
                                                         self.segments[k].duration))
            q[i], qd[i], qa[i] = pos, vel, acc
        if self.mirrored:
            q, qd, qa = mirror_joints(q), mirror_joints(qd, rates=True), \
                mirror_joints(qa, rates=True)
        return t, q, qd / s, qa / s ** 2

    def original_time(self, t: np.ndarray, time_scale: float = 1.0) -> np.ndarray:
        """The profile's own time ``t / s`` [s] of the samples at ``t`` of a profile played
        with ``time_scale`` ``s`` (:meth:`sample`), the last one exactly ``duration``."""
        tau = np.asarray(t, float) / float(time_scale)
        if tau.size and abs(tau[-1] - self.duration) < 1e-9:
            tau = tau.copy()
            tau[-1] = self.duration
        return np.minimum(tau, self.duration)


def reachable_acceleration(qd: np.ndarray, qa: np.ndarray, vmax: np.ndarray,
                           jmax: np.ndarray) -> np.ndarray:
    """The target accelerations ``qa`` [rad/s^2] limited so that the motion through each
    target state stays within the speed limit: with the jerk at most ``jmax`` [rad/s^3],
    an acceleration ``qa`` at a rate ``qd`` [rad/s] means the rate was (decelerating into
    the target) or will be (accelerating out of it) ``|qd| + qa^2 / (2 jmax)``, so ``|qa| <=
    sqrt(2 jmax (vmax - |qd|))`` [rad/s^2]. ruckig refuses a target state that breaks it
    (found by a hostile test: a 10-knot largest-turn search ended in an internal error,
    "DoF 1 will inevitably have reached a velocity 0.349245 from the target kinematic state
    that will exceed its maximum velocity limit 0.349066", a rate clipped to 0.999 of the
    limit with a deceleration of 0.041 rad/s^2 at a jerk limit of 1.58)."""
    qd, qa = np.asarray(qd, float), np.asarray(qa, float)
    cap = np.sqrt(2.0 * jmax * np.maximum(vmax - np.abs(qd), 0.0))
    return np.clip(qa, -cap, cap)


def knot_stretch(knot_t: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                 limits: Limits) -> float:
    """How many times slower ``s >= 1`` the knots must be played for ruckig to follow them:
    ``s = max(1, r_v, sqrt(r_a), cbrt(r_j)) (1 + eps)`` (``eps`` :data:`STRETCH_MARGIN`, only
    when above 1) with ``r_v = max |qdot| / vmax``, ``r_a = max |qddot| / amax`` at the knots and
    ``r_j = JERK_HEADROOM max |qddot_{k+1} - qddot_k| / (t_{k+1} - t_k) / jmax`` between them
    (the jerk ruckig is allowed, :func:`smooth`; the factors per limit:
    :func:`knot_stretch_factors`). The NLP bounds the joint rates at its knots
    and the joints' mean acceleration over each interval, not the joints' jerk nor their
    acceleration at a knot: with a joint jerk limit of 50 deg/s^3 or a gamma acceleration of
    20 deg/s^2 (1/40 and 1/18 of the defaults) ruckig could not keep to the knots' times,
    its profile left the plan (``deviation_from_plan``) in every attempt and the refusal took
    70-240 s of CPU (a hostile test). With the knots played ``s`` times slower (the
    quasi-static model keeps every pose-only row, :func:`planner.refine.time_scaled`) ruckig
    follows them. 1 for the default limits' plans, which are then unchanged."""
    return stretch_of(knot_stretch_factors(knot_t, qdot, qddot, limits))


def stretch_of(factors: dict[str, float]) -> float:
    """:func:`knot_stretch` from the factors of :func:`knot_stretch_factors`: the largest,
    with :data:`STRETCH_MARGIN`, or 1 if none is above 1."""
    s = max(1.0, *factors.values())
    return 1.0 if s <= 1.0 else s * (1.0 + STRETCH_MARGIN)


def knot_stretch_factors(knot_t: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                         limits: Limits) -> dict[str, float]:
    """The slow-down each joint limit asks of the knots (:func:`knot_stretch`), by the
    :class:`~planner.params.Limits` field: ``theta_rate``, ``gamma_rate`` (``r_v``),
    ``theta_acc``, ``gamma_acc`` (``sqrt(r_a)``) and ``joint_jerk`` (``cbrt(r_j)``) [-]."""
    box = JointBox.for_plans(limits)
    dt = np.diff(np.asarray(knot_t, float))[:, None]
    qa = np.asarray(qddot, float)
    r_v = np.max(np.abs(qdot) / box.vmax, axis=0)
    r_a = np.max(np.abs(qa) / box.amax, axis=0)
    r_j = JERK_HEADROOM * float(np.max(np.abs(np.diff(qa, axis=0)) / dt / box.jmax))
    return {"theta_rate": float(max(r_v[0], r_v[1])), "gamma_rate": float(max(r_v[2], r_v[3])),
            "theta_acc": math.sqrt(max(r_a[0], r_a[1])),
            "gamma_acc": math.sqrt(max(r_a[2], r_a[3])), "joint_jerk": math.pow(r_j, 1.0 / 3.0)}


STRETCH_MARGIN = 0.05
"""``eps`` of :func:`knot_stretch`: the stretched knots stay this fraction inside the
joints' limits [-]."""


def mirror_joints(q: np.ndarray, rates: bool = False) -> np.ndarray:
    """Joint states (n, 4) ``(theta1, theta2, gamma1, gamma2)`` under the mirror ``x -> -x``
    of a mirror-symmetric bed: ``(pi - theta2, pi - theta1, -gamma2, -gamma1)``; for
    rates and accelerations (``rates``) ``(-theta2', -theta1', -gamma2', -gamma1')``. Its
    own inverse."""
    q = np.asarray(q, float)
    off = 0.0 if rates else np.pi
    return np.column_stack([off - q[:, 1], off - q[:, 0], -q[:, 3], -q[:, 2]])


def smooth(knot_t: np.ndarray, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
           limits: Limits, mirrored: bool = False) -> SmoothProfile:
    """Chain ruckig segments through the knots ``q`` (N+1, 4) with rates ``qdot`` and
    accelerations ``qddot`` at times ``knot_t`` [s]. ``mirrored``: the knots are those of
    a right request on a mirror-symmetric bed; the chain is built through their mirror image
    (the left request's knots) and sampled mirrored back, so that a left and a right
    request give mirror-image profiles (ruckig's profile of a mirrored segment is another
    valid profile of the same duration, not always the mirror image: measured, the
    supine from 20 deg at FoS 2 smoothed to 4.9095 s on the left and 4.9009 s on the
    right, 13 of the envelope's 216 left/right pairs apart by up to 1.5 s)."""
    if mirrored:
        prof = smooth(knot_t, mirror_joints(q), mirror_joints(qdot, rates=True),
                      mirror_joints(qddot, rates=True), limits)
        return SmoothProfile(prof.t_knots, prof.segments, prof.duration, mirrored=True)
    box = JointBox.for_plans(limits)
    vmax, amax, jmax = box.vmax, box.amax, box.jmax
    jmax_full = jmax.copy()
    # The chain follows the NLP's profile only if ruckig cannot take a very different,
    # high-jerk route between knots: cap each joint's jerk near the knots' own jerk.
    knot_jerk = np.max(np.abs(np.diff(qddot, axis=0)) / np.diff(knot_t)[:, None], axis=0)
    jmax = np.minimum(jmax, np.maximum(JERK_HEADROOM * knot_jerk, JERK_FLOOR_FRACTION * jmax))
    otg = Ruckig(4)
    inp = InputParameter(4)
    inp.max_velocity = vmax
    inp.max_acceleration = amax
    inp.max_jerk = jmax
    inp.synchronization = Synchronization.Time
    qd = np.clip(qdot, -TARGET_LIMIT_FRACTION * vmax, TARGET_LIMIT_FRACTION * vmax)
    qa = np.clip(qddot, -TARGET_LIMIT_FRACTION * amax, TARGET_LIMIT_FRACTION * amax)
    qa = reachable_acceleration(qd, qa, TARGET_LIMIT_FRACTION * vmax, jmax)
    qd[0] = qd[-1] = 0.0
    qa[0] = qa[-1] = 0.0
    state = (q[0].copy(), qd[0].copy(), qa[0].copy())
    segments = []
    starts = [0.0]
    for k in range(len(q) - 1):
        inp.current_position, inp.current_velocity, inp.current_acceleration = state
        inp.target_position = q[k + 1]
        inp.target_velocity = qd[k + 1]
        inp.target_acceleration = qa[k + 1]
        inp.minimum_duration = float(knot_t[k + 1] - knot_t[k])
        traj = Trajectory(4)
        try:
            res = otg.calculate(inp, traj)
        except RuckigError as exc:        # an input it refuses outright: not a crash
            raise SmoothingError(k, str(exc).strip()) from None
        if res not in (Result.Working, Result.Finished):
            raise SmoothingError(k, str(res))
        if traj.duration > (1.0 + STRETCH_TOLERANCE) * inp.minimum_duration:
            inp.max_jerk = jmax_full          # the segment again, with the full jerk limits
            retry = Trajectory(4)
            if otg.calculate(inp, retry) in (Result.Working, Result.Finished) and \
                    retry.duration < traj.duration:
                traj = retry
            inp.max_jerk = jmax
        segments.append(traj)
        end = traj.at_time(traj.duration)
        state = (np.array(end[0]), np.array(end[1]), np.array(end[2]))
        starts.append(starts[-1] + traj.duration)
    return SmoothProfile(np.array(starts), segments, float(starts[-1]))

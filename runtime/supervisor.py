"""The safety supervisor: independent of the QP, it checks every tick and ends any breach
in a controlled stop (a jerk-limited deceleration to a hold; the sheet is never released).

Checks: tracker and encoder freshness; following error between commanded and measured
joints; the estimated no-slip margin; the pose error against the plan (a patient who slips
on a sheet more slippery than configured); the patient's distance from the bed edges; the joint
limits of the command (enforced again here even if the plan is bad); an external stop
request. Before anything moves, :func:`check_start` refuses a plan made for another patient
or bed, or whose start is far from where the patient is measured to be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from planner.constraints import JointBox
from planner.errors import CradleError
from planner.params import Limits


class PlanRefused(CradleError):
    """The executor refuses to start the plan: ``reason`` says why."""

    exit_code = 4

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"plan refused before anything moved: {reason}",
                         hint="plan again for this patient and bed, from where the patient is")


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds. Times [s], angles [rad], lengths [m], margins [-]."""

    tracker_timeout_s: float = 0.1
    encoder_timeout_s: float = 0.05
    following_error_arm: float = math.radians(3.0)
    following_error_roller: float = math.radians(45.0)
    min_margin: float = 0.0
    """Stop when the estimated no-slip margin with the configured mu (no FoS) falls below."""
    min_edge_distance: float = 0.015
    max_pose_error_m: float = 0.015
    """Stop when the measured centre is this far from the plan's: a slipping patient (whose
    friction is lower than configured, so the estimated margin looks fine) shows here."""
    max_pose_error_rad: float = math.radians(6.0)
    """... or the inclination this far from the plan's."""
    start_tolerance_m: float = 0.01
    start_tolerance_rad: float = math.radians(3.0)
    limit_tolerance: float = 1e-6


def check_start(doc: dict, patient_fp: str, p_measured: np.ndarray,
                cfg: SupervisorConfig) -> None:
    """Refuse a plan that failed its check, whose fingerprint differs from the configured
    patient and bed, or whose start is off by more than the tolerance from the measured pose
    ``(x_c, y_c, phi, alpha)``."""
    if not doc.get("summary", {}).get("valid", False):
        raise PlanRefused("the plan failed its check (cradle check says why): an invalid plan "
                          "is never executed")
    if doc["fingerprint"] != patient_fp:
        raise PlanRefused("the plan was made for another patient or bed (fingerprint "
                          f"{doc['fingerprint'][:12]} != configured {patient_fp[:12]})")
    p0 = np.asarray(doc["samples"]["p"][0], float)
    d = float(np.hypot(*(p0[:2] - p_measured[:2])))
    da = float(abs(p0[2] - p_measured[2]))
    if d > cfg.start_tolerance_m or da > cfg.start_tolerance_rad:
        raise PlanRefused(f"the plan starts {1e3 * d:.1f} mm and {math.degrees(da):.1f} deg from "
                          f"the measured patient (tolerance {1e3 * cfg.start_tolerance_m:.0f} mm, "
                          f"{math.degrees(cfg.start_tolerance_rad):.0f} deg)")


class Supervisor:
    """Per-tick checks; :meth:`check` returns the reason of the first breach, or None."""

    def __init__(self, limits: Limits, cfg: SupervisorConfig | None = None):
        self.cfg = cfg or SupervisorConfig()
        self.limits = limits
        self.box = JointBox(limits)
        self.stop_requested: str | None = None

    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_requested = reason

    def check(self, t: float, tracker_t: float | None, encoder_t: float | None,
              q_cmd: np.ndarray, q_meas: np.ndarray | None, margin: float | None,
              pose_error: np.ndarray | None, edge_distance: float | None) -> str | None:
        """``margin``: the estimated no-slip margin with the configured mu [-];
        ``pose_error``: plan minus measured pose; ``edge_distance``: the body's distance
        from the nearer bed edge [m] (:func:`planner.model.trajectory.edge_distances`)."""
        c = self.cfg
        if self.stop_requested:
            return self.stop_requested
        if tracker_t is None or t - tracker_t > c.tracker_timeout_s:
            return "tracker stale" if tracker_t is not None else "no tracker data"
        if encoder_t is None or t - encoder_t > c.encoder_timeout_s or q_meas is None:
            return "encoders stale"
        err = np.abs(q_cmd - q_meas)
        if np.any(err[:2] > c.following_error_arm) or np.any(err[2:] > c.following_error_roller):
            j = int(np.argmax(err / np.array([c.following_error_arm] * 2 + [c.following_error_roller] * 2)))
            return f"following error on joint {j + 1}: {math.degrees(err[j]):.1f} deg"
        if margin is not None and margin < c.min_margin:
            return f"no-slip margin {margin:.3f} below {c.min_margin:.3f}"
        if pose_error is not None:
            d = float(np.hypot(pose_error[0], pose_error[1]))
            if d > c.max_pose_error_m or abs(pose_error[2]) > c.max_pose_error_rad:
                return (f"tracking error {1e3 * d:.0f} mm, {math.degrees(abs(pose_error[2])):.1f} deg "
                        "from the plan (is the patient slipping?)")
        if edge_distance is not None and edge_distance < c.min_edge_distance:
            return f"patient {1e3 * edge_distance:.0f} mm from the bed edge"
        if self.box.violated(q=q_cmd, tolerance=c.limit_tolerance):
            return "arm command outside the joint range"
        return None


class ControlledStop:
    """A jerk-limited deceleration of the command to zero speed (ruckig, velocity
    interface), then a hold at the position where it came to rest."""

    def __init__(self, limits: Limits, q: np.ndarray, v: np.ndarray, a: np.ndarray, reason: str):
        box = JointBox(limits)
        vmax, amax, jmax = box.vmax, box.amax, box.jmax
        inp = InputParameter(4)
        inp.control_interface = ControlInterface.Velocity
        inp.current_position = q
        inp.current_velocity = np.clip(v, -vmax, vmax)
        inp.current_acceleration = np.clip(a, -amax, amax)
        inp.target_velocity = np.zeros(4)
        inp.target_acceleration = np.zeros(4)
        inp.max_velocity = vmax
        inp.max_acceleration = amax
        inp.max_jerk = jmax
        self.traj = Trajectory(4)
        res = Ruckig(4).calculate(inp, self.traj)
        self.ok = res in (Result.Working, Result.Finished)
        self.q_hold = np.asarray(q, float).copy()
        self.reason = reason

    @property
    def duration(self) -> float:
        return self.traj.duration if self.ok else 0.0

    def at(self, tau: float):
        """Command ``(q, qdot)`` at ``tau`` seconds into the stop."""
        if not self.ok:
            return self.q_hold, np.zeros(4)
        pos, vel, _ = self.traj.at_time(min(max(tau, 0.0), self.traj.duration))
        return np.asarray(pos), np.asarray(vel) if tau < self.traj.duration else np.zeros(4)

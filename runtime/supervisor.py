"""The safety supervisor: independent of the QP, it checks every tick and ends any breach
in a controlled stop (a jerk-limited deceleration to a hold; the sheet is never released).

Checks: tracker and encoder freshness; following error between commanded and measured
joints; the estimated no-slip margin; the pose error against the plan (a patient who slips
on a sheet more slippery than configured); the patient's distance from the bed edges; the joint
limits of the command (enforced again here even if the plan is bad); an external stop
request. Before anything moves, :func:`verify_plan` replays the plan's joints through the
forward model with the plan's own patient, bed and limits and refuses anything that fails
(whatever the file's flags say), and :func:`check_start` refuses a plan made for another
patient or bed, or whose start is far from where the patient is measured to be.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from planner.constraints import JointBox
from planner.errors import CradleError
from planner.params import MIN_EXECUTION_FOS, Limits
from planner.unit_mistakes import unit_mistake

_VERIFIED: dict[str, tuple[str | None, float | None]] = {}
"""Replay verdicts of this process and the replay's smallest no-slip margin with FoS (None
where it could not replay), by the SHA-256 of the document's content computed here (never
the file's own hash): a document replayed once is not replayed again."""
_VERIFIED_MAX = 32


class PlanRefused(CradleError):
    """The executor refuses to start the plan: ``reason`` says why."""

    exit_code = 4

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"plan refused before anything moved: {reason}",
                         hint="plan again for this patient and bed, from where the patient is")


HELD_SHARE = 0.5
"""From this share of the last second's ticks with the tick QP's no-slip row holding the
correction back [-], a tracking error is reported as the friction's margin keeping the bed
from following the plan (measured in session 22 on the virtual bed: patients the model
underrates, re-planned after a slip with the friction the model's tensions needed, stopped
at 15 mm with the row active most of the time; a pose check's stop otherwise read as a
slip)."""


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

    def __post_init__(self):
        """Each threshold a finite number (not a bool), and no looser than
        :data:`SUPERVISOR_RANGES` allows: not above its upper bound where a larger value
        checks less (the timeouts, the following and pose errors, the start tolerances),
        not below its lower bound where a smaller one does (the margin, the edge distance),
        and not negative. A tighter one is the caller's choice (a study, a test that
        provokes a stop). Found by a hostile test of the API: NaN pose limits, or 15 (mm
        typed as m), switched the pose check off, and a patient slid 52.8 mm unstopped; a
        string was a TypeError from deep inside the run. ``cradle.toml`` holds each
        threshold to the whole range (:func:`runtime.config.BedConfig.load`)."""
        from planner.errors import ParameterError

        for name, (lo, hi, unit) in SUPERVISOR_RANGES.items():
            value = getattr(self, name)
            where = f"supervisor.{name}"
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                                 np.integer)):
                raise ParameterError(where, value, "must be a number"
                                     + ("" if unit == "-" else f" [{unit}]"))
            if not math.isfinite(value) or value < 0:
                raise ParameterError(where, value, "must be a finite number >= 0")
            if name in LOOSER_WHEN_SMALLER:
                if value < lo:
                    plausible(where, float(value), lo, hi, unit)
            elif value > hi:
                plausible(where, float(value), lo, hi, unit)

    def less_conservative(self) -> list[str]:
        """One line for each threshold that checks less than its default (larger, or
        smaller for :data:`LOOSER_WHEN_SMALLER`), with its value and the default (an angle
        in degrees): what ``cradle execute`` and ``cradle schedule`` warn of. Found by a
        hostile test: ``min_edge_distance = 0`` (the edge stop only once the body is past
        the edge), a tracker timeout of 1 s and a pose error of 50 mm were taken without a
        word, while docs/safety.md gives the defaults' figures."""
        out = []
        default = SupervisorConfig()
        for name, (_, _, unit) in SUPERVISOR_RANGES.items():
            v, d = float(getattr(self, name)), float(getattr(default, name))
            looser = v < d if name in LOOSER_WHEN_SMALLER else v > d
            if not looser or math.isclose(v, d, rel_tol=1e-9):
                continue
            if unit == "rad":      # named by its degree key, as cradle.toml spells it
                shown = f"{math.degrees(v):g} deg (the default {math.degrees(d):g} deg)"
                name = (name[:-4] if name.endswith("_rad") else name) + "_deg"
            else:
                u = "" if unit == "-" else f" {unit}"
                shown = f"{v:g}{u} (the default {d:g}{u})"
            out.append(f"supervisor.{name} = {shown} checks less than the default: the safety "
                       "figures of docs/safety.md are measured with the defaults")
        return out


LOOSER_WHEN_SMALLER = ("min_margin", "min_edge_distance")
"""The thresholds of :class:`SupervisorConfig` that check less the smaller they are (the
others check less the larger they are)."""


SUPERVISOR_RANGES: dict[str, tuple[float, float, str]] = {
    "tracker_timeout_s": (0.02, 1.0, "s"),
    "encoder_timeout_s": (0.01, 0.5, "s"),
    "following_error_arm": (math.radians(0.1), math.radians(20.0), "rad"),
    "following_error_roller": (math.radians(1.0), math.radians(180.0), "rad"),
    "min_margin": (0.0, 0.5, "-"),
    "min_edge_distance": (0.0, 0.2, "m"),
    "max_pose_error_m": (0.002, 0.05, "m"),
    "max_pose_error_rad": (math.radians(0.5), math.radians(15.0), "rad"),
    "start_tolerance_m": (0.001, 0.03, "m"),
    "start_tolerance_rad": (math.radians(0.2), math.radians(10.0), "rad"),
    "limit_tolerance": (0.0, 1e-3, "-"),
}
"""What a configured threshold of :class:`SupervisorConfig` may be (low, high, unit; SI): a
check loosened beyond it is no check (found by a hostile test: ``start_tolerance_rad = 3``
and ``max_pose_error_m = 15``, degrees and millimetres typed into radian and metre keys,
let a supine patient be tilted by a plan that started 30 degrees away)."""


def plausible(name: str, value: float, lo: float, hi: float, unit: str) -> float:
    """``value`` (SI, or degrees for ``unit`` ``deg``) within ``[lo, hi]``, else a
    :class:`planner.errors.ParameterError` naming ``name``, the range and the likely unit
    mistake (:func:`planner.unit_mistakes.unit_mistake`)."""
    from planner.errors import ParameterError

    if lo <= value <= hi:
        return value
    found = unit_mistake(value, lo, hi, unit)
    hint = "a mistyped value?" if found is None else f"{found[0]}?" + (
        " use the _deg key" if unit == "rad" else " use the radian key"
        if unit == "deg" else "")
    shown = (f"{lo:g} to {hi:g} rad ({math.degrees(lo):.3g} to {math.degrees(hi):.3g} deg)"
             if unit == "rad" else f"{lo:g} to {hi:g}" + ("" if unit == "-" else f" {unit}"))
    raise ParameterError(name, value, f"implausible: expected {shown} ({hint})")


def _replay_verdict(doc: dict, model=None) -> tuple[str | None, float | None]:
    """Replay ``doc`` (:func:`planner.checker.check_document`): ``(verdict, margin)``, the
    verdict None if it passes, else why not (the failed rows, each with its excess and
    time); ``margin`` the replay's smallest no-slip margin with FoS [-] (None where it could
    not replay)."""
    from planner.checker import check_document

    try:
        rep = check_document(doc, model)
    except CradleError as exc:        # e.g. a joint state outside the workspace
        return f"its joints cannot be replayed ({exc.message})", None
    except (ValueError, ArithmeticError, RuntimeError, np.linalg.LinAlgError) as exc:
        return f"its joints cannot be replayed ({type(exc).__name__}: {exc})", None
    if rep.valid:
        return None, rep.min_margin_with_fos
    rows = []
    for v in rep.violations:
        at = "" if not math.isfinite(v["t_s"]) else f" at t = {v['t_s']:.2f} s"
        unit = " m" if v["limit"] == "slip" else ""
        rows.append(f"{v['limit']} (excess {v['excess']:.3g}{unit}{at})")
    if rep.min_margin_with_fos < 0:
        rows.append(f"no-slip margin with FoS {rep.min_margin_with_fos:.3f} < 0")
    return "failed rows: " + "; ".join(rows), rep.min_margin_with_fos


def _digest(doc: dict) -> str:
    """SHA-256 of the document's whole content (NumPy arrays as lists), computed here."""
    def plain(o):
        return o.tolist() if hasattr(o, "tolist") else repr(o)

    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=plain)
    return hashlib.sha256(blob.encode()).hexdigest()


def verify_plan(doc: dict, model=None) -> float | None:
    """Replay the plan's sampled joints through the forward model with the plan's own
    patient, bed and limits and raise :class:`PlanRefused`, naming the failed rows, if
    anything fails: slip, a limit row, the deviation from the planned pose. The file's
    ``summary``/``check`` flags are never read: they are not a reason to move. ``model``: a
    :class:`~planner.model.functions.BedModel` to reuse (used only if its bed is the
    plan's). Verdicts are kept per content digest (computed here) for this process. Returns
    the replay's smallest no-slip margin with FoS [-]."""
    key = _digest(doc)
    if key not in _VERIFIED:
        if len(_VERIFIED) >= _VERIFIED_MAX:
            _VERIFIED.clear()
        _VERIFIED[key] = _replay_verdict(doc, model)
    verdict, margin = _VERIFIED[key]
    if verdict is not None:
        raise PlanRefused("the plan fails its replay through the forward model (the file's "
                          f"flags are not trusted): {verdict}")
    return margin


def verified_figures(doc: dict, model=None) -> dict:
    """:func:`verify_plan` (raises :class:`PlanRefused`), then what an operator is shown
    before the bed moves, from the replay and the samples the bed executes, never from the
    file's ``summary`` (found by a hostile test: a file edited to read "duration 60.00 s,
    no-slip margin with FoS 0.500" and given a new checksum was shown so at the serial
    bed's question and by ``--dry-run``, its replay's 6.67 s and 0.0011 unseen):
    ``duration_s`` [s], the samples' last time; ``min_margin_with_fos`` [-], the replay's."""
    margin = verify_plan(doc, model)
    t = np.asarray(doc["samples"]["t"], float)
    return {"duration_s": float(t[-1] - t[0]), "min_margin_with_fos": margin}


def check_start(doc: dict, patient_fp: str, p_measured: np.ndarray,
                cfg: SupervisorConfig) -> None:
    """Refuse a plan that failed its check, made with a factor of safety below
    :data:`planner.params.MIN_EXECUTION_FOS`, whose fingerprint differs from the configured
    patient and bed, or whose start is off by more than the tolerance from the measured pose
    ``(x_c, y_c, phi, alpha)``."""
    if not doc.get("summary", {}).get("valid", False):
        raise PlanRefused("the plan failed its check (cradle check says why): an invalid plan "
                          "is never executed")
    fos = doc.get("limits", {}).get("factor_of_safety")
    if not (isinstance(fos, (int, float)) and fos >= MIN_EXECUTION_FOS):
        raise PlanRefused(f"the plan was made with a factor of safety of {fos!r} on the friction; "
                          f"a plan that moves a patient needs at least {MIN_EXECUTION_FOS:g} "
                          "(the default is 1.5)")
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


_MEASUREMENTS = (("a", "chest_width_cm", 200.0), ("b", "chest_depth_cm", 200.0),
                 ("mass", "mass_kg", 1.0), ("mu", "mu", 1.0))


def plan_differences(doc: dict, patient, bed=None, patient_id: str | None = None) -> list[str]:
    """What differs between the patient and bed a plan was made for and ``patient`` (a
    :class:`planner.params.Patient`), ``bed`` (a :class:`planner.params.Bed`, None: not
    compared) and ``patient_id`` (None: not compared): one phrase
    each, in the clinician's units for the measurements. Empty when they agree. A patient
    with an id and a plan without one differ (found by a hostile test: a plan made without
    a patient profile, or with its id deleted, ran for any identified patient whose numbers
    it happened to match, the default 75 kg adult among them)."""
    out = []
    plan_id = doc.get("patient_id")
    if patient_id is not None and plan_id != patient_id:
        out.append(f"patient id: the plan is for {plan_id!r}, the patient is {patient_id!r}"
                   if plan_id is not None else
                   f"patient id: the plan names no patient, the patient is {patient_id!r} "
                   "(plan with their profile, --patient)")
    planned = doc["patient"]
    here = patient.to_dict()
    for key, label, scale in _MEASUREMENTS:
        if not math.isclose(planned[key], here[key], rel_tol=1e-9, abs_tol=1e-12):
            out.append(f"{label}: plan {scale * planned[key]:g}, patient {scale * here[key]:g}")
    if not np.allclose(planned["com_offset"], here["com_offset"], rtol=0, atol=1e-12):
        out.append("com_offset_cm: plan {}, patient {}".format(
            [round(100 * v, 6) for v in planned["com_offset"]],
            [round(100 * v, 6) for v in here["com_offset"]]))
    if bed is not None:
        mine = bed.to_dict()
        keys = [k for k, v in doc["bed"].items()
                if not np.allclose(v, mine[k], rtol=1e-9, atol=1e-12)]
        if keys:
            out.append("the bed: " + ", ".join(f"{k} plan {doc['bed'][k]}, this bed {mine[k]}"
                                               for k in keys))
    return out


def check_patient(doc: dict, patient, bed=None, patient_id: str | None = None) -> None:
    """Refuse, with :class:`PlanRefused` naming what differs (:func:`plan_differences`), a
    plan made for another patient or bed than the one on the bed."""
    diff = plan_differences(doc, patient, bed, patient_id)
    if diff:
        raise PlanRefused("the plan was made for another patient or bed: " + "; ".join(diff))


class Supervisor:
    """Per-tick checks; :meth:`check` returns the reason of the first breach, or None."""

    def __init__(self, limits: Limits, cfg: SupervisorConfig | None = None):
        self.cfg = cfg or SupervisorConfig()
        self.limits = limits
        self.box = JointBox(limits)
        self.stop_requested: str | None = None

    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_requested = reason

    def fresh(self, t: float, tracker_t: float | None,
              encoder_t: float | None) -> tuple[bool, bool]:
        """Whether the tracker's and the encoders' last readings (their times [s]) are of
        time ``t`` [s]: no older than :attr:`SupervisorConfig.tracker_timeout_s` and
        :attr:`SupervisorConfig.encoder_timeout_s` (None: no reading)."""
        c = self.cfg
        return (tracker_t is not None and t - tracker_t <= c.tracker_timeout_s,
                encoder_t is not None and t - encoder_t <= c.encoder_timeout_s)

    def check(self, t: float, tracker_t: float | None, encoder_t: float | None,
              q_cmd: np.ndarray, q_meas: np.ndarray | None, margin: float | None,
              pose_error: np.ndarray | None, edge_distance: float | None,
              correction_held: float = 0.0) -> str | None:
        """``margin``: the estimated no-slip margin with the configured mu [-];
        ``pose_error``: plan minus measured pose; ``edge_distance``: the body's distance
        from the nearer bed edge [m] (:func:`planner.model.trajectory.edge_distances`);
        ``correction_held``: the share of the last second's ticks in which the tick QP's
        no-slip row held the correction back [-] (from :data:`HELD_SHARE` on, a tracking
        error's reason says so)."""
        c = self.cfg
        if self.stop_requested:
            return self.stop_requested
        tracker_fresh, encoders_fresh = self.fresh(t, tracker_t, encoder_t)
        if not tracker_fresh:
            return "tracker stale" if tracker_t is not None else "no tracker data"
        if not encoders_fresh or q_meas is None:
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
                why = ("the patient slipping or pushed, or the tracker off the chest?"
                       if correction_held < HELD_SHARE else
                       f"the tick QP's no-slip row held the correction back in "
                       f"{100 * correction_held:.0f} % of the last second's ticks: the patient "
                       f"lies where the friction's margin does not let the bed follow the "
                       f"plan; or slipping, pushed, the tracker off the chest?")
                return (f"tracking error {1e3 * d:.0f} mm, {math.degrees(abs(pose_error[2])):.1f} deg "
                        f"from the plan ({why})")
        if edge_distance is not None and edge_distance < c.min_edge_distance:
            return f"patient {1e3 * edge_distance:.0f} mm from the bed edge"
        if self.box.violated(q=q_cmd, tolerance=c.limit_tolerance):
            return "arm command outside the joint range"
        return None


def velocity_trajectory(box: JointBox, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                        v_target: np.ndarray) -> Trajectory | None:
    """Ruckig's jerk-limited trajectory from ``(q, v, a)`` [rad, rad/s, rad/s^2] to the
    velocity ``v_target`` [rad/s] at zero acceleration (velocity interface, the box's speed,
    acceleration and jerk limits; each joint as fast as its limits allow: no time
    synchronisation); None if ruckig finds none."""
    inp = InputParameter(4)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = np.asarray(q, float)
    inp.current_velocity = np.clip(v, -box.vmax, box.vmax)
    inp.current_acceleration = np.clip(a, -box.amax, box.amax)
    inp.target_velocity = np.clip(v_target, -box.vmax, box.vmax)
    inp.target_acceleration = np.zeros(4)
    inp.max_velocity = box.vmax
    inp.max_acceleration = box.amax
    inp.max_jerk = box.jmax
    inp.synchronization = Synchronization.No
    traj = Trajectory(4)
    res = Ruckig(4).calculate(inp, traj)
    return traj if res in (Result.Working, Result.Finished) else None


class ControlledStop:
    """A jerk-limited deceleration of the command to zero speed (ruckig, velocity
    interface, limits from :class:`~planner.constraints.JointBox`), then a hold at the
    position where it came to rest. The executor starts it from the measured joints and
    their measured velocity with zero acceleration, so each joint only decelerates. Each
    joint stops as soon as its limits allow (no time synchronisation: a joint is not kept
    moving to end with a faster one), so it travels at most ``v^2 / (2 a_max) + |v| a_max /
    (2 j_max)`` (``|v| sqrt(|v| / j_max)`` below ``a_max^2 / j_max``) from speed ``v``."""

    def __init__(self, limits: Limits, q: np.ndarray, v: np.ndarray, a: np.ndarray, reason: str):
        box = JointBox(limits)
        traj = velocity_trajectory(box, q, v, a, np.zeros(4))
        self.ok = traj is not None
        self.traj = traj if traj is not None else Trajectory(4)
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

"""The plan checker: replay the sampled joints through the forward model and judge the plan.

For every sample the quasi-static forward model (:mod:`planner.model.forward`) gives where
the body really hangs for the commanded ``q`` (with slip if the true friction is exceeded);
the checker then evaluates the very rows the NLP imposed
(:func:`planner.constraints.stage_constraints`) at the replayed state, the joint limits on
the sampled profile, and the deviation from the planned ``p``. A plan is valid when no row
is violated, nothing slips, the margin with the factor of safety is non-negative and the
deviation stays within :data:`MAX_DEVIATION_M` / :data:`MAX_DEVIATION_RAD`, and the replayed
motion stays on one side of the fold of the equilibrium (``sign det dq/dp`` constant,
:mod:`planner.guess`; the row ``fold``, its excess the fraction of samples across).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .constraints import JointBox, StageConstraints, limits_vector
from .errors import CradleError, SolverError
from .model.forward import ForwardModel
from .model.functions import BedModel, mapped
from .model.statics import no_slip_margin_of
from .params import Limits, Patient

ROW_TOLERANCE = 1e-3
"""A normalised limit row may exceed zero by this much (0.1 % of the limit) before it
counts as a violation; no-slip rows get no tolerance."""
MAX_DEVIATION_M = 0.002
"""Largest allowed distance between the replayed and planned centre [m]."""
MAX_DEVIATION_RAD = np.radians(0.5)
"""Largest allowed difference between replayed and planned phi and alpha [rad]."""
NO_SLIP_ROWS = ("no_slip_+", "no_slip_-")


@dataclass
class CheckReport:
    """What the replay found. Margins are ``mu (pi - alpha) - |ln(T1/T2)|`` [-]."""

    valid: bool
    min_margin: float
    min_margin_with_fos: float
    max_deviation_m: float
    max_deviation_rad: float
    min_clearance_m: float
    max_slip_m: float
    max_tension_n: float
    violations: list[dict] = field(default_factory=list)
    p_replayed: np.ndarray | None = field(default=None, repr=False)
    margin_per_sample: np.ndarray | None = field(default=None, repr=False)
    margin_fos_per_sample: np.ndarray | None = field(default=None, repr=False)
    tensions: np.ndarray | None = field(default=None, repr=False)
    rows_skipped: tuple[str, ...] = ()
    """The stage rows this replay did not judge (``task_rows_skip`` of :func:`check_samples`)."""
    clearance_judged_m: float | None = None
    """The clearance [m] the replay judged the motion with where it is lower than the
    plan's limit (a task from a start that hangs lower:
    :meth:`planner.feasibility.RestChecks.start_clearance_limits`); None otherwise."""

    def to_dict(self) -> dict:
        return {"valid": self.valid, "min_margin": self.min_margin,
                "min_margin_with_fos": self.min_margin_with_fos,
                "max_deviation_mm": 1e3 * self.max_deviation_m,
                "max_deviation_deg": float(np.degrees(self.max_deviation_rad)),
                "min_clearance_mm": 1e3 * self.min_clearance_m,
                "clearance_judged_mm": None if self.clearance_judged_m is None
                else 1e3 * self.clearance_judged_m,
                "max_slip_mm": 1e3 * self.max_slip_m, "max_tension_n": self.max_tension_n,
                "violations": self.violations}


SAMPLE_CONSISTENCY_SLACK = 2.0
"""How far the samples' positions, rates and accelerations may disagree with each other,
as a multiple of what any profile within the joint jerk limit allows
(:func:`sample_inconsistency`) [-]: ruckig's profiles reach 1.0 where the jerk is at its
limit throughout an interval (the thesis's strategy), 0.15-0.35 for the optimal strategy."""

BATCH_MARGIN_GUARD = 1e-9
""":func:`replay_stuck` answers only where every sample's true-friction no-slip margin is at
least this [-] (the sample-by-sample replay's roots agree with its to ~1e-11: no sample
near the edge of slip is judged by it)."""
BATCH_BETA1_POINTS = 25
"""Samples at which :func:`replay_stuck` takes ``beta1`` from the statics for its guess."""
BATCH_DEVIATION_SHARE = 0.99
"""... and where the replay stays within this share of :data:`MAX_DEVIATION_M` and
:data:`MAX_DEVIATION_RAD` of the plan (a plan near or beyond them is replayed sample by
sample, whose verdict is the reference)."""


def replay_stuck(model: BedModel, forward: ForwardModel, q: np.ndarray, sheet: np.ndarray,
                 pv: np.ndarray, p_planned: np.ndarray):
    """The replay of :func:`check_samples` in one batch where nothing slips: every sample's
    pose for its joints ``q`` (n, 4) [rad] on the start's sheet state ``sheet`` [m]
    (:meth:`planner.model.forward.ForwardModel.solve_stuck`, Newton from the planned pose
    ``p_planned`` (n, 4) with the statics' ``beta1`` at :data:`BATCH_BETA1_POINTS` samples,
    interpolated). The sample-by-sample replay solves the
    same equations to the same tolerance (from the previous sample's pose instead): where no
    sample slips its sheet state never changes, so it finds the same roots. Returns
    ``(p (n, 4), beta1 (n,))`` when every sample converges with a no-slip margin of at least
    :data:`BATCH_MARGIN_GUARD` and within :data:`BATCH_DEVIATION_SHARE` of the deviation
    limits of the plan; else None (the caller replays sample by sample, slip and all)."""
    p_planned = np.asarray(p_planned, float)
    n = len(p_planned)
    try:     # beta1 of the statics at a few samples, interpolated: Newton refines it
        at = np.unique(np.linspace(0, n - 1, min(n, BATCH_BETA1_POINTS)).round().astype(int))
        b_at = np.asarray(model.solve_beta1(p_planned[at, 2], p_planned[at, 3], pv), float).ravel()
        b0 = np.interp(np.arange(n), at, b_at)
        out = forward.solve_stuck(q, sheet, pv, p_planned, b0)
    except (CradleError, ValueError, ArithmeticError, RuntimeError):
        return None
    if out is None:
        return None
    p, b, margin = out
    dev = p - p_planned
    if (float(np.min(margin)) < BATCH_MARGIN_GUARD
            or float(np.max(np.hypot(dev[:, 0], dev[:, 1]))) > BATCH_DEVIATION_SHARE * MAX_DEVIATION_M
            or float(np.max(np.abs(dev[:, 2:4]))) > BATCH_DEVIATION_SHARE * MAX_DEVIATION_RAD):
        return None
    return p, b


def sample_inconsistency(t: np.ndarray, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                         jmax: np.ndarray) -> tuple[float, float]:
    """How far sampled joints ``q`` (n, 4) [rad], rates ``qdot`` [rad/s] and accelerations
    ``qddot`` [rad/s^2] at the times ``t`` (n,) [s] are from being one motion, as the
    largest ratio to what a motion whose jerk stays within ``jmax`` (4,) [rad/s^3] allows,
    and the time [s] where it is largest. Over each step ``dt`` the trapezoidal rule errs by
    at most ``jmax dt^3 / 12`` on the position (``q'' = qdddot`` bounded) and ``jmax dt^2 /
    4`` on the rate (``qddot`` Lipschitz with ``jmax``)::

        |q_{i+1} - q_i - dt (qdot_i + qdot_{i+1}) / 2| <= jmax dt^3 / 12
        |qdot_{i+1} - qdot_i - dt (qddot_i + qddot_{i+1}) / 2| <= jmax dt^2 / 4

    The checker judges the stored rates and accelerations against the limits; without this
    a file whose ``q`` runs ten times faster than its ``qdot`` says (edited and given a new
    checksum) would pass. 0 for fewer than two samples."""
    t = np.asarray(t, float)
    if len(t) < 2:
        return 0.0, float("nan")
    q, v, a = (np.asarray(x, float) for x in (q, qdot, qddot))
    dt = np.diff(t)[:, None]
    jmax = np.asarray(jmax, float)
    err_q = np.abs(q[1:] - q[:-1] - 0.5 * dt * (v[1:] + v[:-1]))
    err_v = np.abs(v[1:] - v[:-1] - 0.5 * dt * (a[1:] + a[:-1]))
    ratio = np.maximum(err_q / (jmax * dt ** 3 / 12 + 1e-12),
                       err_v / (jmax * dt ** 2 / 4 + 1e-12)).max(axis=1)
    i = int(np.argmax(ratio))
    return float(ratio[i]), float(t[i + 1])


def check_samples(model: BedModel, patient: Patient, limits: Limits, sheet: np.ndarray,
                  t: np.ndarray, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                  p_planned: np.ndarray, forward: ForwardModel | None = None,
                  stage: StageConstraints | None = None,
                  task_rows_skip: tuple[str, ...] = ()) -> CheckReport:
    """Replay ``q`` (n, 4) sampled at ``t`` and judge it against ``limits``.

    ``p_planned`` (n, 4) is the NLP's pose at the same times; ``sheet`` the sheet state at
    the start (the plan's gamma zero). ``qdot``/``qddot`` are the sampled joint rates and
    accelerations (checked against the joint limits; ``pdot`` of the replayed body is
    ``J^-1 qdot`` and its acceleration a finite difference of that).
    """
    forward = forward or ForwardModel(model)
    stage = stage or StageConstraints(model.bed)
    pv = patient.vector()
    n = len(t)
    p_rep = np.zeros((n, 4))
    beta = np.zeros(n)
    slip_total = 0.0
    max_slip = 0.0
    cur_sheet = np.asarray(sheet, float).copy()
    guess, guess_beta1 = p_planned[0], None   # each sample starts from the previous one
    unconverged: list[tuple[float, float]] = []
    stuck = replay_stuck(model, forward, q, cur_sheet, pv, p_planned)
    if stuck is not None:       # nothing slips: every sample at once, the same answer
        p_rep, beta = stuck
    for i in range(n if stuck is None else 0):
        try:
            res = forward.solve(q[i], cur_sheet, pv, guess, guess_beta1)
        except SolverError:
            try:                      # once more from the planned pose, cold
                res = forward.solve(q[i], cur_sheet, pv, p_planned[i])
            except SolverError as exc:
                # the replay cannot say where the body hangs here: the plan is not valid
                unconverged.append((float(t[i]), exc.residual))
                p_rep[i] = p_planned[i]
                beta[i] = float(model.solve_beta1(p_planned[i][2], p_planned[i][3], pv))
                guess, guess_beta1 = p_rep[i], beta[i]
                continue
        p_rep[i], beta[i] = res.p, res.beta1
        cur_sheet = res.sheet
        slip_total += abs(res.slip)
        max_slip = max(max_slip, slip_total)
        guess, guess_beta1 = res.p, res.beta1
    # rates of the replayed body from the joint rates: pdot = J^-1 qdot
    J = mapped(model.jac_q_p, n)(p_rep.T, beta, np.tile(cur_sheet[:, None], (1, n)),
                             np.tile(pv[:, None], (1, n)))
    J = np.asarray(J)  # (4, 4 n): one 4x4 block per sample
    pdot = np.linalg.solve(J.reshape(4, n, 4).transpose(1, 0, 2),
                           np.asarray(qdot, float)[:, :, None])[:, :, 0]
    pacc = np.gradient(pdot, t, axis=0) if n > 2 else np.zeros_like(pdot)
    mu_eff = patient.mu / limits.factor_of_safety
    lim = limits_vector(limits)
    out = mapped(stage.numeric, n)(p_rep.T, pdot.T, pacc.T, beta, np.tile(pv[:, None], (1, n)),
                          np.full(n, mu_eff), np.tile(np.asarray(sheet)[:, None], (1, n)),
                          np.tile(lim[:, None], (1, n)))
    G = np.asarray(out[0]).T  # (n, rows)
    T = np.asarray(out[4]).T
    stat = model.statics(p_rep[:, 2], p_rep[:, 3], pv, beta1=beta)
    margin = stat.margin
    margin_fos = no_slip_margin_of(p_rep[:, 3], stat.log_ratio, mu_eff)
    violations = []
    for j, name in enumerate(stage.names):
        if name in task_rows_skip:
            continue
        tol = 0.0 if name in NO_SLIP_ROWS else ROW_TOLERANCE
        worst = int(np.argmax(G[:, j]))
        if G[worst, j] > tol:
            violations.append({"limit": name, "excess": float(G[worst, j]),
                               "t_s": float(t[worst])})
    # the sampled profile against the joint box (the NLP's joint rows, evaluated on the
    # smoothed samples themselves rather than at the knots)
    box = JointBox.for_plans(limits)
    joint_names, GJ = box.rows(q, qdot, qddot)
    for j, name in enumerate(joint_names):
        worst = int(np.argmax(GJ[:, j]))
        if GJ[worst, j] > ROW_TOLERANCE:
            violations.append({"limit": name, "excess": float(GJ[worst, j]),
                               "t_s": float(t[worst])})
    # the rates and accelerations judged are those of the positions (one motion)
    ratio, t_worst = sample_inconsistency(t, q, qdot, qddot, box.jmax)
    if not ratio <= SAMPLE_CONSISTENCY_SLACK:       # NaN too
        violations.append({"limit": "sample_consistency",
                           "excess": float(ratio / SAMPLE_CONSISTENCY_SLACK - 1.0),
                           "t_s": t_worst})
    if max_slip > 0:
        violations.append({"limit": "slip", "excess": float(max_slip), "t_s": float("nan")})
    # the motion must not cross the fold of the equilibrium (planner.guess): there the body
    # snaps between two hangs (a replay that loses the plan shows as a deviation instead)
    side = np.sign(np.linalg.det(J.reshape(4, n, 4).transpose(1, 0, 2)))
    crossed = np.nonzero(side != side[0])[0]
    if crossed.size:
        violations.append({"limit": "fold", "excess": float(crossed.size / n),
                           "t_s": float(t[crossed[0]])})
    if unconverged:
        violations.append({"limit": "replay_unconverged", "excess": max(r for _, r in unconverged),
                           "t_s": unconverged[0][0]})
    dev = p_rep - p_planned
    dev_m = float(np.max(np.hypot(dev[:, 0], dev[:, 1])))
    dev_rad = float(np.max(np.abs(dev[:, 2:4])))
    if dev_m > MAX_DEVIATION_M or dev_rad > MAX_DEVIATION_RAD:
        violations.append({"limit": "deviation_from_plan", "excess": max(dev_m / MAX_DEVIATION_M,
                                                                         dev_rad / MAX_DEVIATION_RAD) - 1,
                           "t_s": float("nan")})
    clear_idx = stage.names.index("clearance")
    clearance = (1 - G[:, clear_idx]) * limits.clearance
    return CheckReport(
        valid=not violations and float(np.min(margin_fos)) >= 0.0,
        min_margin=float(np.min(margin)), min_margin_with_fos=float(np.min(margin_fos)),
        max_deviation_m=dev_m, max_deviation_rad=dev_rad,
        min_clearance_m=float(np.min(clearance)), max_slip_m=float(max_slip),
        max_tension_n=float(np.max(T)), violations=violations, p_replayed=p_rep,
        margin_per_sample=margin, margin_fos_per_sample=margin_fos, tensions=T,
        rows_skipped=tuple(task_rows_skip))



def check_document(doc: dict, model: BedModel | None = None,
                   forward: ForwardModel | None = None,
                   stage: StageConstraints | None = None) -> CheckReport:
    """Check a loaded plan document (:func:`planner.planfile.load`) against its own
    patient, bed and limits: replay its sampled ``q`` through the forward model."""
    from .feasibility import RestChecks
    from .planfile import plan_objects
    from .tasks import Task

    patient, bed, limits = plan_objects(doc)
    if model is None or model.bed != bed:
        model, forward, stage = BedModel(bed), None, None
    stage = stage or StageConstraints(bed)
    task = Task.from_dict(doc["task"])
    # a task from a start that hangs lower than the clearance is judged, as it was planned,
    # with the clearance lowered to just below the start's own (its goal by the request's)
    judged, low_start = RestChecks(bed, model, stage).start_clearance_limits(task, patient,
                                                                             limits)
    s = doc["samples"]
    # a file's numbers near the float's end (1e308) overflow in the rows' arithmetic: the
    # verdict says so (an excess of inf), without a screen of NumPy warnings before it
    # (found by a hostile test: 12 lines of RuntimeWarning with file paths on stderr,
    # before the one-line refusal, and --json's one line of error broken)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        report = check_samples(model, patient, judged, np.asarray(doc["sheet"], float),
                               s["t"], s["q"], s["qdot"], s["qddot"], s["p"], forward, stage,
                               task_rows_skip=document_rows_skip(doc))
        extra = task_violations(task, patient, bed, limits, report.p_replayed,
                                np.asarray(s["t"], float))
    if extra:
        report.violations.extend(extra)
        report.valid = False
    if low_start is not None:
        report.clearance_judged_m = judged.clearance
    return report


def task_violations(task, patient: Patient, bed, limits: Limits, p_replayed: np.ndarray,
                    t: np.ndarray) -> list[dict]:
    """A plan against the ``task`` (:class:`planner.tasks.Task`) its document says it carries
    out for ``patient`` on ``bed`` under ``limits``: its samples start at
    ``t = 0`` (``time_origin``, the excess in seconds) and follow one sampling period, at
    most the control period (:data:`planner.smoothing.CONTROL_RATE_HZ`), the last
    step perhaps shorter (``sample_spacing``: a file whose last sample was moved to
    ``t = 1e9 s`` passed the replay and ran for 200 000 ticks), and the replayed pose ``p_replayed``
    (n, 4) starts where the task starts (``task_start``: ``x_c`` and ``phi``) and ends at
    its goal (``task_goal``: the components the task fixes, :func:`planner.tasks.task_spec`),
    each within :data:`MAX_DEVIATION_M` [m] or :data:`MAX_DEVIATION_RAD` [rad] (the excess a
    fraction of that). Without this a file whose task says a 60-degree turn (or a right
    turn) while its motion turns 30 degrees left, or whose samples stop after the first two,
    was VALID."""
    from .smoothing import CONTROL_RATE_HZ
    from .tasks import task_spec

    out: list[dict] = []
    if abs(float(t[0])) > 1e-9:
        out.append({"limit": "time_origin", "excess": abs(float(t[0])), "t_s": float(t[0])})
    if len(t) > 1:
        # one sampling period throughout (the last step may be shorter), and no longer than
        # the control period: the replay judges the samples only, and the executor plays
        # the motion between them (found by a hostile test: a plan thinned to its first and
        # last samples, re-signed, was VALID and ran 6.7 s unchecked; about 12 samples too)
        dt = np.diff(t)
        period = float(np.median(dt)) if len(t) > 2 else math.inf
        bound = min(period, 1.0 / CONTROL_RATE_HZ)
        worst = int(np.argmax(dt))
        if not dt[worst] <= bound * (1.0 + 1e-6):
            out.append({"limit": "sample_spacing", "excess": float(dt[worst] / bound - 1.0),
                        "t_s": float(t[worst])})
    spec = task_spec(task, patient, bed, limits)
    tol = np.array([MAX_DEVIATION_M, MAX_DEVIATION_M, MAX_DEVIATION_RAD, MAX_DEVIATION_RAD])
    start = np.abs(p_replayed[0] - spec.p_start) / tol * np.array([1.0, 0.0, 1.0, 0.0])
    goal = np.abs(p_replayed[-1] - spec.p_goal) / tol * (np.asarray(spec.goal_mask) > 0)
    for name, ratio, when in (("task_start", start, t[0]), ("task_goal", goal, t[-1])):
        if not float(np.max(ratio)) <= 1.0:       # NaN too
            out.append({"limit": name, "excess": float(np.max(ratio)) - 1.0,
                        "t_s": float(when)})
    return out


def document_rows_skip(doc: dict) -> tuple[str, ...]:
    """The stage rows :func:`check_document` does not judge for ``doc``: ``alpha_min`` for a
    recenter or a transfer (which start below it), none otherwise."""
    return ("alpha_min",) if doc["task"].get("kind") in ("recenter", "transfer") else ()

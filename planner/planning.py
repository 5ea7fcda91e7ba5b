"""From a caregiver's request to a checked, smoothed plan: the planner's pipeline.

    task -> start/goal (planner.tasks) -> NLP (planner.nlp) -> joint knots through the model
    -> ruckig chain (planner.smoothing) -> replay check (planner.checker) -> plan document

If the smoothed plan fails its check, the NLP is solved again with tightened margins (an
extra no-slip margin if the margin failed, 5 % lower rate limits if another row failed),
at most
:data:`MAX_REPLANS` times. An infeasible request raises :class:`PlanInfeasible` naming the
binding limits and, for a turn, the largest angle that can be planned.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .checker import CheckReport, check_samples
from .constraints import StageConstraints, limits_vector
from .document import build_document
from .errors import ParameterError, WorkspaceError
from .feasibility import (PlanInfeasible, RestChecks, binding_rows, confirm_largest_turn,
                          largest_nlp_turn)
from .guess import SAFE_ALPHA_MARGIN, initial_guess, safe_alpha, safe_alpha_path
from .model import trajectory as tr
from .model.forward import ForwardModel
from .model.functions import BedModel
from .nlp import NLPSolution, RepositioningNLP, Weights, triple_integrator_step
from .params import Bed, Limits, Patient
from .smoothing import CONTROL_RATE_HZ, SmoothProfile, smooth
from .tasks import Task, TaskSpec, task_spec

MAX_REPLANS = 2
"""How many times a plan that fails its check is re-planned with tightened margins."""
SLIP_TIGHTENING_STEP = 0.002
"""Extra no-slip margin [-] demanded at each re-plan that failed on the no-slip margin
(the smoothed plan typically misses the NLP's active no-slip bound by ~1e-8)."""
RATE_TIGHTENING = 0.95
"""Factor on the rate and acceleration limits at each re-plan that failed on another row."""
@dataclass
class PlanResult:
    """A finished plan: the document to save (``doc``), the checker's ``report``, the NLP
    solution (``nlp``, None for the thesis strategy) and the attempts made."""

    doc: dict
    report: CheckReport
    nlp: NLPSolution | None
    attempts: int
    timings: dict = field(default_factory=dict)

    @property
    def summary(self) -> dict:
        return self.doc["summary"]


def _default_progress(msg: str) -> None:
    print(f"  {msg}", file=sys.stderr, flush=True)


class Planner:
    """Plans for one bed. The NLP is built once (per knot count) and re-used for every
    patient, task and limit set; successive solves warm-start from the last solution."""

    def __init__(self, bed: Bed | None = None, n_intervals: int = 100,
                 progress: Callable[[str], None] | None = None):
        self.bed = bed or Bed()
        self.model = BedModel(self.bed)
        self.forward = ForwardModel(self.model)
        self.stage = StageConstraints(self.bed)
        self.n_intervals = n_intervals
        self.progress = progress or (lambda msg: None)
        self._nlp: RepositioningNLP | None = None
        self.rest = RestChecks(self.bed, self.model, self.stage)
        self._searching = False
        pdot, pacc = ca.SX.sym("pdot", 4), ca.SX.sym("pacc", 4)
        p, b, pat = ca.SX.sym("p", 4), ca.SX.sym("b"), ca.SX.sym("pat", 6)
        self._qacc = ca.Function("qacc", [p, pdot, pacc, b, pat],
                                 [tr.joint_acceleration(p, pdot, pacc, b, pat, self.bed)])

    @property
    def nlp(self) -> RepositioningNLP:
        if self._nlp is None:
            self.progress(f"building the NLP for this bed ({self.n_intervals} intervals, once)")
            self._nlp = RepositioningNLP(self.bed, self.n_intervals)
        return self._nlp

    # ------------------------------------------------------------------ helpers
    def safe_alpha(self, phi: float, patient: Patient, limits: Limits,
                   margin: float = SAFE_ALPHA_MARGIN) -> float:
        """:func:`planner.guess.safe_alpha` for this bed [rad]."""
        return safe_alpha(self.model, phi, patient, limits, margin)

    def safe_alpha_path(self, phi: np.ndarray, patient: Patient, limits: Limits,
                        margin: float = SAFE_ALPHA_MARGIN) -> np.ndarray:
        """:func:`planner.guess.safe_alpha_path` for this bed [rad]."""
        return safe_alpha_path(self.model, phi, patient, limits, margin)

    def _spec(self, task: Task, patient: Patient, limits: Limits) -> TaskSpec:
        start_alpha = None
        if task.kind == "supine":
            start_alpha = self.safe_alpha(task.sign * task.angle, patient, limits)
        return task_spec(task, patient, self.bed, limits, start_alpha)

    def _guess(self, spec: TaskSpec, patient: Patient, limits: Limits, stretch: float = 1.0,
               safe_path: bool = False):
        return initial_guess(self.model, self.nlp, spec, patient, limits, stretch, safe_path)

    def _check_start(self, spec: TaskSpec, patient: Patient, limits: Limits, sheet) -> None:
        self.rest.check_start(spec, patient, limits, sheet)

    def rest_rows(self, p, patient: Patient, limits: Limits, sheet) -> np.ndarray:
        """:meth:`planner.feasibility.RestChecks.rest_rows`."""
        return self.rest.rest_rows(p, patient, limits, sheet)

    def max_transfer_shift(self, task: Task, patient: Patient, limits: Limits) -> tuple[float, list[str]]:
        """:meth:`planner.feasibility.RestChecks.max_transfer_shift` [m]."""
        return self.rest.max_transfer_shift(task, patient, limits)

    # ------------------------------------------------------------------ optimal strategy
    def solve_nlp(self, task: Task, patient: Patient, limits: Limits,
                  weights: Weights = Weights(), slip_tightening: float = 0.0):
        """One NLP solve for ``task``; returns ``(solution, spec, sheet, params)``."""
        spec = self._spec(task, patient, limits)
        try:
            sheet = self.model.reference_sheet(spec.p_start, patient, limits)
        except WorkspaceError as exc:
            raise PlanInfeasible(f"{task.kind} from x = {spec.p_start[0]:.3f} m",
                                 [f"workspace_{exc.arm}"]) from None
        nlp_limits = limits if spec.alpha_min == limits.alpha_min else limits.replace(
            alpha_min=spec.alpha_min)
        self._check_start(spec, patient, nlp_limits, sheet)
        params = self.nlp.pack_params(
            patient.vector(), patient.mu / limits.factor_of_safety, sheet,
            limits_vector(nlp_limits, slip_tightening), spec.p_start, spec.p_goal,
            spec.goal_mask, spec.phi_abs_max, weights.vector())
        sol = self.nlp.solve(params, self._guess(spec, patient, limits))
        if not sol.success:          # a second guess: alpha following the no-slip-safe alpha
            sol = self.nlp.solve(params, self._guess(spec, patient, limits, 1.3, safe_path=True))
        return sol, spec, sheet, params

    def binding_rows(self, sol: NLPSolution, spec: TaskSpec) -> list[str]:
        """:func:`planner.feasibility.binding_rows`."""
        return binding_rows(sol, spec)

    def goal_rest_rows(self, task: Task, patient: Patient, limits: Limits, angle: float):
        """:meth:`planner.feasibility.RestChecks.goal_rest_rows`."""
        return self.rest.goal_rest_rows(task, patient, limits, angle)

    def static_turn_limit(self, task: Task, patient: Patient, limits: Limits) -> float:
        """:meth:`planner.feasibility.RestChecks.static_turn_limit` [rad]."""
        return self.rest.static_turn_limit(task, patient, limits)

    def largest_turn(self, task: Task, patient: Patient, limits: Limits,
                     weights: Weights = Weights()) -> float | None:
        """Largest turn angle [rad] up to ``task.angle`` that can be planned under the same
        limits: a candidate from :meth:`_largest_nlp_turn`, confirmed by the whole pipeline
        (:func:`planner.feasibility.confirm_largest_turn`). None while a search is running
        (the confirming plans do not search again)."""
        if self._searching:
            return None
        self._searching = True
        try:
            return confirm_largest_turn(
                self._largest_nlp_turn(task, patient, limits, weights),
                lambda t: self.plan(t, patient, limits, weights=weights).summary["valid"], task)
        finally:
            self._searching = False

    def _largest_nlp_turn(self, task: Task, patient: Patient, limits: Limits,
                          weights: Weights = Weights(), upper: float | None = None) -> float | None:
        return largest_nlp_turn(
            lambda t: self.solve_nlp(t, patient, limits, weights)[0].success,
            self.static_turn_limit(task, patient, limits), task, upper, self.progress)

    def plan(self, task: Task, patient: Patient | None = None, limits: Limits | None = None,
             strategy: str = "optimal", weights: Weights = Weights(),
             rate_hz: float = CONTROL_RATE_HZ) -> PlanResult:
        """Plan ``task`` for ``patient`` under ``limits``; smoothed, checked, re-planned with
        tightened margins if the check fails. Raises :class:`PlanInfeasible`."""
        patient = patient or Patient()
        limits = limits or Limits()
        if strategy == "thesis":
            from .thesis_strategy import plan_thesis

            return plan_thesis(self, task, patient, limits, rate_hz)
        if strategy != "optimal":
            raise ParameterError("strategy", strategy, "must be optimal or thesis")
        tightening = 0.0
        nlp_limits = limits
        timings = {"nlp_s": 0.0, "smooth_s": 0.0, "check_s": 0.0}
        max_shift = None
        if task.kind == "transfer":
            max_shift, stop = self.max_transfer_shift(task, patient, limits)
            self.progress(f"largest level shift the bed allows: {max_shift:+.3f} m ({', '.join(stop)})")
            if abs(task.dx) > abs(max_shift):
                raise PlanInfeasible(f"transfer by {task.dx:+.3f} m (largest shift the bed "
                                     f"geometry allows: {max_shift:+.3f} m)", stop)
        if task.kind in ("turn", "recenter+turn"):
            ok, rows = self.goal_rest_rows(task, patient, limits, task.angle)
            if not ok:
                self.progress("the goal pose itself breaks a limit: searching the largest turn")
                raise PlanInfeasible(f"{task.kind} by {math.degrees(task.angle):.1f} deg", rows,
                                     self.largest_turn(task, patient, limits, weights))
        for attempt in range(1, MAX_REPLANS + 2):
            self.progress(f"solving the NLP (attempt {attempt})")
            sol, spec, sheet, _ = self.solve_nlp(task, patient, nlp_limits, weights, tightening)
            timings["nlp_s"] += sol.solve_time_s
            if not sol.success:
                binding = self.binding_rows(sol, spec)
                largest = None
                if task.kind in ("turn", "recenter+turn"):
                    self.progress("infeasible: searching the largest turn that can be planned")
                    largest = self.largest_turn(task, patient, nlp_limits, weights)
                raise PlanInfeasible(f"{task.kind} by {math.degrees(task.angle):.1f} deg"
                                     if task.kind in ("turn", "recenter+turn", "supine")
                                     else task.kind, binding, largest)
            t0 = time.perf_counter()
            self.progress("smoothing the joint profiles (ruckig)")
            knots = self.joint_knots(sol, patient, sheet)
            profile = smooth(knots["t"], knots["q"], knots["qdot"], knots["qddot"], nlp_limits)
            t, q, qd, qa = profile.sample(rate_hz)
            p_plan, pd_plan, pa_plan, jerk_plan = self.planned_pose(sol, profile, t)
            timings["smooth_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            self.progress(f"checking: replaying {len(t)} samples through the forward model")
            skip = () if spec.alpha_min == limits.alpha_min else ("alpha_min",)
            report = check_samples(self.model, patient, limits, sheet, t, q, qd, qa, p_plan,
                                   self.forward, self.stage, task_rows_skip=skip)
            timings["check_s"] += time.perf_counter() - t0
            if report.valid or attempt > MAX_REPLANS:
                break
            failed = ", ".join(f"{v['limit']} +{v['excess']:.2g}" for v in report.violations)
            self.progress(f"check failed ({failed}; margin with FoS {report.min_margin_with_fos:.2g});"
                          " re-planning with tightened margins")
            failed_rows = {v["limit"] for v in report.violations}
            if failed_rows & {"no_slip_+", "no_slip_-", "slip"} or report.min_margin_with_fos < 0:
                tightening += SLIP_TIGHTENING_STEP
            if failed_rows - {"no_slip_+", "no_slip_-", "slip"}:
                nlp_limits = _tighten(nlp_limits, report.violations)
        doc = build_document(task, patient, self.bed, limits, "optimal", sheet, knots,
                             (t, p_plan, q, qd, qa), report,
                             solve_time_s=timings["nlp_s"], iterations=sol.iterations,
                             pd=pd_plan, pa=pa_plan, jerk=jerk_plan)
        doc["summary"]["attempts"] = attempt
        if max_shift is not None:
            doc["summary"]["max_shift_m"] = max_shift
        doc["summary"]["solver_status"] = sol.status
        return PlanResult(doc, report, sol, attempt, timings)

    # ------------------------------------------------------------------ post-processing
    def joint_knots(self, sol: NLPSolution, patient: Patient, sheet) -> dict:
        """Joint states at the NLP's knots, through the model: ``q`` by the inverse
        kinematics, ``qdot = J pdot`` and ``qddot`` by the chain rule (no finite differences)."""
        pv = patient.vector()
        n = sol.x.shape[0]
        P, Pd, Pa = sol.x[:, 0:4].T, sol.x[:, 4:8].T, sol.x[:, 8:12].T
        tile = lambda v: np.tile(np.asarray(v)[:, None], (1, n))  # noqa: E731
        q = np.asarray(self.model.ik.map(n)(P, sol.beta1, tile(sheet), tile(pv))[0]).T
        out = self.stage.fn.map(n)(P, Pd, Pa, sol.beta1, tile(pv), np.zeros(n), tile(sheet),
                                   tile(limits_vector(Limits())))
        qd = np.asarray(out[2]).T
        qa = np.asarray(self._qacc.map(n)(P, Pd, Pa, sol.beta1, tile(pv))).T
        return {"t": sol.t, "p": sol.x[:, 0:4], "pdot": sol.x[:, 4:8], "pacc": sol.x[:, 8:12],
                "beta1": sol.beta1, "q": q, "qdot": qd, "qddot": qa}

    @staticmethod
    def planned_pose(sol: NLPSolution, profile: SmoothProfile, t: np.ndarray):
        """The NLP's pose (and its rate, acceleration and jerk) at the sample times: each
        ruckig segment is mapped linearly onto its NLP interval and the triple integrator
        evaluated exactly there."""
        h = sol.duration / (len(sol.t) - 1)
        idx = np.clip(np.searchsorted(profile.t_knots, t, side="right") - 1, 0, len(sol.jerk) - 1)
        seg = profile.t_knots[idx + 1] - profile.t_knots[idx]
        tau = (t - profile.t_knots[idx]) / np.where(seg > 0, seg, 1.0) * h
        tau = np.clip(tau, 0.0, h)
        X = sol.x[idx]
        j = sol.jerk[idx]
        p, pd, pa = triple_integrator_step(X[:, 0:4], X[:, 4:8], X[:, 8:12], j, tau[:, None])
        return p, pd, pa, j


TIGHTENABLE = ("theta_rate", "theta_acc", "gamma_rate", "gamma_acc", "phi_rate", "phi_acc",
               "phi_jerk", "com_speed", "com_acc")


def _limit_field(row: str) -> str | None:
    """The :class:`Limits` field behind a checker row name (``phi_acc+``, ``theta_rate_1-``,
    ``gamma2_acc`` ...), if it is a rate-type limit."""
    base = row.rstrip("+-").rstrip("_0123456789")
    base = base.replace("theta1", "theta").replace("theta2", "theta").replace(
        "gamma1", "gamma").replace("gamma2", "gamma")
    return base if base in TIGHTENABLE else None


def _tighten(limits: Limits, violations: list[dict]) -> Limits:
    """Lower the rate-type limits for a re-plan: each violated one by its measured excess
    (plus 1 %), and all of them by :data:`RATE_TIGHTENING` when another row failed."""
    factors = {n: RATE_TIGHTENING for n in TIGHTENABLE}
    for v in violations:
        f = _limit_field(v["limit"])
        if f is not None:
            factors[f] = min(factors[f], 1.0 / (1.0 + v["excess"] + 0.01))
    return limits.replace(**{n: getattr(limits, n) * factors[n] for n in TIGHTENABLE})

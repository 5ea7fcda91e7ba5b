"""Re-planning the rest of a task after a slip, from where the patient was stopped.

When the slip observer (:mod:`runtime.slip_observer`) detects a slip, the executor stops
(a controlled stop from the measured state), holds, and asks for a new plan of the rest of
the task from the held state with the friction estimated at the onset (at the onset the
capstan condition holds with equality: ``mu_est = |ln(T1/T2)| / (pi - alpha)``, (2.44)).

The held pose sits close to the true friction limit (the sheet slid until the capstan
condition held again), so the plan's factor of safety ``FoS`` cannot be demanded at the
first knot: with ``mu_est`` the start affords only

    FoS_start = mu_est (pi - alpha) / |ln(T1/T2)|                     (2.44)

at the held ``(alpha, beta1)``. The re-plan demands ``min(FoS, SHARE * FoS_start)`` along the
whole rest of the task (never less than :data:`MIN_REPLAN_FOS`; below it nothing is
re-planned and the bed stays stopped). Its goal, in order: the task's own goal; for a turn
whose goal the body cannot rest at with the estimate, the largest turn it allows — from
the held angle :data:`LARGEST_TURN_SHARE` of the way to the largest angle up to which the
body rests at every inclination (:meth:`planner.feasibility.RestChecks.static_turn_limit`:
static checks only, tens of milliseconds, not the planner's largest-angle search, whose
dozen solves would keep the patient waiting); for a turn, half-way from the held angle to
the goal (or to that largest angle); back to supine. A turn whose goal the body cannot
rest at (:meth:`planner.feasibility.RestChecks.goal_rest_rows`) is not solved; each other
candidate goes through the whole pipeline (NLP, smoothing, replay check), with
:data:`REST_INTERVALS` knots first and :data:`FALLBACK_INTERVALS` if that does not plan. A
plan is returned only VALID by the replay that :func:`runtime.supervisor.verify_plan` makes
of its document: its own check is that replay when :func:`replayed_as_verified` says so (the
same function on the same samples, patient, bed, limits, sheet and rows), else
:func:`~runtime.supervisor.verify_plan` replays it again.
The executor switches only to a :class:`ReplanResult`, which exists only for such a plan.

The work runs beside the control loop in a separate process (:class:`ReplanWorker`): a
CasADi solve holds the interpreter lock for tens of milliseconds at a time, longer than a
control tick; in another process it cannot delay a tick.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.errors import CradleError
from planner.model.statics import wrap_angle_of_contact
from planner.params import MIN_EXECUTION_FOS, PATIENT_RANGES
from planner.planfile import plan_objects
from planner.tasks import Task, start_of_measured

SHARE = 0.95
"""Fraction of the factor of safety the held start affords that a re-plan demands [-]."""
MIN_REPLAN_FOS = MIN_EXECUTION_FOS
"""Smallest factor of safety [-] a re-plan may demand; below it the bed stays stopped
(the executor's minimum, :data:`planner.params.MIN_EXECUTION_FOS`)."""
MIN_PROGRESS_DEG = 3.0
"""A smaller turn is tried only if it turns at least this much further [deg]."""
LARGEST_TURN_SHARE = 0.9
"""The largest turn a re-plan tries goes this fraction of the way from the held angle to
the static turn limit [-] (its goal must be reached at rest, and the NLP needs room to
slow down before the limit). Measured on the poses held after a slip at 35 % of the
planned friction, 9 runs (90/100/110 % size, seeds 0-2), the 30-degree turn: the limit
28.0-28.5 deg; at the limit itself no run planned (IPOPT's iteration cap, 3.4-3.9 s each);
at 0.95 all planned, 3 of 9 in a second attempt; at 0.9 all in one attempt (0.38-0.42 s),
25.6-26.1 deg, against 15.8-16.5 deg for half-way."""
REST_INTERVALS = 20
"""Knot intervals of the NLP a re-plan solves first (the planner's own are 30,
:data:`planner.knots.DEFAULT_INTERVALS`), smoothed through at least 100 segments
(:mod:`planner.refine`). Measured side by side in session 25 (one process, compiled NLPs,
one BLAS thread, the fastest of three) on 13 re-plans of the default 30-degree turn: held
mid-turn with the planned friction, and held after a slip at 50 % and 35 % of the planned
friction on the virtual bed (the demo's noise, latency and push; patient 90/100/110 % x
seeds 0-1): every one VALID in one attempt at 20 and at 30 knots (since the clearance
reserve, :func:`planner.strategies.optimal.clearance_reserve`: before it three of the six
at 35 % took a second attempt at 30 knots, 0.21-0.23 s), 20 knots median 0.084 s (max
0.095) against 30 knots' 0.105 s (max 0.115), the rest's duration 0.0-0.7 % longer.
A candidate that does not plan with them is planned again with :data:`FALLBACK_INTERVALS`
(unless its goal cannot be rested at, which no knot count changes)."""
FALLBACK_INTERVALS = 100
"""Knot intervals of the NLP a candidate is solved with when :data:`REST_INTERVALS` did not
plan it."""

_PLANNERS: dict = {}


class ReplanRefused(CradleError):
    """Nothing can be re-planned from the held state; ``reason`` says why."""

    exit_code = 5

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"no re-plan after the slip: {reason}",
                         hint="the bed holds; plan the rest by hand (cradle plan --from-log)")

    def __reduce__(self):
        return (ReplanRefused, (self.reason,))


@dataclass(frozen=True)
class ReplanRequest:
    """What a re-plan needs: the running plan's document ``doc`` (task, patient, bed,
    limits), the held pose ``p`` [m, m, rad, rad] and joints ``q`` [rad] in the plan's
    frame, and the friction ``mu_estimate`` [-] to plan with: the one estimated at the onset
    as the model's own tensions see it (:func:`runtime.slip_observer.friction_for_the_model`);
    ``mu_observed`` [-]: the observer's estimate, where it is higher (the note names both)."""

    doc: dict
    p: tuple[float, float, float, float]
    q: tuple[float, float, float, float]
    mu_estimate: float
    mu_observed: float | None = None


@dataclass(frozen=True)
class ReliefRequest(ReplanRequest):
    """Where to relieve to after a slip's stop, from the same held state as a
    :class:`ReplanRequest`, worked out in the worker (not in the control loop: the model's
    solves took 0.15 to 1.1 s there, beyond the motor controller's 100 ms watchdog)."""


@dataclass(frozen=True)
class ReliefMove:
    """The answer to a :class:`ReliefRequest`: the relief path's times ``t`` (n,) [s], poses
    ``p`` (n, 4) and the model's joint increments ``dq`` (n, 4) [rad] along it from the
    held joints (:func:`relief_path`); all three None when no move is made (``note`` says
    why: the held pose has the margin already, or the model cannot say where the body
    hangs), and the re-plan starts from the held pose."""

    t: tuple | None
    p: tuple | None
    dq: tuple | None
    note: str

    @property
    def moves(self) -> bool:
        return self.t is not None


RELIEF_MIN_S = 1.0
"""Shortest relief move [s] (:func:`relief_path`)."""
RELIEF_SAMPLES = 51
"""Samples of the relief path (:func:`relief_path`)."""


def relief_path(model, p_from, p_to, q_from, patient, limits):
    """The relief move from the held pose ``p_from`` to ``p_to`` with the joints ``q_from``
    [rad] there: a smooth step ``3 s^2 - 2 s^3`` of the pose over at least
    :data:`RELIEF_MIN_S` and at half the comfort rate of the inclination, and the joints
    along it by the inverse kinematics on the sheet state of ``p_from`` and ``q_from``
    (every pose's beta1 in one vectorised solve). Returns ``(t (n,) [s], p (n, 4),
    dq (n, 4) [rad])``, ``dq`` the increments from the first sample."""
    p_from, p_to = np.asarray(p_from, float), np.asarray(p_to, float)
    dphi = abs(float(p_to[2] - p_from[2]))
    duration = max(RELIEF_MIN_S, 2.0 * dphi / limits.phi_rate)
    tau = np.linspace(0.0, 1.0, RELIEF_SAMPLES)
    s = 3 * tau ** 2 - 2 * tau ** 3
    p = p_from + s[:, None] * (p_to - p_from)
    pv = patient.vector()
    betas = np.asarray(model.solve_beta1(p[:, 2], p[:, 3], pv)).ravel()
    sheet = np.asarray(model.sheet_fn(p[0], betas[0], np.asarray(q_from, float), pv)).ravel()
    q = np.array([model.inverse_kinematics(pk, sheet, pv, beta1=b) for pk, b in zip(p, betas)])
    return duration * tau, p, q - q[0]


_RELIEF_MODELS: dict = {}


def _relief_model(bed):
    """The model a relief move is worked out with in this process: the warmed worker's
    planner's, else one built for ``bed`` on first use (with its forward model: both ready
    before the relief request when the worker was told at the slip's detection)."""
    from planner.model.forward import shared_forward_model
    from planner.model.functions import BedModel

    with _BUILDING.setdefault("relief", threading.Lock()):
        warmed = _PLANNERS.get((bed, REST_INTERVALS))
        model = warmed.model if warmed is not None else _RELIEF_MODELS.get(bed)
        if model is None:
            _RELIEF_MODELS.clear()
            model = _RELIEF_MODELS[bed] = BedModel(bed)
        shared_forward_model(model)
    return model


def _model_friction_note(request: ReplanRequest) -> str:
    """Words for a friction to plan with below the observer's estimate (where the model's
    tensions needed less than the tracker's geometry where the patient slipped); empty
    otherwise."""
    seen = request.mu_observed
    if seen is None or not seen > request.mu_estimate:
        return ""
    return (f" (what the model's tensions needed where the patient slipped; the tracker's "
            f"geometry estimated {seen:.3f})")


def relief_move(request: ReliefRequest, forward=None) -> ReliefMove:
    """Answer a :class:`ReliefRequest`: the target of :func:`relief_target` (with the
    estimated friction and the plan's factor of safety, from the model's pose for the held
    joints, :func:`planner.tasks.start_of_measured`) and its :func:`relief_path`."""
    from planner.model.forward import shared_forward_model

    patient, bed, limits = plan_objects(request.doc)
    patient = dataclasses.replace(patient, mu=float(request.mu_estimate))
    model = forward.model if forward is not None and forward.model.bed == bed else None
    if model is None:
        model = _relief_model(bed)
    try:
        p_model = start_of_measured(request.p, request.q, patient, model, "held after a slip",
                                    forward or shared_forward_model(model)).p
        target = relief_target(model, request.p, p_model, patient, limits,
                               limits.factor_of_safety)
        if target is None:
            return ReliefMove(None, None, None, "the held pose has the margin: no relief move")
        t, p, dq = relief_path(model, request.p, target, request.q, patient, limits)
    except CradleError as exc:
        return ReliefMove(None, None, None, f"no relief move ({exc.one_line()})")
    return ReliefMove(tuple(t), tuple(map(tuple, p)), tuple(map(tuple, dq)), "relief move")


@dataclass(frozen=True)
class ReplanResult:
    """A verified plan of the rest of the task: ``doc`` (a plan document), ``goal`` (what it
    reaches: ``task``, ``largest turn``, ``smaller turn`` or ``supine``), ``factor_of_safety`` [-] it demands,
    ``note`` (one line for the operator), ``solve_s`` (its wall time in the worker [s]);
    ``timings`` [s]: ``start_s`` (the held state through the model), ``plan_s`` (each
    candidate's NLP, smoothing and check, in order, one per knot count tried: ``knots``
    [-] the NLP's intervals of each), ``verify_s`` (the replay of
    :func:`runtime.supervisor.verify_plan`, 0 when the plan's check was that replay);
    ``timings["verified_by"]`` says which replay verified it."""

    doc: dict
    goal: str
    factor_of_safety: float
    note: str
    solve_s: float
    timings: dict = dataclasses.field(default_factory=dict)


def start_factor_of_safety(model, p, patient, mu_estimate: float) -> float:
    """``FoS_start = mu_est (pi - alpha) / |ln(T1/T2)|`` at rest at ``p`` (2.44) [-]: the
    factor of safety the pose affords with the estimated friction (inf with no tension
    ratio)."""
    stat = model.statics(p[2], p[3], patient)
    lr = abs(float(stat.log_ratio))
    return math.inf if lr == 0 else mu_estimate * float(wrap_angle_of_contact(p[3])) / lr


def use_planner(planner) -> None:
    """Plan with ``planner`` (a :class:`planner.planning.Planner`) for its bed and knot
    count in this process, instead of building one (a notebook's or a test's planner)."""
    for key in [k for k in _PLANNERS if k[0] != planner.bed]:
        del _PLANNERS[key]
    _PLANNERS[(planner.bed, planner.n_intervals)] = planner


RELIEF_MAX_PHI = math.radians(6.0)
"""Largest change of the inclination a relief move may make [rad]."""
RELIEF_MAX_ALPHA = math.radians(10.0)
"""Largest change of the sheet angle a relief move may make [rad]."""
RELIEF_MARGIN = 0.003
"""Margin [-] (with the estimated friction and the plan's FoS) a relief move aims above zero."""
RELIEF_ALPHA_WEIGHT = 0.25
"""Cost of a radian of sheet angle against one of inclination in the relief step [-]: the
sheet angle is the cheaper way (the body does not turn)."""
RELIEF_ITERATIONS = 8


def relief_target(model, p_meas, p_model, patient, limits, fos: float):
    """Where to move, from the held pose, before re-planning: the nearest ``(phi, alpha)``
    (inclination weighted 1, sheet angle :data:`RELIEF_ALPHA_WEIGHT`) at which the no-slip
    margin with ``patient.mu`` (the estimate) and the factor of safety ``fos`` (2.44),
    evaluated at the measured pose ``p_meas``, is :data:`RELIEF_MARGIN` above what the
    model's pose for the held joints ``p_model`` lacks against the measured one (so that
    the re-plan, which starts at the model's pose, finds the margin there too): "less tilt,
    more wrap". Gauss-Newton steps on the statics (:meth:`BedModel.statics`), each change
    bounded by :data:`RELIEF_MAX_PHI`, :data:`RELIEF_MAX_ALPHA`, the sheet angle kept in
    ``[alpha_min, alpha_max]``; the height follows the hang height of the new inclination
    (:func:`planner.tasks.hang_height`). Returns the target pose ``(x, y, phi, alpha)``, or
    None when the held pose already has the margin."""
    from planner.tasks import hang_height

    mu_eff = patient.mu / fos

    def margins(phi, alpha) -> np.ndarray:   # at several poses in one vectorised solve
        return np.asarray(model.statics(np.asarray(phi, float), np.asarray(alpha, float),
                                        patient, mu_eff=mu_eff).margin, float).ravel()

    def margin(phi, alpha) -> float:
        return float(margins([phi], [alpha])[0])

    p_meas = np.asarray(p_meas, float)
    m_meas, m_model = margins([p_meas[2], p_model[2]], [p_meas[3], p_model[3]])
    offset = max(0.0, m_meas - m_model)
    goal = RELIEF_MARGIN + offset
    phi, alpha = float(p_meas[2]), float(p_meas[3])
    if margin(phi, alpha) >= goal:
        return None
    w = np.array([1.0, 1.0 / RELIEF_ALPHA_WEIGHT])    # inverse weights
    h = 1e-5
    lo = np.array([p_meas[2] - RELIEF_MAX_PHI, max(limits.alpha_min, p_meas[3] - RELIEF_MAX_ALPHA)])
    hi = np.array([p_meas[2] + RELIEF_MAX_PHI, min(limits.alpha_max, p_meas[3] + RELIEF_MAX_ALPHA)])
    z = np.array([phi, alpha])
    for _ in range(RELIEF_ITERATIONS):
        # the margin and its central differences: five poses, one solve (the executor asks
        # for this while it holds the bed: it must not hold up the control loop)
        m0, pp, pm, ap, am = margins([z[0], z[0] + h, z[0] - h, z[0], z[0]],
                                     [z[1], z[1], z[1], z[1] + h, z[1] - h])
        if m0 >= goal:
            break
        grad = np.array([(pp - pm) / (2 * h), (ap - am) / (2 * h)])
        denom = float(grad @ (w * grad))
        if denom <= 0:
            break
        z = np.clip(z + (goal - m0 + 1e-4) * w * grad / denom, lo, hi)
    y = p_meas[1] + hang_height(patient, model.bed, limits, z[0]) - \
        hang_height(patient, model.bed, limits, p_meas[2])
    return np.array([p_meas[0], y, z[0], z[1]])


def replayed_as_verified(res, patient, bed, limits) -> bool:
    """Whether the plan ``res`` (a :class:`planner.plan.Plan` that passed its check) was
    replayed exactly as :func:`runtime.supervisor.verify_plan` would replay its document, so
    that a second replay would repeat the same computation on the same data: its check
    (:func:`planner.checker.check_samples`) judged the document's own samples (the document
    holds the very arrays the check replayed, and the check's report), with the patient,
    bed and limits that the document reads back as (``plan_objects``), its sheet state,
    and the rows :func:`planner.checker.check_document` judges (none skipped that it
    judges). Then the verdict is the check's, VALID; otherwise the caller replays."""
    from planner.checker import document_rows_skip

    doc = res.doc
    return bool(res.report.valid and doc["summary"]["valid"]
                and doc["samples"]["p_replayed"] is res.report.p_replayed
                and plan_objects(doc) == (patient, bed, limits)
                and res.report.rows_skipped == document_rows_skip(doc))


def compile_ahead(bed, progress=None) -> dict:
    """Compile, into the cache, the NLPs a re-plan for ``bed`` solves (:data:`REST_INTERVALS`
    and :data:`FALLBACK_INTERVALS` knots; :mod:`planner.nlp_codegen`) unless they are there
    already, so that the re-planning process finds them (it never compiles: :func:`_planner`).
    Called before a motion starts, the bed at rest: on a new installation or after an
    update of the model, the re-plans would otherwise solve the interpreted NLP (measured
    side by side, CPU medians of three, on the four re-plans of ``make bench``: 0.79-0.99 s
    interpreted, 0.59-0.85 s compiled). Returns ``{knots: how the NLP was got}`` (empty when
    code generation is off)."""
    from planner.nlp import RepositioningNLP
    from planner.nlp_codegen import codegen_default

    if not codegen_default():
        return {}
    key = (bed, REST_INTERVALS, FALLBACK_INTERVALS)
    if key in _COMPILED_AHEAD:         # once per process (a schedule's every motion)
        return dict(_COMPILED_AHEAD[key])
    say = progress or (lambda msg: None)
    out = {}
    for n in (REST_INTERVALS, FALLBACK_INTERVALS):
        nlp = RepositioningNLP(bed, n, compiled=True,
                               progress=lambda msg: say(f"{msg} (for a re-plan after a slip)"))
        out[n] = nlp.codegen_status
    if all(v in ("cache", "compiled") for v in out.values()):
        _COMPILED_AHEAD[key] = dict(out)
    return out


_COMPILED_AHEAD: dict = {}


def _planner(bed, n_intervals: int = REST_INTERVALS):
    """The planner of this process for ``bed`` with ``n_intervals`` knot intervals, built on
    first use (its NLP too); planners of another bed are dropped. Its NLP is the compiled
    one only if that is already in the cache (:mod:`planner.nlp_codegen`), else the
    interpreted one: a re-plan never waits for a compile (on a fresh machine, or after a
    change of the model's sources, compiling the NLP took longer than the bed's
    :data:`runtime.executor.REPLAN_TIMEOUT_S`, and the first slip's re-plan was refused)."""
    from planner.nlp_codegen import codegen_default
    from planner.planning import Planner

    key = (bed, int(n_intervals))
    with _BUILDING.setdefault(key, threading.Lock()):    # once, by the warm-up or a request
        if key not in _PLANNERS:
            for other in [k for k in _PLANNERS if k[0] != bed]:
                del _PLANNERS[other]
            _PLANNERS[key] = Planner(bed, n_intervals=key[1],
                                     compiled="cached" if codegen_default() else False)
        planner = _PLANNERS[key]
        _ = planner.nlp    # built here (at the worker's warm-up), not during a re-plan
    return planner


_BUILDING: dict = {}
"""A lock per planner of :func:`_planner` (and one for the relief's model): the worker's
warm-up thread and a request build each once (:func:`serve`)."""


def plan_rest(request: ReplanRequest, rest_intervals: int = REST_INTERVALS,
              warm_start: bool = False) -> ReplanResult:
    """Plan the rest of ``request.doc``'s task from the held state (the module docstring),
    with ``rest_intervals`` knot intervals first; ``warm_start``: each NLP solve starts
    from the running plan's rest (its knots, :func:`planner.guess.remainder_guess`) instead
    of the minimum-jerk guess (measured: no fewer IPOPT iterations, often more; `make
    bench`'s re-plan lines). Raises :class:`ReplanRefused` when nothing can be planned."""
    from planner.feasibility import PlanInfeasible
    from planner.strategies.optimal import plan_optimal

    from .supervisor import PlanRefused, verify_plan

    t0 = time.perf_counter()
    patient, bed, limits = plan_objects(request.doc)
    task = Task.from_dict(request.doc["task"])
    if not (math.isfinite(request.mu_estimate) and request.mu_estimate > 0):
        raise ReplanRefused(f"no usable friction estimate ({request.mu_estimate!r})")
    lowest = PATIENT_RANGES["mu"][0]
    if request.mu_estimate < lowest:
        # refused by name: the plan's patient would be refused as implausible, which read
        # "re-planning failed: ParameterError ... (a mistyped value?)" (a slip at 15 % of
        # the planned friction, now detected: the raw step test)
        raise ReplanRefused(f"the friction estimated at the onset, mu = "
                            f"{request.mu_estimate:.3f}, is below any plausible patient's "
                            f"({lowest:g}): nothing is planned with it")
    planner = _planner(bed, rest_intervals)      # its model, forward model and rest checks
    patient = dataclasses.replace(patient, mu=float(request.mu_estimate))
    start = start_of_measured(request.p, request.q, patient, planner.model, "held after a slip",
                              planner.forward)
    timings: dict = {"start_s": time.perf_counter() - t0, "plan_s": []}
    fos_start = start_factor_of_safety(planner.model, start.p, patient, request.mu_estimate)
    fos = min(limits.factor_of_safety, SHARE * fos_start)
    if fos < MIN_REPLAN_FOS:
        raise ReplanRefused(f"the held pose affords a factor of safety of {fos_start:.2f} with "
                            f"mu = {request.mu_estimate:.3f} (at least {MIN_REPLAN_FOS:g} needed)")
    limits = limits.replace(factor_of_safety=fos)
    side = task.side
    phi = start.p[2]
    candidates = [("task", dataclasses.replace(task, start=start))]
    goal_rests: dict = {}      # the task's own goal checked once (the loop below reuses it)
    if task.kind in ("turn", "recenter+turn"):
        progress = math.radians(MIN_PROGRESS_DEG)
        reach = task.angle
        goal_rests[task.angle] = planner.rest.goal_rest_rows(candidates[0][1], patient, limits,
                                                             task.angle)
        if not goal_rests[task.angle][0]:
            # the largest turn the estimate allows (static checks only)
            reach = min(task.angle, planner.rest.static_turn_limit(candidates[0][1], patient,
                                                                   limits))
            largest = abs(phi) + LARGEST_TURN_SHARE * (reach - abs(phi))
            if largest - abs(phi) > progress:
                candidates.append(("largest turn",
                                   dataclasses.replace(task, angle=largest, start=start)))
        mid = 0.5 * (abs(phi) + reach)
        if mid - abs(phi) > progress:
            candidates.append(("smaller turn", dataclasses.replace(task, angle=mid, start=start)))
    if task.kind != "supine" and abs(phi) > math.radians(1.0):
        candidates.append(("supine", Task("supine", "left" if phi > 0 else "right",
                                          min(abs(phi), math.radians(80)), start=start)))
    tried: list[str] = []
    guess_from = request.doc.get("knots") if warm_start else None
    timings["knots"] = []
    for goal, t in candidates:
        if t.kind in ("turn", "recenter+turn"):     # a goal it cannot rest at: no solve
            ok, rows = goal_rests.get(t.angle) or planner.rest.goal_rest_rows(t, patient, limits,
                                                                             t.angle)
            if not ok:
                tried.append(f"{goal}: "
                             + str(PlanInfeasible(f"{t.kind} by {math.degrees(t.angle):.1f} deg",
                                                  rows)))
                continue
        res, why = None, ""
        for n in dict.fromkeys((rest_intervals, FALLBACK_INTERVALS)):   # fewer knots first
            t1 = time.perf_counter()
            pl = _planner(bed, n)      # the fallback's planner built only if needed
            try:
                res = plan_optimal(pl.context.for_task(t), t, patient, limits, search=False,
                                   guess_from=guess_from)
            except PlanInfeasible as exc:
                res, why = None, f"{goal}: {exc}"
            finally:
                timings["plan_s"].append(time.perf_counter() - t1)
                timings["knots"].append(pl.n_intervals)
            if res is not None and not res.summary["valid"]:
                res, why = None, f"{goal}: the plan failed its check"
            if res is not None:
                break
        if res is None:
            tried.append(why)
            continue
        doc = res.doc
        t1 = time.perf_counter()
        if replayed_as_verified(res, patient, bed, limits):
            timings["verified_by"] = "the plan's check"
        else:
            timings["verified_by"] = "verify_plan"
            try:
                verify_plan(doc, planner.model)
            except PlanRefused as exc:
                tried.append(f"{goal}: {exc}")
                continue
        what = {"task": f"the {task.kind}",
                "largest turn": f"the largest turn the estimate allows, "
                                f"{math.degrees(t.angle):.1f} deg",
                "smaller turn": f"a smaller turn, {math.degrees(t.angle):.1f} deg",
                "supine": "back to supine"}[goal]
        note = (f"re-planned {what} from the held pose with mu = {request.mu_estimate:.3f}"
                f"{_model_friction_note(request)} and a factor of safety of {fos:.2f} ({side}; "
                f"{res.summary['duration_s']:.1f} s)")
        timings["verify_s"] = time.perf_counter() - t1
        return ReplanResult(doc, goal, fos, note, time.perf_counter() - t0, timings)
    raise ReplanRefused("; ".join(tried) or "nothing to plan")


class ReplanWorker:
    """Runs :func:`plan_rest` in a separate Python process (``python -m runtime.replan``:
    nothing of the control loop's state is shared, and no ``__main__`` guard is needed of
    the caller), talking pickles over its standard input and output. :meth:`start` starts it
    ahead of need (``bed``: and builds the planners there, :data:`REST_INTERVALS` and
    :data:`FALLBACK_INTERVALS` knots); :meth:`submit` asks; :meth:`poll`
    answers without waiting (a reader thread waits on the pipe, outside the interpreter
    lock). Neither ever waits for the worker: a writer thread puts each message into the
    pipe. The worker reads its next message only when it has finished the one before, and a
    request (it carries the whole plan) is larger than the pipe's buffer, so a write from
    the control loop waited for as long as the worker was busy (measured on the serial bed,
    a slip 2.5 s into the turn while the worker, at its lower priority, still built its
    planners: one tick 4.1 s late, the motor controller's 100 ms watchdog tripped, and the
    bed stopped instead of re-planning)."""

    def __init__(self, niceness: int = 0):
        """``niceness``: how much lower the worker's scheduling priority is than this
        process's (:data:`WORKER_NICENESS` on the serial bed)."""
        self.niceness = int(niceness)
        self._proc: subprocess.Popen | None = None
        self._answers: queue.Queue = queue.Queue()
        self._outbox: queue.Queue = queue.Queue()
        self._pending = False

    def start(self, bed=None) -> None:
        if self._proc is not None:
            return
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
        env[PARENT_ENV] = str(os.getpid())
        self._proc = subprocess.Popen([sys.executable, "-m", "runtime.replan",
                                       str(self.niceness)], env=env,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL)
        # this process's queues: what an earlier, closed process's threads put or left in
        # theirs ("the re-planning process ended", the None that ended its writer) is not read
        self._answers, self._outbox = queue.Queue(), queue.Queue()
        threading.Thread(target=self._read, args=(self._proc.stdout, self._answers),
                         daemon=True).start()
        threading.Thread(target=self._write, args=(self._proc.stdin, self._outbox,
                                                   self._answers), daemon=True).start()
        if bed is not None:
            self._send(("warm", bed))

    def prepare_relief(self, bed) -> None:
        """Start the worker if need be and have it build what a relief move for ``bed``
        needs (the model and its forward model; not the planners), so that the relief
        request after the stop is answered at once: called when a slip is detected."""
        self.start()
        self._send(("warm-relief", bed))

    def _send(self, message) -> None:
        """Queue ``message`` for the writer thread (:meth:`_write`): never waits."""
        assert self._proc is not None
        self._outbox.put(message)

    def _write(self, stream, outbox: queue.Queue, answers: queue.Queue) -> None:
        """The writer thread: each queued message, pickled, into the worker's standard
        input, in order, for as long as it takes; None ends it (and closes the pipe). A
        broken pipe (the worker died) is the refusal of what is pending."""
        from .operator_stop import leave_signals_to_the_main_thread

        leave_signals_to_the_main_thread()
        try:
            while (message := outbox.get()) is not None:
                write_message(stream, message)
        except (OSError, ValueError) as exc:   # ValueError: the pipe closed meanwhile
            answers.put(ReplanRefused(f"the re-planning process failed: {exc}"))
        finally:
            try:
                stream.close()
            except OSError:
                pass

    def _read(self, stream, answers: queue.Queue) -> None:
        from .operator_stop import leave_signals_to_the_main_thread

        leave_signals_to_the_main_thread()
        try:
            for answer in read_messages(stream):
                answers.put(answer)
        except Exception as exc:   # a broken pipe: the worker died
            answers.put(ReplanRefused(f"the re-planning process failed: {exc}"))
        answers.put(ReplanRefused("the re-planning process ended"))

    def submit(self, request: ReplanRequest | ReliefRequest) -> None:
        """Ask for a re-plan (a :class:`ReplanRequest`) or a relief move (a
        :class:`ReliefRequest`); :meth:`poll` gives the answer."""
        self.start()
        self._pending = True
        self._send(("relief" if isinstance(request, ReliefRequest) else "plan", request))

    @property
    def pending(self) -> bool:
        return self._pending

    @property
    def running(self) -> bool:
        """Whether the worker process is there (started and not closed)."""
        return self._proc is not None and self._proc.poll() is None

    def poll(self) -> ReplanResult | ReliefMove | ReplanRefused | None:
        """The answer to the last request once it is there (a result or the refusal),
        else None."""
        while self._pending:
            try:
                answer = self._answers.get_nowait()
            except queue.Empty:
                return None
            if answer == "warm":
                continue
            self._pending = False
            return answer
        return None

    def close(self) -> None:
        if self._proc is not None:
            proc, self._proc = self._proc, None
            self._outbox.put(None)        # the writer closes the pipe after what is queued
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


WORKER_NICENESS = 10
"""How much lower than the control loop's the re-planning process's scheduling priority is
on the serial bed (``nice``; :func:`runtime.serial_bed.execute_on_serial`): its solves take
a core for seconds (building the interpreted NLPs at its warm-up: about 8 s of CPU), and on
two cores beside a real-time control loop and the devices nothing of it may come first.
When the loop waits between its ticks the worker has the core all the same. The virtual
bed's loop runs in simulated time, as fast as it can: there the worker keeps the loop's
priority (lower, it would only wait longer behind a busy loop)."""


def lower_priority(niceness: int = WORKER_NICENESS) -> int:
    """Lower this process's scheduling priority by ``niceness`` (``os.nice``); the new
    niceness (unchanged where the system refuses)."""
    try:
        return os.nice(niceness)
    except OSError:
        return os.nice(0)


PARENT_ENV = "CRADLE_REPLAN_PARENT"
"""Environment variable: the pid of the process a re-planning worker serves."""


def end_with_parent(parent: int | None) -> None:
    """End this process as soon as the process ``parent`` (a pid) is gone. A worker whose
    executor was killed (SIGKILL, a crash) would otherwise build or solve on, orphaned, at
    full speed on one of the two cores beside the next run's control loop (measured in
    ``tests/runtime/test_serial_bed.py``: an orphan at 83-97 % CPU for more than 12 s after
    its executor was killed, while the next test's executor missed the controller's 100 ms
    watchdog). Linux: the kernel sends SIGTERM when the parent ends
    (``prctl(PR_SET_PDEATHSIG)``); elsewhere, or in addition, a thread checks every 0.2 s
    that the parent is still this process's parent. The kernel's signal follows the thread
    that started the worker, not its process: :meth:`ReplanWorker.start` belongs in a thread
    that lives as long as the worker is needed (the executors start it from the main thread);
    from a thread that ends earlier the worker would end with it (its requests are then
    refused, "the re-planning process ended": the bed stays stopped, as when it fails)."""
    if not parent:
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)        # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:       # gone already, before the line above took effect
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


_END = object()
"""What :func:`_read_messages` queues when the worker's input has ended."""


def read_messages(stream):
    """The messages of ``stream`` (:func:`write_message`'s), one by one, until it ends."""
    while True:
        head = stream.read(8)
        if len(head) < 8:
            return
        yield pickle.loads(stream.read(int.from_bytes(head, "little")))


def write_message(stream, message) -> None:
    """``message`` into ``stream`` as the worker's pipes carry it: its pickle's length (8
    bytes, little-endian), the pickle; flushed."""
    data = pickle.dumps(message)
    stream.write(len(data).to_bytes(8, "little") + data)
    stream.flush()


def _read_messages(stdin, inbox: queue.Queue) -> None:
    """The worker's reader thread: each message of ``stdin`` into ``inbox``, then
    :data:`_END` when the input ends (or cannot be read)."""
    try:
        for message in read_messages(stdin):
            inbox.put(message)
    except Exception:      # a broken pipe or a torn message: as the end of the input
        pass
    inbox.put(_END)


def warm_steps(kind: str, bed) -> list:
    """The warm-up a ``("warm", bed)`` or ``("warm-relief", bed)`` message asks for, as
    steps the worker takes one at a time (:func:`serve`): the relief's model first (what a
    slip needs first, and cheap), then the planners a re-plan solves
    (:data:`REST_INTERVALS`, then :data:`FALLBACK_INTERVALS` knots)."""
    steps = [lambda: _relief_model(bed)]
    if kind == "warm":
        steps += [lambda: _planner(bed, REST_INTERVALS), lambda: _planner(bed, FALLBACK_INTERVALS)]
    return steps


def serve(stdin=None, stdout=None, niceness: int = 0) -> None:
    """The worker's loop (``python -m runtime.replan``): read a length-prefixed pickle
    ``("warm", bed)``, ``("warm-relief", bed)``, ``("relief", ReliefRequest)`` or
    ``("plan", ReplanRequest)``, answer a :class:`ReliefMove` or a :class:`ReplanResult` /
    :class:`ReplanRefused` to each request and ``"warm"`` once a warm-up asked for is done,
    until the input ends (or the process that started it ends: :func:`end_with_parent`,
    ``$CRADLE_REPLAN_PARENT``).

    The warm-up (:func:`warm_steps`) runs in a thread of its own, the requests in this one
    (a reader thread takes the messages from the pipe): a request is answered at once, the
    warm-up going on beside it, and what both need is built once (:func:`_planner`'s
    lock). Before, the messages were taken in order: a relief asked for after a slip waited
    behind the warm-up of both planners. Measured on the serial bed with the interpreted NLP
    (``CRADLE_NLP_CODEGEN=0``, as with no C compiler; the worker at its lower priority), a
    slip 2.5 s into the turn at 35 % of the planned friction: the bed held 22 s for the
    relief's answer, 58 s under a load of 4 (the test's limit is 60 s); a relief move worked
    out while the 100-knot planner is built beside it takes 0.04-0.07 s (0.03 s alone)."""
    stdin = stdin or sys.stdin.buffer
    stdout = stdout or sys.stdout.buffer
    parent = os.environ.get(PARENT_ENV, "")
    end_with_parent(int(parent) if parent.isdigit() else None)
    if niceness:
        lower_priority(niceness)
    inbox: queue.Queue = queue.Queue()
    threading.Thread(target=_read_messages, args=(stdin, inbox), daemon=True,
                     name="requests").start()
    writing = threading.Lock()     # one answer at a time into the pipe

    def send(answer) -> None:
        with writing:
            write_message(stdout, answer)

    def warm_up(steps) -> None:
        for step in steps:
            try:
                step()
            except Exception:     # what fails here fails again, reported, in the request
                pass
        send("warm")

    while (message := inbox.get()) is not _END:
        kind, payload = message
        if kind in ("warm", "warm-relief"):
            threading.Thread(target=warm_up, args=(warm_steps(kind, payload),), daemon=True,
                             name="warm-up").start()
            continue
        answer: object
        try:
            answer = relief_move(payload) if kind == "relief" else plan_rest(payload)
        except ReplanRefused as exc:
            answer = exc
        except Exception as exc:     # reported, not raised: the bed keeps holding
            answer = ReplanRefused(f"re-planning failed: {type(exc).__name__}: {exc}")
        send(answer)


def as_tuple4(v) -> tuple[float, float, float, float]:
    """Four floats (a pose or joint vector for a :class:`ReplanRequest`)."""
    a = np.asarray(v, float).ravel()
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]))


if __name__ == "__main__":    # the classes pickled must be runtime.replan's, not __main__'s
    from runtime.replan import serve as _serve

    _serve(niceness=int(sys.argv[1]) if len(sys.argv) > 1 else 0)

"""The optimal strategy: a minimum-time NLP under every limit, smoothed, checked, re-planned.

    task -> start/goal (PlanContext.spec) -> NLP (planner.nlp) -> joint knots through the
    model -> ruckig chain (planner.smoothing) -> replay check (planner.checker) -> document

The smoothed profile is played uniformly slower by the time scale ``s >= 1`` of
:func:`time_scale` (the model is quasi-static: slowing keeps the path and every pose-only
row, and divides rates by ``s``, accelerations by ``s^2``, jerks by ``s^3``), so ruckig's
overshoot between knots never exceeds a rate-type limit. If the smoothed plan fails its
check on a model row (slip, no-slip margin, a pose row), the NLP is solved again with
tightened margins (an extra no-slip margin of :data:`SLIP_TIGHTENING_STEP` if the margin
failed, the rate-type limits lowered by :func:`tighten`, by a bounded factor, if another
row failed), at most :data:`MAX_REPLANS` times and only while the check improves
(:data:`REPLAN_PROGRESS`). A motion that crosses the fold of the
equilibrium (:mod:`planner.guess`), or that the forward model does not follow
(:data:`GENUINE_ROWS`), is not re-planned. A plan is never returned failing its check:
an infeasible request raises :class:`planner.feasibility.PlanInfeasible` naming the
binding limits and, for a turn, the largest angle that the whole pipeline plans valid
under the request's own limits (:func:`largest_turn`; never the tightened ones).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..checker import check_samples
from ..constraints import JointBox, limits_vector, planning_limits
from ..document import build_document
from ..errors import WorkspaceError
from ..feasibility import (
    ANGLE_SEARCH_TOL,
    VERIFY_BACKOFF_FACTOR,
    PlanInfeasible,
    binding_rows,
    confirm_largest_turn,
    largest_nlp_turn,
)
from ..fold import FOLD_NODES, NO_FOLD, ceiling_and_folds
from ..guess import fold_sign, initial_guess, remainder_guess
from ..model.functions import mapped
from ..nlp import NLPSolution, Weights, triple_integrator_step
from ..params import Limits, Patient
from ..refine import refined, refinement, time_scaled
from ..smoothing import (
    CONTROL_RATE_HZ,
    SmoothingError,
    SmoothProfile,
    knot_stretch_factors,
    smooth,
    stretch_of,
)
from ..tasks import LIFT_CLEARANCE_FACTOR, Task
from . import PlanContext, PlanResult

SMOOTHING_CHOICE = 1e-6
"""The profile through the NLP's knots alone is kept instead of the one through its refined
motion (:mod:`planner.refine`) only when it needs a time scale smaller by more than this
fraction [-] (mirror-image requests choose alike). Why both are tried: between knots the
refined motion is the NLP's exactly, but the NLP bounds the joint rates at its knots only,
and a sub-knot may sit just above a limit, where ruckig is given a target it must clip;
measured, the re-plan of the largest turn after a slip at 35 % of the planned friction (a
sheet without kinetic drop, patient 10 % smaller, seed 0): a theta1 rate of 1.002 times its
limit between two knots, the refined profile capped at the time scale 1.5 and 11 times the
allowed deviation from the plan in each of three NLP solves (then 100 knots, 2.2 s in all),
against 1.11 and valid at once through the knots alone (0.30 s)."""
MAX_REPLANS = 2
"""How many times a plan that fails its check is re-planned with tightened margins."""
SLIP_TIGHTENING_STEP = 0.002
"""Extra no-slip margin [-] demanded at each re-plan that failed on the no-slip margin."""
RATE_TIGHTENING = 0.95
"""Factor on the rate and acceleration limits at each re-plan that failed on another row."""
TIGHTENABLE = ("theta_rate", "theta_acc", "gamma_rate", "gamma_acc", "phi_rate", "phi_acc",
               "phi_jerk", "com_speed", "com_acc")
"""The rate-type :class:`planner.params.Limits` fields a re-plan may lower."""
NO_SLIP_MARGIN = 1e-4
"""No-slip margin [-] the first NLP solve already keeps at 100 knots: the checker gives
the no-slip rows no tolerance, and an NLP solved to its constraint tolerance (~1e-8) with
the no-slip row active would otherwise fail its check by that much and be re-planned.
Fewer knots keep more (:func:`no_slip_margin`)."""
CLEARANCE_RESERVE = 0.003
"""Share of the clearance [-] the NLP keeps above the limit at its knots at 100 knots, more
at fewer (:func:`clearance_reserve`: 0.1 mm of the default 10 mm at 30 knots). The NLP
imposes the clearance at its knots; the replayed body between them hung up to 0.47 % lower
(measured, session 25: the re-plans after a slip at 35 % of the planned friction on the
virtual bed, patient 90/100/110 % × seeds 0-1, the default 30-degree turn: first attempts
that failed their check on the clearance alone, excess 0.0020/0.0047 at 20 knots,
0.0023-0.0041 in three of six at 30, 0.0011 in one at 50, none at 100), and each such
failure cost a second NLP solve, smoothing and check (the re-plan 0.21-0.23 s instead of
0.11-0.14). The start a task gives (a measured state) is judged with the limit itself."""
TIME_SCALE_MARGIN = 0.01
"""``eps`` of :func:`time_scale`: the slowed profile stays this fraction inside its
rate-type limits."""
MAX_RESCALES = 2
"""Times a profile whose check still finds a rate-type excess after :func:`time_scale`
is slowed further by the measured excess (no new NLP solve)."""
RESCALE_MARGIN = 0.002
"""... with this extra fraction."""
MAX_TIME_SCALE = 1.5
"""The smoothed profile is never played more than this much slower than the NLP's plan:
a larger scale means ruckig left the NLP's profile (seen near singular poses, scales of 7 to
21 and plans of 6000 s); the check then judges the profile at this scale and a re-plan
answers what is still exceeded."""
MAX_RESCALED_TIME_SCALE = 2.0
"""... and the check's own measure of a rate-type excess (:data:`MAX_RESCALES`) may slow it
down to this [-]: the comfort rows between knots (the centre's acceleration, the tilt's) can
exceed what the knots' estimate predicts. Measured (session 17): at a twentieth of
``com_acc`` the 80-degree turn's profile at the scale 1.5 still had +160 % of it, both
attempts failed, the largest-turn search ran 80 s of CPU and named 34.8 deg; at a tenth of
``phi_acc`` the 80-degree turn, and at a twentieth the 30-degree one, were refused likewise
(9-21 s). Slowed further by the measured excess they are VALID at once (29.7, 43.8 and
34.7 s long, 1.2-5 s of CPU); a profile within the scale 1.5 is played as before."""
MAX_KNOT_STRETCH = 3.0
"""The most :func:`planner.smoothing.knot_stretch` may slow the NLP's motion down [-]
(measured: 1.5-1.9 at a twentieth to a fortieth of the joints' acceleration or jerk
limits); beyond it that profile is not used (a knot near a singular pose with a joint rate
tens of times its limit would slow the whole turn as much)."""
MAX_PROFILE_STRETCH = 1.5
"""A smoothed profile longer than this many times the NLP's motion (after
:func:`planner.smoothing.knot_stretch`) is not used [-]: ruckig could not keep to the knots'
times (joint speed limits far below the defaults). Measured in a hostile sweep: at a
twentieth of ``gamma_rate`` the 80-degree turn's profiles were 1300-5200 s long, each
replay of 130 000-520 000 samples took minutes, and the request was still being refused
after 10 minutes (a fiftieth of ``theta_rate`` alike). 1.5 rather than 2 (session 19): at a
twentieth of ``theta_rate`` the 80-degree turn's profile through its 30 knots was 1.98
times its motion, left the plan by 2 cm, and three attempts of it (each replaying 22 000
samples) were checked before the request was refused, binding ``deviation_from_plan`` and
``com_acc``, in 40 s of CPU, naming 21.6 deg; refused at once, binding ``smoothing`` and
``theta_rate``, the request took 24.7 s and named 32.9 deg (a tenth of ``gamma_rate``, 80
deg: 28 s and 19.7 s, naming 39.9 deg). The envelope's 294 profiles (147 requests, through
the refined motion and through the knots) are as long as their motions (ratio 1.0); a tenth
of ``gamma_rate`` at 30 deg and a fifth at 80 deg still plan VALID (3.9 s and 3.1 s)."""
MORE_KNOTS_STEP = 50
"""A turn refused because the NLP's own motion between its knots is too fast for a joint
(``smoothing`` and the joint's limit binding, :data:`MAX_KNOT_STRETCH`) is told to try
:func:`more_knots` knot intervals, a multiple of this [-]."""
MAX_SUGGESTED_KNOTS = 400
"""... at most this many [-]."""


def more_knots(n_intervals: int, stretch: float) -> int:
    """The knot intervals [-] to suggest for a request whose ``n_intervals``-interval NLP
    moves ``stretch`` times too fast for a joint between its knots (the refined motion's
    :func:`planner.smoothing.knot_stretch`): ``N stretch`` rounded to a multiple of
    :data:`MORE_KNOTS_STEP`, at most :data:`MAX_SUGGESTED_KNOTS`. Between knots the NLP's
    jerk-limited motion departs from the rates it bounds at its knots by up to ``j h^2 / 8``
    over an interval ``h``, negligible for a turn of a few seconds at 30 knots, not for one
    of a minute. Measured (session 19): at a twentieth of ``theta_rate`` the 80-degree
    turn's 30-knot motion (77 s) was 8.0 times too fast between knots; with 250 knots (the
    suggestion) the whole turn planned VALID, 71.7 s long, in 41 s of which the compile of
    that NLP was about 20 s (once per bed)."""
    want = n_intervals * max(float(stretch), 1.0)
    return int(min(MAX_SUGGESTED_KNOTS, MORE_KNOTS_STEP * max(1, round(want / MORE_KNOTS_STEP))))
MIRRORED = ("turn", "supine", "recenter+turn")
"""Tasks with a side: on a mirror-symmetric bed a right one is solved as its mirror image
(:func:`mirror_solution`), so that left and right plans are mirror images."""
SEARCH_MAX_ITER = 60
"""IPOPT's iteration cap for a candidate of the largest-turn search (:func:`nlp_plans`;
the request itself and the confirming plan keep :data:`planner.nlp.MAX_ITER`): a candidate
that does not solve took all 150 iterations from each of the two guesses, 37 to 51 s under
load for the 80-degree turn at mu 0.1 (five such candidates: 247 s in all); the candidates
of that search that solved took 17 to 26 iterations (the hardest request of the envelope,
80 deg at mu 0.35, 44)."""
MIRROR_TOL = 1e-9
"""How much more a mirrored solution may violate its constraints than the solution it
mirrors (rounding) before the request is solved directly instead."""
SLIP_ROWS = {"no_slip_+", "no_slip_-", "slip"}
"""Checker rows answered by a larger no-slip margin rather than lower rates."""
GENUINE_ROWS = {"fold", "replay_unconverged", "deviation_from_plan"}
"""Checker rows no re-plan answers (without a slip, which a larger no-slip margin may
answer): the planned motion crosses the fold of the equilibrium (:mod:`planner.guess`),
or the forward model does not follow it. The request is then infeasible."""
REPLAN_PROGRESS = 0.75
"""A re-plan whose check fails on no new row, each worst excess above this fraction of the
previous attempt's, is the last (measured near the fold: phi_acc +0.14, +0.16, +0.17 over
three attempts)."""
FOLD_HINT_FACTOR = 0.97
"""A turn whose motion crosses the fold at inclination ``phi`` searches its largest angle
from this fraction of ``|phi|`` first."""
MIN_TIGHTENING_FACTOR = 0.8
"""Smallest factor :func:`tighten` puts on a rate-type limit at one re-plan: a larger
excess is not the smoothing's (the time scale answers that) and is not answered by lower
limits (a factor of 1e-3 gave NLP solves of many minutes)."""
TURNS = ("turn", "recenter+turn")
"""Tasks for which an infeasible request reports the largest angle that can be planned."""


class OptimalStrategy:
    """The minimum-time NLP strategy (:func:`plan_optimal`), registered as ``optimal``."""

    name = "optimal"

    def plan(self, context: PlanContext, task: Task, patient: Patient, limits: Limits,
             rate_hz: float, weights: Weights | None = None) -> PlanResult:
        return plan_optimal(context, task, patient, limits, rate_hz,
                            Weights() if weights is None else weights)


def solve_nlp(context: PlanContext, task: Task, patient: Patient, limits: Limits,
              weights: Weights = Weights(), slip_tightening: float = 0.0,
              solves: list | None = None, retry_fold: bool = True,
              guess_from: dict | None = None, max_iter: int | None = None,
              task_limits: Limits | None = None):
    """One NLP solve for ``task``; returns ``(solution, spec, sheet, params)``.

    ``limits`` are the NLP's (perhaps tightened for a re-plan, :func:`tighten`);
    ``task_limits`` the request's own (default ``limits``), from which the task's start and
    goal are worked out (:func:`planner.tasks.task_spec`: the hang height is 1.5 times the
    clearance), so that a re-plan ends where the task does.

    The start pose is checked at rest first (:meth:`planner.feasibility.RestChecks.check_start`);
    the solve starts from :func:`planner.guess.initial_guess` and, if it fails or its
    solution crosses the fold (:func:`crosses_fold`), once more from a 1.3 times slower
    guess whose alpha follows the statically safe alpha (kept if it is better; not for a
    crossing if ``retry_fold`` is False).
    ``guess_from``: the knots of a running plan (a plan document's ``knots``) whose rest
    the first solve starts from instead (:func:`planner.guess.remainder_guess`, when it
    gives one), a warm start.
    ``slip_tightening`` [-] is an extra no-slip margin. Each IPOPT solve appends its
    ``(iterations, solve_time_s)`` to ``solves`` when given. Raises
    :class:`planner.feasibility.PlanInfeasible` when an arm cannot reach the start."""
    spec = context.spec(task, patient, limits if task_limits is None else task_limits)
    try:
        sheet = context.model.reference_sheet(spec.p_start, patient, limits)
    except WorkspaceError as exc:
        raise PlanInfeasible(f"{task.kind} from x = {spec.p_start[0]:.3f} m",
                             [f"workspace_{exc.arm}"]) from None
    nlp_limits = limits if spec.alpha_min == limits.alpha_min else limits.replace(
        alpha_min=spec.alpha_min)
    own = limits if task_limits is None else task_limits
    # a ceiling a re-plan lowered (CEILING_ROWS) holds along the motion, not where the task
    # pins the pose: the start (and a goal that fixes alpha) are judged with the request's
    free_rows = ceiling_free_rows(nlp_limits, own, spec, context.nlp.N)
    start_limits = nlp_limits.replace(**{CEILING_ROWS[r]: getattr(own, CEILING_ROWS[r])
                                         for r, _ in free_rows})
    context.rest.check_start(spec, patient, start_limits, sheet)
    if task.start is not None:
        # a start the task gives (a plan's end, a measured state) is judged at rest with
        # the factor of safety above, not with the margin the knots keep for the motion
        # between them (no_slip_margin, larger at fewer knots): its no-slip rows are
        # constants (found by a hostile test: a turn made at 30 knots ends 1e-3 from its
        # no-slip bound, and the supine back from it at 10 to 29 knots was "infeasible,
        # none violated at the solver's last point")
        free_rows = [*free_rows, ("no_slip_+", 0), ("no_slip_-", 0)]
        # ... and its clearance with the request's, not with the reserve the knots keep
        # (clearance_reserve): a measured start may hang just above the request's clearance
        free_rows.append(("clearance", 0))
    nlp = context.nlp
    # (a task from a known start is solved as it is: its mirror image would need the
    # start mirrored too, and the mirrored solution never met the real start)
    mirrored_request = (task.kind in MIRRORED and task.side == "right" and task.start is None
                        and mirror_symmetric(context.bed))
    if mirrored_request:
        left, _, _, left_params = solve_nlp(
            context, mirror_task(task), mirror_patient(patient), limits, weights,
            slip_tightening, solves, retry_fold, mirror_knots(guess_from), max_iter,
            task_limits)
        # the ceiling (the last NLP parameter, planner.nlp.PARAMETER_LAYOUT) has nodes
        # symmetric about phi = 0: the right request's ceiling is
        # the left one's reversed (equal to computing it anew, which costs a statics solve
        # on the fold grid: 0.1-0.2 s)
        fold = np.asarray(left_params[-len(FOLD_NODES):])[::-1]
    else:
        fold = fold_ceiling(context.model, patient, start_limits, spec)
    params = nlp.pack_params(
        patient.vector(), patient.mu / limits.factor_of_safety, sheet,
        limits_vector(with_clearance_reserve(planning_limits(nlp_limits), nlp.N,
                                             LIFT_CLEARANCE_FACTOR * own.clearance),
                      slip_tightening), spec.p_start, spec.p_goal,
        spec.goal_mask, spec.phi_abs_max, weights.vector(), fold)
    if mirrored_request:
        mirrored = mirror_solution(nlp, left, params)
        if mirrored is not None:
            return mirrored, spec, sheet, params
    w0 = None if guess_from is None else remainder_guess(context.model, nlp, spec, patient,
                                                          limits, guess_from)
    if w0 is None:
        w0 = initial_guess(context.model, nlp, spec, patient, limits)
    sol = nlp.solve(params, w0, max_iter=max_iter, free_rows=free_rows)
    if solves is not None:
        solves.append((sol.iterations, sol.solve_time_s))
    if not sol.success or (retry_fold and crosses_fold(context, sol, spec, patient, sheet)):
        # a second guess: alpha following the no-slip-safe alpha
        second = nlp.solve(params, initial_guess(context.model, nlp, spec, patient, limits,
                                                 1.3, safe_path=True), max_iter=max_iter,
                           free_rows=free_rows)
        if solves is not None:
            solves.append((second.iterations, second.solve_time_s))
        if not sol.success or (second.success
                               and not crosses_fold(context, second, spec, patient, sheet)):
            sol = second
    return sol, spec, sheet, params


def fold_ceiling(model, patient: Patient, limits: Limits, spec) -> np.ndarray:
    """The NLP's alpha ceiling below the fold (:func:`planner.fold.ceiling_values`) for the
    motion from ``spec.p_start`` to ``spec.p_goal``; at the nodes next to the start's
    inclination it is raised to the start's alpha (plus 1e-3 rad) where the fold lies above
    it, so that a start held between the ceiling and the fold (a supine's start, placed
    :data:`planner.guess.FOLD_ALPHA_MARGIN` below the fold; a re-plan from a measured
    state) is not refused by the ceiling."""
    poses = np.array([spec.p_start, spec.p_goal], float)
    values, folds_at = ceiling_and_folds(model, patient, limits, poses)
    phi0, alpha0 = float(spec.p_start[2]), float(spec.p_start[3])
    i = int(np.clip(np.searchsorted(FOLD_NODES, phi0), 1, len(FOLD_NODES) - 1))
    # the start's own folds (its centre's), at the two nodes around it: both lie within
    # the motion's phi range, so the one solve above computed them
    folds = folds_at[(float(spec.p_start[0]), float(spec.p_start[1]))][i - 1:i + 1]
    for j, fold in zip((i - 1, i), folds):
        if values[j] < NO_FOLD and fold > alpha0 + 1e-3:
            values[j] = max(values[j], alpha0 + 1e-3)
    return values


def mirror_knots(knots: dict | None) -> dict | None:
    """The mirror image under ``x -> -x`` of a plan's knots ``t`` [s], ``p`` (n, 4) (what
    :func:`planner.guess.remainder_guess` reads): ``x_c`` and ``phi`` negated."""
    if knots is None:
        return None
    return {"t": np.asarray(knots["t"], float),
            "p": np.asarray(knots["p"], float) * np.array([-1.0, 1.0, -1.0, 1.0])}


def crosses_fold(context: PlanContext, sol: NLPSolution, spec, patient: Patient,
                 sheet) -> bool:
    """Whether the NLP's knots ``sol.x`` cross the fold of the equilibrium
    (:func:`planner.guess.fold_sign` changes sign along them, with the start's sheet
    ``sheet``): then no smoothing makes the plan valid (the body would snap)."""
    side = fold_sign(context.model, sol.x[:, 0:4], patient, sheet)
    return bool(np.any(side != side[0]))


def clearance_reserve(n_intervals: int) -> float:
    """The share of the clearance [-] the NLP of ``n_intervals`` knot intervals keeps above
    the limit at its knots: :data:`CLEARANCE_RESERVE` ``(100 / N)`` (never less)."""
    return CLEARANCE_RESERVE * max(1.0, 100.0 / float(n_intervals))


def with_clearance_reserve(limits: Limits, n_intervals: int, cap: float = math.inf) -> Limits:
    """``limits`` with the clearance the NLP imposes at its knots: the limit times ``1 +``
    :func:`clearance_reserve`, but not above ``cap`` [m] (unless the limit itself is):
    where the task's start and goal hang (:data:`planner.tasks.LIFT_CLEARANCE_FACTOR` times
    the request's clearance), which a re-plan's widened clearance may reach
    (:data:`MAX_GAP_WIDENING`; with the reserve above it the pinned start and goal broke
    the NLP's row, "goal not reached"). The smoothing and the check judge the limit itself."""
    reserved = min(limits.clearance * (1.0 + clearance_reserve(n_intervals)), cap)
    return limits.replace(clearance=max(limits.clearance, reserved))


def no_slip_margin(n_intervals: int) -> float:
    """The no-slip margin [-] the first NLP solve of ``n_intervals`` knot intervals keeps:
    :data:`NO_SLIP_MARGIN` ``(100 / N)^2`` (never less). The NLP imposes the no-slip rows
    at its knots; between two knots the margin of the smooth motion dips below the knots'
    by about its curvature times ``h^2 / 8``, which grows with the square of the interval
    ``h = T / N``. Measured (smoothed through 100 sub-intervals, :mod:`planner.refine`):
    with 1e-4 at every knot count, the check found the no-slip rows exceeded by 2.4e-7 to
    3.2e-4 at 30 knots (turns of 50, 70 and 80 degrees) and by 1.5e-5 at 50 knots (80
    degrees), each answered by a second NLP solve."""
    return NO_SLIP_MARGIN * max(1.0, (100.0 / float(n_intervals)) ** 2)


def nlp_plans(context: PlanContext, task: Task, patient: Patient, limits: Limits,
              weights: Weights = Weights()) -> bool:
    """Whether ``task``'s NLP solves and its solution stays on one side of the fold
    (:func:`crosses_fold`; a crossing is not retried from the second guess, which measured
    at 80 deg and mu 0.35 crossed too): a candidate for the largest turn."""
    sol, spec, sheet, _ = solve_nlp(context, task, patient, limits, weights,
                                    no_slip_margin(context.n_intervals), retry_fold=False,
                                    max_iter=SEARCH_MAX_ITER)
    return sol.success and not crosses_fold(context, sol, spec, patient, sheet)


def mirror_symmetric(bed) -> bool:
    """Whether ``bed`` is its own mirror image under ``x -> -x`` (pivots, arms and rollers)."""
    return (bed.pivot2[0] == -bed.pivot1[0] and bed.pivot2[1] == bed.pivot1[1]
            and bed.arm1 == bed.arm2 and bed.roller1 == bed.roller2)


def mirror_task(task: Task) -> Task:
    """The mirror image of ``task`` under ``x -> -x``: the other side, ``x_start`` and ``dx``
    negated."""
    return Task(task.kind, "left" if task.side == "right" else "right", task.angle, -task.dx,
                -task.x_start)


def mirror_patient(patient: Patient) -> Patient:
    """The mirror image of ``patient``: the centre of mass offset's body-x negated."""
    ox, oy = patient.com_offset
    return dataclasses.replace(patient, com_offset=(-ox, oy))


def mirror_solution(nlp, sol: NLPSolution, params: np.ndarray) -> NLPSolution | None:
    """The mirror image of the NLP solution ``sol`` as a solution of the NLP with ``params``
    (the mirrored request's): ``x_c, phi`` and their rates, accelerations and jerks negated,
    ``y_c, alpha`` kept, ``beta1 -> pi - beta2 = pi - beta1 + alpha``; its constraints are
    evaluated anew (:meth:`planner.nlp.RepositioningNLP.solution_at`). None if a solved
    ``sol`` mirrored violates its constraints by more than ``sol`` does plus
    :data:`MIRROR_TOL` (then the request is solved directly)."""
    flip = np.tile([-1.0, 1.0, -1.0, 1.0], 3)
    x = sol.x * flip
    jerk = sol.jerk * flip[:4]
    beta1 = np.pi - sol.beta1 + sol.x[:, 3]
    out = nlp.solution_at(nlp.pack(x, jerk, beta1, sol.duration), params, sol)
    if sol.success and "g" in sol.raw:
        if nlp.violation(out.raw["g"]) > nlp.violation(sol.raw["g"]) + MIRROR_TOL:
            return None
    return out


def largest_turn(context: PlanContext, task: Task, patient: Patient, limits: Limits,
                 weights: Weights = Weights(), hint: float | None = None,
                 upper_fails: bool = False) -> float | None:
    """Largest turn angle [rad] up to ``task.angle`` that can be planned under the same
    limits: a candidate whose NLP solves (:func:`planner.feasibility.largest_nlp_turn`, below
    the static limit :meth:`planner.feasibility.RestChecks.static_turn_limit`) and stays on
    one side of the fold (:func:`nlp_plans`), confirmed by
    the whole pipeline (:func:`planner.feasibility.confirm_largest_turn`; the confirming
    plans do not search again); ``hint`` [rad] a likely answer to try first;
    ``upper_fails``: ``task.angle`` itself is known not to plan (not tried again). None if
    nothing can be planned."""
    static = context.rest.static_turn_limit(task, patient, limits)
    if hint is None and 0.0 < static < task.angle:
        # below a static limit the largest turn is usually within a degree of it: one NLP
        # solve there instead of a bisection from zero (measured at 80 deg and mu 0.1: the
        # static limit 40.9 deg did not solve, 39.9 did; six bisection steps had followed)
        hint = static - ANGLE_SEARCH_TOL
    candidate = largest_nlp_turn(
        lambda t: nlp_plans(context, t, patient, limits, weights), static, task,
        progress=context.progress, hint=hint, upper_fails=upper_fails)
    # (none below the smallest turn one can ask for: confirm_largest_turn's floor)
    return confirm_largest_turn(
        candidate, lambda t: plan_optimal(context, t, patient, limits, weights=weights,
                                          search=False).summary["valid"], task,
        progress=context.progress)


def smoothed_profile(context: PlanContext, sol: NLPSolution, task: Task, patient: Patient,
                     limits: Limits, nlp_limits: Limits, sheet, rate_hz: float):
    """The smoothed joint profile of the NLP's solution ``sol``: through its motion between
    the knots too, so that ruckig's segments are as short as at 100 knots
    (:mod:`planner.refine`), or through its knots alone, whichever needs the smaller time
    scale (:data:`SMOOTHING_CHOICE`). Returns ``(best, unsmoothed, too_slow, knots_asked)``:
    ``best`` is ``(scale, motion, knots, profile)`` (``scale`` the :func:`time_scale` its
    samples need under ``limits``), or None when neither profile could be smoothed under
    ``nlp_limits``; then ``unsmoothed`` is the last :class:`SmoothingError`, ``too_slow``
    the joint limit whose knot motion was too fast (or None) and ``knots_asked`` the knots
    :func:`more_knots` suggests (or None)."""
    best, unsmoothed, too_slow, knots_asked = None, None, None, None
    for m in dict.fromkeys((refinement(len(sol.jerk)), 1)):
        motion = refined(sol, lambda phi, alpha: context.model.solve_beta1(phi, alpha,
                                                                           patient), m)
        knots = joint_knots(context, motion, patient, sheet)
        factors = knot_stretch_factors(knots["t"], knots["qdot"], knots["qddot"], nlp_limits)
        stretch = stretch_of(factors)
        if stretch > MAX_KNOT_STRETCH:    # not a motion ruckig can follow, only slower
            too_slow = max(factors, key=lambda n: factors[n])
            if m > 1:     # the NLP's own motion between its knots: more knots
                knots_asked = more_knots(len(sol.jerk), stretch)
            unsmoothed = SmoothingError(len(knots["t"]) - 1, (
                f"the knots' joint motion is {stretch:.1f} times too fast for the "
                f"joints' limits ({too_slow})"))
            continue
        if stretch > 1.0:   # knots beyond the joints' jerk or acceleration: slower
            motion = time_scaled(motion, stretch)
            knots = joint_knots(context, motion, patient, sheet)
        try:
            profile = smooth(knots["t"], knots["q"], knots["qdot"], knots["qddot"],
                             nlp_limits, mirrored=task.kind in MIRRORED
                             and task.side == "right" and mirror_symmetric(context.bed))
        except SmoothingError as exc:     # the other profile may still be smoothed
            unsmoothed = exc
            continue
        if profile.duration > MAX_PROFILE_STRETCH * motion.duration:
            # ruckig could not keep to the knots' times: its profile is not the NLP's
            # (and its replay, of as many samples, would take minutes)
            unsmoothed = SmoothingError(len(knots["t"]) - 1, (
                f"the profile is {profile.duration / motion.duration:.1f} times as long "
                "as the NLP's motion"))
            continue
        t, q, qd, qa = profile.sample(rate_hz)
        p_plan, _, _, jerk_plan = planned_pose(motion, profile, t)
        scale = min(time_scale(rate_ratios(context, patient, limits, sheet, t, p_plan, q,
                                           qd, qa, jerk_plan)), MAX_TIME_SCALE)
        if best is None or scale < best[0] * (1.0 - SMOOTHING_CHOICE):
            best = (scale, motion, knots, profile)
        if best[0] <= 1.0:     # no profile can need a smaller time scale than 1: the
            break              # same choice without smoothing the other
    return best, unsmoothed, too_slow, knots_asked


def plan_optimal(context: PlanContext, task: Task, patient: Patient, limits: Limits,
                 rate_hz: float | None = None, weights: Weights = Weights(),
                 search: bool = True, guess_from: dict | None = None) -> PlanResult:
    """Plan ``task`` for ``patient`` under ``limits``, sampled at ``rate_hz`` [Hz] (default
    :data:`planner.smoothing.CONTROL_RATE_HZ`): NLP, smoothing, check and re-plans.

    A transfer beyond :meth:`planner.feasibility.RestChecks.max_transfer_shift` and a turn
    whose goal cannot be rested at are refused before any solve. With ``search`` an
    infeasible turn reports :func:`largest_turn`. ``guess_from``: a running plan's knots
    whose rest each NLP solve starts from (:func:`solve_nlp`). Returns a :class:`PlanResult`; its
    summary has ``attempts`` (NLP solves of the plan, each smoothed and checked: 1 plus
    the re-plans), ``build_time_s`` (the NLP build [s], 0 if it was already built),
    ``iterations`` and ``solve_time_s`` [s] (totals over the attempts, with
    ``iterations_per_attempt`` and ``solve_time_s_per_attempt``; an attempt whose first
    guess failed counts both IPOPT solves), ``time_scale`` (the ``s`` of
    :func:`time_scale`), ``solver_status`` and, for a transfer, ``max_shift_m`` [m]; its
    timings are ``nlp_s``, ``smooth_s``, ``check_s`` [s]. Raises :class:`PlanInfeasible`."""
    rate_hz = CONTROL_RATE_HZ if rate_hz is None else rate_hz
    progress = context.progress
    tightening = no_slip_margin(context.n_intervals)
    request_limits = limits         # the task's start and goal hang by its clearance
    limits, start_clearance = context.rest.start_clearance_limits(task, patient, limits)
    if start_clearance is not None:
        progress(f"the start hangs {1e3 * start_clearance:.1f} mm above the mattress, below "
                 f"the clearance of {1e3 * request_limits.clearance:.0f} mm: the motion keeps "
                 f"at least {1e3 * limits.clearance:.1f} mm (no lower than the body hangs)")
    nlp_limits = limits
    timings = {"nlp_s": 0.0, "smooth_s": 0.0, "check_s": 0.0}
    max_shift = None
    largest = (lambda lim, hint=None: largest_turn(context, task, patient, lim, weights, hint,
                                                   upper_fails=True)) \
        if search else (lambda lim, hint=None: None)
    if task.kind == "transfer":
        max_shift, stop = context.rest.max_transfer_shift(task, patient, limits)
        # shown to the millimetre towards the centre (rounded, 0.2399... read "+0.240" and
        # --dx 0.24 was then refused naming it: found by a hostile test)
        shown = math.trunc(max_shift * 1000.0) / 1000.0
        progress(f"largest level shift the bed allows: {shown:+.3f} m ({', '.join(stop)})")
        if abs(task.dx) > abs(max_shift):
            raise PlanInfeasible(f"transfer by {task.dx:+.3f} m (largest shift the bed "
                                 f"geometry allows: {shown:+.3f} m)", stop)
    if task.kind == "turn":       # every inclination on the way must hold at rest too
        first, rows = context.rest.path_rest_rows(task, patient, limits)
        if first is not None and first < task.angle - 1e-9:
            if search:
                progress(f"the body cannot rest at {math.degrees(first):.1f} deg on the way: "
                         "searching the largest turn")
            raise PlanInfeasible(f"{task.kind} by {math.degrees(task.angle):.1f} deg "
                                 f"(no rest at {math.degrees(first):.1f} deg on the way)",
                                 rows, largest(limits))
    if task.kind in TURNS:
        ok, rows = context.rest.goal_rest_rows(task, patient, limits, task.angle)
        if not ok:
            if search:
                progress("the goal pose itself breaks a limit: searching the largest turn")
            raise PlanInfeasible(f"{task.kind} by {math.degrees(task.angle):.1f} deg", rows,
                                 largest(limits))
    built = context.nlp_built
    iterations, solve_times = [], []
    previous: dict | None = None     # the last attempt's worst excess per failed row
    for attempt in range(1, MAX_REPLANS + 2):
        progress(f"solving the NLP (attempt {attempt})")
        solves: list = []
        sol, spec, sheet, _ = solve_nlp(context, task, patient, nlp_limits, weights, tightening,
                                        solves, guess_from=guess_from,
                                        task_limits=limits.replace(
                                            clearance=request_limits.clearance))
        iterations.append(int(sum(n for n, _ in solves)))
        solve_times.append(float(sum(dt for _, dt in solves)))
        timings["nlp_s"] += solve_times[-1]
        what = (f"{task.kind} by {math.degrees(task.angle):.1f} deg"
                if task.kind in (*TURNS, "supine") else task.kind)
        if not sol.success or crosses_fold(context, sol, spec, patient, sheet):
            binding, hint = binding_rows(sol, spec), None
            if sol.success:     # the motion crosses the fold: try just below where it did
                side = fold_sign(context.model, sol.x[:, 0:4], patient, sheet)
                binding = ["fold"]
                hint = FOLD_HINT_FACTOR * abs(sol.x[int(np.argmax(side != side[0])), 2])
            if task.kind in TURNS and search:
                progress("infeasible: searching the largest turn that can be planned")
            raise PlanInfeasible(what, binding,
                                 largest(limits, hint) if task.kind in TURNS else None)
        t0 = time.perf_counter()
        progress("smoothing the joint profiles (ruckig)")
        best, unsmoothed, too_slow, knots_asked = smoothed_profile(
            context, sol, task, patient, limits, nlp_limits, sheet, rate_hz)
        if best is None:      # neither profile could be smoothed: no plan from this solve
            progress(f"smoothing failed ({unsmoothed}); infeasible")
            binding = ["smoothing"] + ([too_slow] if too_slow else [])
            asked = knots_asked if knots_asked and knots_asked > len(sol.jerk) else None
            raise PlanInfeasible(what, binding, largest(limits) if task.kind in TURNS
                                 else None, more_knots=asked)
        scale, motion, knots, profile = best
        timings["smooth_s"] += time.perf_counter() - t0
        skip = () if spec.alpha_min == limits.alpha_min else ("alpha_min",)
        for _ in range(MAX_RESCALES + 1):
            t0 = time.perf_counter()
            t, q, qd, qa = profile.sample(rate_hz, scale)
            p_plan, pd_plan, pa_plan, jerk_plan = scaled_planned_pose(motion, profile, t, scale)
            timings["smooth_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            progress(f"checking: replaying {len(t)} samples through the forward model"
                     f" (time scale {scale:.4f})")
            report = check_samples(context.model, patient, limits, sheet, t, q, qd, qa, p_plan,
                                   context.forward, context.stage, task_rows_skip=skip)
            timings["check_s"] += time.perf_counter() - t0
            excess = [v["excess"] for v in report.violations if limit_field(v["limit"])]
            if not excess or len(excess) < len(report.violations) or \
                    scale >= MAX_RESCALED_TIME_SCALE:
                break    # nothing rate-type left, a genuine failure, or slowing is capped
            # the estimate fell short (or was capped): slow down by the measured excess
            scale = min(scale * (1.0 + max(excess) + RESCALE_MARGIN), MAX_RESCALED_TIME_SCALE)
        if report.valid:
            break
        failed = ", ".join(f"{v['limit']} +{v['excess']:.2g}" for v in report.violations)
        failed_rows = {v["limit"] for v in report.violations}
        slipped = bool(failed_rows & SLIP_ROWS) or report.min_margin_with_fos < 0
        worst = {r: max(v["excess"] for v in report.violations if v["limit"] == r)
                 for r in failed_rows}
        stalled = previous is not None and failed_rows <= set(previous) and all(
            worst[r] > REPLAN_PROGRESS * previous[r] for r in failed_rows)
        # a ceiling the last re-plan's lower rates did not bring the motion under is lowered
        # itself (CEILING_ROWS): the re-plan is then not taken for stalled
        ceilings = {r for r in failed_rows & set(CEILING_ROWS) if previous and r in previous}
        stalled = stalled and not ceilings
        previous = worst
        if attempt > MAX_REPLANS or stalled or (failed_rows & GENUINE_ROWS and not slipped):
            # no re-plan answers it: the request is infeasible as planned (never a plan
            # that fails its check); a turn reports the largest angle that really plans
            progress(f"check failed ({failed}); infeasible")
            if task.kind in TURNS and search:
                progress("searching the largest turn that can be planned")
            rows = sorted(failed_rows, key=lambda r: -max(
                v["excess"] for v in report.violations if v["limit"] == r))
            if report.min_margin_with_fos < 0 and not failed_rows & SLIP_ROWS:
                rows.append("no_slip_margin")
            raise PlanInfeasible(what, rows[:4], largest(limits, VERIFY_BACKOFF_FACTOR * task.angle)
                                 if task.kind in TURNS else None)
        progress(f"check failed ({failed}; margin with FoS {report.min_margin_with_fos:.2g});"
                 " re-planning with tightened margins")
        if slipped:
            tightening += SLIP_TIGHTENING_STEP
        if failed_rows - SLIP_ROWS:
            nlp_limits = tighten(nlp_limits, report.violations, limits, ceilings)
    doc = build_document(task, patient, context.bed, request_limits, "optimal", sheet, knots,
                         (t, p_plan, q, qd, qa), report,
                         solve_time_s=sum(solve_times), iterations=sum(iterations),
                         pd=pd_plan, pa=pa_plan, jerk=jerk_plan)
    doc["summary"].update({
        "attempts": attempt,
        "build_time_s": 0.0 if built else float(context.nlp.build_time_s),
        "iterations_per_attempt": iterations, "solve_time_s_per_attempt": solve_times,
        "time_scale": scale})
    if max_shift is not None:
        doc["summary"]["max_shift_m"] = max_shift
    if start_clearance is not None:     # (the plan's limits hold the lowered clearance)
        doc["summary"]["start_clearance_m"] = start_clearance
    doc["summary"]["solver_status"] = sol.status
    return PlanResult(doc, report, sol, attempt, timings)


# ---------------------------------------------------------------------------- post-processing
def joint_knots(context: PlanContext, sol: NLPSolution, patient: Patient, sheet) -> dict:
    """Joint states at the NLP's knots, through the model: ``q`` [rad] by the inverse
    kinematics, ``qdot = J pdot`` (3.18) [rad/s] and ``qddot`` [rad/s^2] by the chain rule
    (``context.qacc``; no finite differences)."""
    pv = patient.vector()
    n = sol.x.shape[0]
    P, Pd, Pa = sol.x[:, 0:4].T, sol.x[:, 4:8].T, sol.x[:, 8:12].T
    tile = lambda v: np.tile(np.asarray(v)[:, None], (1, n))  # noqa: E731
    q = np.asarray(mapped(context.model.ik, n)(P, sol.beta1, tile(sheet), tile(pv))[0]).T
    out = mapped(context.stage.numeric, n)(P, Pd, Pa, sol.beta1, tile(pv), np.zeros(n), tile(sheet),
                                  tile(limits_vector(Limits())))
    qd = np.asarray(out[2]).T
    qa = np.asarray(mapped(context.qacc, n)(P, Pd, Pa, sol.beta1, tile(pv))).T
    return {"t": sol.t, "p": sol.x[:, 0:4], "pdot": sol.x[:, 4:8], "pacc": sol.x[:, 8:12],
            "beta1": sol.beta1, "q": q, "qdot": qd, "qddot": qa}


def planned_pose(sol: NLPSolution, profile: SmoothProfile, t: np.ndarray):
    """The NLP's pose (and its rate, acceleration and jerk) at the sample times ``t`` [s]:
    ruckig segment i is mapped linearly onto NLP interval i, ``tau = (t - t_i) / (t_{i+1} -
    t_i) h`` with ``h = T / N``, and the triple integrator
    (:func:`planner.nlp.triple_integrator_step`) evaluated exactly there with the
    interval's jerk. Returns ``(p, pdot, pacc, jerk)``, each (n, 4)."""
    h = sol.duration / (len(sol.t) - 1)
    idx = np.clip(np.searchsorted(profile.t_knots, t, side="right") - 1, 0, len(sol.jerk) - 1)
    seg = profile.t_knots[idx + 1] - profile.t_knots[idx]
    tau = (t - profile.t_knots[idx]) / np.where(seg > 0, seg, 1.0) * h
    tau = np.clip(tau, 0.0, h)
    X = sol.x[idx]
    j = sol.jerk[idx]
    p, pd, pa = triple_integrator_step(X[:, 0:4], X[:, 4:8], X[:, 8:12], j, tau[:, None])
    return p, pd, pa, j


def rate_ratios(context: PlanContext, patient: Patient, limits: Limits, sheet, t: np.ndarray,
                p: np.ndarray, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray,
                jerk: np.ndarray | None = None) -> dict:
    """The largest ratio to its limit of each rate-type quantity on the samples ``t`` [s]
    of a smoothed profile (``q``, ``qdot``, ``qddot``, each (n, 4)) whose planned pose is
    ``p`` (n, 4) with jerk ``jerk`` (n, 4; the NLP's interval jerk, :func:`planned_pose`):
    ``{"rate": r_v, "acc": r_a, "jerk": r_j}`` [-] (1 is at the limit).

    As the checker judges them (:func:`planner.checker.check_samples`): the joint rates and
    accelerations against :class:`planner.constraints.JointBox`, the joint jerk (finite
    difference of ``qddot``) against ``joint_jerk``; the body's rate ``pdot = J^-1 qdot``
    with ``J = dq/dp`` at the planned pose (the replayed pose is within
    :data:`planner.checker.MAX_DEVIATION_M` of it) and its acceleration the finite
    difference of ``pdot``, against ``phi_rate``, ``com_speed``, ``phi_acc`` and
    ``com_acc``; the planned phi jerk against ``phi_jerk``. (The checker does not judge a
    jerk of the replayed body; a second finite difference of ``pdot`` would not be one.)"""
    model = context.model
    pv = patient.vector()
    n = len(t)
    beta = np.asarray(model.solve_beta1(p[:, 2], p[:, 3], pv), float).ravel()
    J = np.asarray(mapped(model.jac_q_p, n)(p.T, beta, np.tile(np.asarray(sheet)[:, None], (1, n)),
                                        np.tile(pv[:, None], (1, n))))
    pdot = np.linalg.solve(J.reshape(4, n, 4).transpose(1, 0, 2),
                           np.asarray(qdot, float)[:, :, None])[:, :, 0]
    grad = (lambda y: np.gradient(y, t, axis=0)) if n > 2 else np.zeros_like  # noqa: E731
    pacc = grad(pdot)
    qjerk = grad(qddot)
    phi_jerk = 0.0 if jerk is None else float(np.max(np.abs(jerk[:, 2]))) / limits.phi_jerk
    box = JointBox.for_plans(limits)
    return {
        "rate": max(float(np.max(np.abs(qdot) / box.vmax)),
                    float(np.max(np.abs(pdot[:, 2]))) / limits.phi_rate,
                    float(np.max(np.hypot(pdot[:, 0], pdot[:, 1]))) / limits.com_speed),
        "acc": max(float(np.max(np.abs(qddot) / box.amax)),
                   float(np.max(np.abs(pacc[:, 2]))) / limits.phi_acc,
                   float(np.max(np.hypot(pacc[:, 0], pacc[:, 1]))) / limits.com_acc),
        "jerk": max(float(np.max(np.abs(qjerk) / box.jmax)), phi_jerk),
    }


def time_scale(ratios: dict, margin: float = TIME_SCALE_MARGIN) -> float:
    """The uniform time scale ``s`` [-] that brings every rate-type quantity inside its
    limit: ``s = max(1, r_v (1 + eps), sqrt(r_a (1 + eps)), cbrt(r_j (1 + eps)))`` with the
    ratios of :func:`rate_ratios` and ``eps = margin``.

    Why it is inside the limits: the model is quasi-static, so the pose, the tensions,
    torques, no-slip margin, clearance and edges depend on ``q`` (and the sheet) only, never
    on how fast ``q`` is traversed. Playing the profile ``s`` times slower, ``q_s(t) =
    q(t / s)``, keeps the path and every pose-only row, and gives ``qdot_s = qdot / s``,
    ``qddot_s = qddot / s^2``, ``qdddot_s = qdddot / s^3``; the body's ``pdot = J(p)^-1
    qdot`` scales the same way at the same pose. So each rate ratio becomes ``r_v / s <=
    1 / (1 + eps)``, each acceleration ratio ``r_a / s^2 <= 1 / (1 + eps)`` and each jerk
    ratio ``r_j / s^3 <= 1 / (1 + eps)``: inside the limits by ``eps``, which covers the
    measurement (planned instead of replayed pose, the samples of the slower profile
    falling between the measured ones). ``s = 1`` when nothing exceeds its limit by more
    than ``1 / (1 + eps)``."""
    e = 1.0 + margin
    return float(max(1.0, ratios["rate"] * e, math.sqrt(ratios["acc"] * e),
                     math.pow(ratios["jerk"] * e, 1.0 / 3.0)))


def scaled_planned_pose(sol: NLPSolution, profile: SmoothProfile, t: np.ndarray,
                        scale: float = 1.0):
    """:func:`planned_pose` of a profile played with time scale ``scale`` ``s``
    (:meth:`planner.smoothing.SmoothProfile.sample`): the pose at ``t / s`` with its rate
    ``/ s``, acceleration ``/ s^2`` and jerk ``/ s^3``."""
    p, pd, pa, j = planned_pose(sol, profile, profile.original_time(t, scale))
    return p, pd / scale, pa / scale ** 2, j / scale ** 3


def limit_field(row: str) -> str | None:
    """The :class:`Limits` field behind a checker row name (``phi_acc+``, ``theta_rate_1-``,
    ``gamma2_acc`` ...), if it is a rate-type limit (:data:`TIGHTENABLE`)."""
    base = row.rstrip("+-").rstrip("_0123456789")
    base = base.replace("theta1", "theta").replace("theta2", "theta").replace(
        "gamma1", "gamma").replace("gamma2", "gamma")
    return base if base in TIGHTENABLE else None


def tighten(limits: Limits, violations: list[dict], request: Limits | None = None,
            ceilings=()) -> Limits:
    """Lower the rate-type limits for a re-plan: each violated one by its measured excess,
    ``1 / (1 + excess + 0.01)`` but never below :data:`MIN_TIGHTENING_FACTOR`, and all of
    them by :data:`RATE_TIGHTENING` when another row failed (the smaller factor wins); and
    widen each gap that was not kept (:data:`GAP_ROWS`: the rows ``1 - gap / limit``) by its
    excess, ``limit (1 + excess + 0.01)``, at most :data:`MAX_GAP_WIDENING` times the limit
    (of ``request``'s, the request's own limits, when given: over several re-plans too, so
    that the task's start and goal, which hang :data:`planner.tasks.LIFT_CLEARANCE_FACTOR`
    times the request's clearance above the mattress, keep the NLP's widened clearance);
    and lower each ceiling row of ``ceilings`` (:data:`CEILING_ROWS`: the plan calls it
    for a ceiling the last re-plan's lower rates did not keep) by its excess, ``limit /
    (1 + excess + CEILING_MARGIN)``, to no less than :data:`MIN_CEILING_FACTOR` times the
    request's."""
    factors = {n: RATE_TIGHTENING for n in TIGHTENABLE}
    gaps: dict[str, float] = {}
    lowered: dict[str, float] = {}
    for v in violations:
        f = limit_field(v["limit"])
        if f is not None:
            factors[f] = max(min(factors[f], 1.0 / (1.0 + v["excess"] + 0.01)),
                             MIN_TIGHTENING_FACTOR)
        g = GAP_ROWS.get(v["limit"])
        if g is not None:
            gaps[g] = max(gaps.get(g, 1.0), min(1.0 + v["excess"] + 0.01, MAX_GAP_WIDENING))
        c = CEILING_ROWS.get(v["limit"]) if v["limit"] in ceilings else None
        if c is not None:
            lowered[c] = min(lowered.get(c, 1.0), 1.0 / (1.0 + v["excess"] + CEILING_MARGIN))
    changes = {n: getattr(limits, n) * factors[n] for n in TIGHTENABLE}
    cap = limits if request is None else request
    changes.update({g: min(getattr(limits, g) * f, MAX_GAP_WIDENING * getattr(cap, g))
                    for g, f in gaps.items()})
    changes.update({c: max(getattr(limits, c) * f, MIN_CEILING_FACTOR * getattr(cap, c))
                    for c, f in lowered.items()})
    return limits.replace(**changes)


CEILING_ROWS = {"alpha_max": "alpha_max"}
"""Checker rows of a ceiling (``value / limit - 1 <= 0``) and the :class:`Limits` field a
re-plan lowers for them (:func:`tighten`). The NLP keeps them at its knots only; riding
along the ceiling, the motion between two knots bulges above it (measured: the 30-degree
turn with the rollers at a tenth of their rate, 18 deg/s, alpha 100.146 deg between two
knots against alpha_max 100, 0.13 deg after a re-plan that lowered the rates; refused
after 18 s as infeasible although a turn along a ceiling a little lower plans VALID). Only
a ceiling that lower rates did not keep is lowered (a re-plan after a first failure lowers
the rates; lowering alpha_max at once too hung the body lower and broke the clearance: the
30-degree turn with the arms at a twentieth of their rate then gave a largest turn of 18.2
instead of 23.8 degrees). The start (and a goal that fixes alpha) may sit on the request's
ceiling: there the lowered row is not imposed (:func:`ceiling_free_rows`); the plan is
still checked against the limits as given."""
CEILING_MARGIN = 0.002
"""Lowered by the measured excess plus this [-]: ``limit / (1 + excess + margin)``."""
MIN_CEILING_FACTOR = 0.97
"""A ceiling is lowered to no less than this fraction of the request's [-]."""


def ceiling_free_rows(limits: Limits, request: Limits, spec, n_intervals: int) -> list:
    """The ``(row, knot)`` stage rows a solve with the ceilings of ``limits`` does not impose
    (:meth:`planner.nlp.RepositioningNLP.solve`): for each ceiling of :data:`CEILING_ROWS`
    that ``limits`` has lowered below ``request``'s, the row at the start (pinned by the task)
    and at the goal when the task pins alpha there (``spec.goal_mask``). Empty when nothing
    was lowered."""
    rows = []
    for row, field_name in CEILING_ROWS.items():
        if getattr(limits, field_name) < getattr(request, field_name):
            rows.append((row, 0))
            if row == "alpha_max" and spec.goal_mask[3]:
                rows.append((row, n_intervals))
    return rows


GAP_ROWS = {"clearance": "clearance", "edge_left": "edge_margin", "edge_right": "edge_margin"}
"""Checker rows of a least gap (``1 - gap / limit <= 0``) and the :class:`Limits` field a
re-plan widens for them (:func:`tighten`). The NLP keeps them at its knots only; between
knots the gap can dip below (measured: the 80-degree turn at a phi_rate of 12 deg/s, twice
the default, 0.05 mm short of the 10 mm clearance between two knots in both attempts, then
refused, as was 60 deg at 30 deg/s, although the default's VALID plan meets both limits;
found by a hostile sweep). The plan is still checked against the limits as given."""
MAX_GAP_WIDENING = 1.5
"""A gap is widened at most this many times its limit at one re-plan [-]."""

"""Can a request be planned at all, and if not, what stops it and what can be planned.

Static necessary conditions on rest poses (a motion cannot start or end where the body
cannot even hang at rest), the limits binding at an unconverged NLP's last point, and the
searches for the largest transfer shift and the largest turn angle. Every row is one of
the stage constraints :func:`planner.constraints.stage_constraints`, normalised so that
``g <= 0`` is feasible.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from .constraints import StageConstraints, limits_vector
from .errors import CradleError
from .model.functions import mapped
from .params import MIN_TURN_DEG, Bed, Limits, Patient
from .tasks import Task, TaskSpec, task_spec

INFEASIBLE_TOL = 1e-4
"""A normalised row above this at IPOPT's final point counts as binding (violated)."""
ANGLE_SEARCH_STEPS = 6
"""Bisection steps (at most) for the largest feasible turn angle."""
ANGLE_SEARCH_TOL = math.radians(1.0)
"""The bisection for the largest turn angle stops once its bracket is this narrow [rad]."""
VERIFY_BACKOFFS = 4
"""Attempts (each 3 % smaller) to confirm the largest turn with the whole pipeline."""
VERIFY_BACKOFF_FACTOR = 0.97
"""Factor on the candidate angle after each attempt that did not plan valid."""
PATH_REST_STEP = math.radians(2.5)
"""Step [rad] of the inclinations at which a turn's way is checked for rest."""
TURN_STATIC_BISECTIONS = 14
"""Bisection steps for the largest angle at which the body can rest at a turn's goal."""
SHIFT_SCAN_STEP = 0.01
"""Scan step [m] of the largest transfer shift before bisection."""
SHIFT_BISECTIONS = 12
"""Bisection steps of the largest transfer shift (to ``SHIFT_SCAN_STEP / 2^12`` m)."""


class PlanInfeasible(CradleError):
    """No plan satisfies every limit. ``binding`` names the limits that could not be met;
    ``largest_angle`` [rad] is, for a turn, the largest angle that can be planned under the
    same limits (None when not searched or nothing is feasible); ``more_knots``, when the
    NLP's own motion between its knots was too fast for a joint, the knot intervals to try
    (``cradle plan --knots``; :func:`planner.strategies.optimal.more_knots`)."""

    exit_code = 3

    def __init__(self, what: str, binding: list[str], largest_angle: float | None = None,
                 more_knots: int | None = None):
        self.binding = binding
        self.largest_angle = largest_angle
        self.more_knots = more_knots
        msg = f"{what} is infeasible; binding limits: {', '.join(binding) or 'unknown'}"
        hint = ""
        if largest_angle is not None:
            hint = ("the largest turn that can be planned under the same limits is "
                    f"{math.degrees(largest_angle) + 1e-9:.1f} deg (searched to within "
                    f"{math.degrees(ANGLE_SEARCH_TOL):g} deg; it plans VALID)")
        elif what.startswith("turn"):
            hint = (f"no turn of {MIN_TURN_DEG:g} deg or more can be planned under these "
                    "limits")
        if more_knots is not None:
            hint = "; ".join(h for h in (hint, (
                f"the NLP's motion between its knots is too fast for a joint: with more "
                f"knots (cradle plan --knots {more_knots}) it may plan")) if h)
        super().__init__(msg, hint=hint or "relax the limits or change the request")

    def details(self) -> dict:
        """``binding`` (the limits' names) and, for a turn, ``largest_angle_deg`` (None
        when nothing of at least 1 deg plans, or not searched) for ``--json``."""
        out = {"binding": list(self.binding), "largest_angle_deg": None
               if self.largest_angle is None else round(math.degrees(self.largest_angle), 4)}
        if self.more_knots is not None:
            out["more_knots"] = int(self.more_knots)
        return out


START_CLEARANCE_SHARE = 0.9
"""A task from a given start that hangs lower than the clearance keeps at least this share
of the start's own clearance along its motion (:meth:`RestChecks.start_clearance_limits`)
[-]."""
MIN_START_CLEARANCE_M = 0.002
"""... when the start hangs at least this far above the mattress [m]; lower, the body is as
good as on it (the model of a body hung on the sheet no longer holds) and nothing is
planned from it (:meth:`RestChecks.check_start` refuses it)."""


class RestChecks:
    """The stage rows at rest (``pdot = pacc = 0``) for one bed: ``model`` a
    :class:`planner.model.functions.BedModel`, ``stage`` its
    :class:`planner.constraints.StageConstraints`."""

    def __init__(self, bed: Bed, model, stage: StageConstraints):
        self.bed, self.model, self.stage = bed, model, stage

    def rest_rows(self, p, patient: Patient, limits: Limits, sheet) -> np.ndarray:
        """The stage rows at rest at pose ``p`` (``x_c, y_c`` [m], ``phi, alpha`` [rad]),
        ``beta1`` from the statics, ``mu_eff = mu / FoS``."""
        pv = patient.vector()
        b1 = float(self.model.solve_beta1(p[2], p[3], pv))
        return np.asarray(self.stage.numeric(p, np.zeros(4), np.zeros(4), b1, pv,
                                        patient.mu / limits.factor_of_safety, sheet,
                                        limits_vector(limits))[0]).ravel()

    def rest_rows_at(self, poses: np.ndarray, patient: Patient, limits: Limits,
                     sheet) -> np.ndarray:
        """:meth:`rest_rows` at each of the poses ``poses`` (n, 4), in one call each of
        the statics' ``beta1`` and the stage rows: (n, rows)."""
        poses = np.asarray(poses, float)
        n = len(poses)
        pv = patient.vector()
        b1 = np.asarray(self.model.solve_beta1(poses[:, 2], poses[:, 3], pv), float).ravel()
        tile = lambda v: np.tile(np.asarray(v, float).reshape(-1, 1), (1, n))  # noqa: E731
        out = mapped(self.stage.numeric, n)(poses.T, np.zeros((4, n)), np.zeros((4, n)), b1, tile(pv),
                                   np.full(n, patient.mu / limits.factor_of_safety),
                                   tile(sheet), tile(limits_vector(limits)))
        return np.asarray(out[0]).T

    def start_clearance_limits(self, task: Task, patient: Patient,
                               limits: Limits) -> tuple[Limits, float | None]:
        """The limits the motion of a task from a given start (``task.start``: a plan's
        end, a measured state) is planned and judged with when the start hangs lower above
        the mattress than ``limits.clearance`` (its stage row ``clearance`` = ``1 - c /
        limit`` at rest above :data:`INFEASIBLE_TOL`): the clearance lowered to
        :data:`START_CLEARANCE_SHARE` of the start's own ``c`` [m], so that the motion may
        hang no lower than the body does; the task's start and goal still hang where the
        request's clearance puts them (:func:`planner.tasks.hang_height`), and a plan keeps
        the request's limits in its document (the checker lowers them in the same way,
        :func:`planner.checker.check_document`). Found in session 26 on the virtual bed:
        after a slip the held body hung 3.9 mm above the mattress (the clearance 10 mm) and
        every re-plan, the return to supine too, was refused ("the start pose is
        infeasible; binding limits: clearance"), as was ``cradle plan --from-log``: the
        patient stayed tilted. The lowered clearance holds along the whole motion (the
        NLP has no bound that rises with time): measured on that re-plan, the body lowest
        at its start (3.9 mm), at least 5.4 mm after its first second, 15 mm at the goal.
        Returns ``(limits, c)``, ``c`` None where nothing is
        lowered (no given start, a start clear of the limit, or one below
        :data:`MIN_START_CLEARANCE_M`, which :meth:`check_start` refuses)."""
        if task.start is None:
            return limits, None
        p = np.asarray(task.start.p, float)
        try:
            sheet = (self.model.reference_sheet(p, patient, limits) if task.start.sheet is None
                     else np.asarray(task.start.sheet, float))
            g = self.rest_rows(p, patient, limits, sheet)
        except CradleError:
            return limits, None            # refused with its reason by the plan itself
        row = float(g[self.stage.names.index("clearance")])
        c = (1.0 - row) * limits.clearance
        if not (row > INFEASIBLE_TOL and math.isfinite(c) and c >= MIN_START_CLEARANCE_M):
            return limits, None
        return limits.replace(clearance=START_CLEARANCE_SHARE * c), c

    def check_start(self, spec: TaskSpec, patient: Patient, limits: Limits, sheet) -> None:
        """Refuse a start pose that already breaks a limit (a row above
        :data:`INFEASIBLE_TOL`): nothing can be planned from it. Raises
        :class:`PlanInfeasible`."""
        g = self.rest_rows(spec.p_start, patient, limits, sheet)
        bad = [n for n, v in zip(self.stage.names, g) if v > INFEASIBLE_TOL]
        if bad:
            raise PlanInfeasible("the start pose", bad)

    def max_transfer_shift(self, task: Task, patient: Patient, limits: Limits) -> tuple[float, list[str]]:
        """Largest shift [m] in the direction of ``task.dx`` that the bed geometry allows for a
        level transfer (phi = 0, alpha in [90, 100] deg, hung just clear): the farthest
        centre for which some alpha keeps every rest row satisfied (a scan in
        :data:`SHIFT_SCAN_STEP`, then bisection). Returns the signed shift and the rows
        that stop it."""
        spec = task_spec(task, patient, self.bed, limits)
        sheet = self.model.reference_sheet(spec.p_start, patient, limits)
        direction = 1.0 if task.dx >= 0 else -1.0
        alphas = np.linspace(spec.alpha_min, limits.alpha_max, 6)

        def feasible(shift):
            worst_rows = None
            for a in alphas:
                p = np.array([spec.p_start[0] + direction * shift, spec.p_start[1], 0.0, a])
                try:
                    g = self.rest_rows(p, patient, limits, sheet)
                except CradleError:
                    continue
                if np.all(g <= 0):
                    return True, []
                bad = [n for n, v in zip(self.stage.names, g) if v > 0]
                if worst_rows is None or len(bad) < len(worst_rows):
                    worst_rows = bad
            return False, worst_rows or ["workspace"]

        step, shift, stop = SHIFT_SCAN_STEP, 0.0, []
        while shift < self.bed.width:
            ok, rows = feasible(shift + step)
            if not ok:
                stop = rows
                break
            shift += step
        lo, hi = shift, shift + step
        for _ in range(SHIFT_BISECTIONS):
            mid = 0.5 * (lo + hi)
            ok, rows = feasible(mid)
            lo, hi = (mid, hi) if ok else (lo, mid)
            if not ok:
                stop = rows
        return direction * lo, stop

    def _sheet(self, spec: TaskSpec, patient: Patient, limits: Limits) -> np.ndarray:
        """The sheet state of a task's start: its own (a task from a known start,
        :attr:`planner.tasks.Task.start`), else the bed's zero at the start pose."""
        if spec.sheet is not None:
            return np.asarray(spec.sheet, float)
        return self.model.reference_sheet(spec.p_start, patient, limits)

    def goal_rest_rows(self, task: Task, patient: Patient, limits: Limits, angle: float):
        """Can the body rest at the end of a turn by ``angle`` [rad]? The goal pose hung just
        clear, for the best of 41 alphas in [alpha_min, alpha_max]: returns
        ``(feasible, rows)`` with the rows violated at the best alpha, worst first."""
        spec = task_spec(turn_to(task, angle), patient, self.bed, limits)
        sheet = self._sheet(spec, patient, limits)
        best = None
        alphas = np.linspace(limits.alpha_min, limits.alpha_max, 41)
        poses = np.array([[spec.p_start[0] if not spec.goal_mask[0] else spec.p_goal[0],
                           spec.p_goal[1], spec.p_goal[2], a] for a in alphas])
        rows: list = [None] * len(alphas)
        try:      # the first alpha (it often holds), then the others at once
            first = self.rest_rows(poses[0], patient, limits, sheet)
            if np.all(first <= 0):
                return True, []
            rows = [first, *self.rest_rows_at(poses[1:], patient, limits, sheet)]
        except CradleError:       # one by one
            pass
        for p, g in zip(poses, rows):
            if g is None:
                try:
                    g = self.rest_rows(p, patient, limits, sheet)
                except CradleError:
                    continue
            bad = [(v, n) for n, v in zip(self.stage.names, g) if v > 0]
            if not bad:
                return True, []
            if best is None or max(bad)[0] < max(best)[0]:
                best = bad
        return False, [n for _, n in sorted(best or [(1.0, "workspace")], reverse=True)]

    def path_rest_rows(self, task: Task, patient: Patient, limits: Limits):
        """Can the body rest on the way of a turn? :meth:`goal_rest_rows` at every
        :data:`PATH_REST_STEP` of inclination up to ``task.angle`` and at the angle itself,
        all in one evaluation: returns ``(first, rows)``, the first angle [rad] at which no
        alpha holds the body at rest and its rows violated at the best alpha, worst first,
        or ``(None, [])``. A quasi-static turn passes through every inclination between
        its start and its goal, so a turn beyond ``first`` is infeasible whatever its goal
        allows: measured at mu 0.1 (FoS 1.5), the body rests at 80 deg but at no
        inclination from 42 to 70 deg, and the 80-degree request cost three IPOPT solves
        of 150 iterations (45 s under load) before it was refused."""
        n = max(1, int(math.ceil(task.angle / PATH_REST_STEP - 1e-9)))
        angles = np.minimum(np.arange(1, n + 1) * PATH_REST_STEP, task.angle)
        alphas = np.linspace(limits.alpha_min, limits.alpha_max, 41)
        goals, sheet = [], None
        for angle in angles:
            spec = task_spec(turn_to(task, float(angle)), patient, self.bed, limits)
            if sheet is None:
                sheet = self._sheet(spec, patient, limits)
            x = spec.p_start[0] if not spec.goal_mask[0] else spec.p_goal[0]
            goals.append((x, spec.p_goal[1], spec.p_goal[2]))

        def rows(i_angles) -> np.ndarray:
            """The rest rows at every alpha of each inclination ``i_angles``: (k, 41, rows)."""
            poses = [[*goals[i], a] for i in i_angles for a in alphas]
            return self.rest_rows_at(np.array(poses), patient, limits, sheet).reshape(
                len(i_angles), len(alphas), -1)

        try:
            # the first alpha at every inclination (it mostly holds: as goal_rest_rows),
            # then every alpha only where it does not (the same answer, measured in session
            # 25: 5.5 of a re-plan's 100 ms went into the 41 alphas of 12 inclinations)
            first = np.array([[*g, alphas[0]] for g in goals])
            held = np.all(self.rest_rows_at(first, patient, limits, sheet) <= 0, axis=1)
            if held.all():
                return None, []
            open_ = np.flatnonzero(~held)
            g = rows(open_)
        except CradleError:
            return None, []          # the one-by-one check of the goal decides
        restable = np.any(np.all(g <= 0, axis=2), axis=1)
        if restable.all():
            return None, []
        j = int(np.argmin(restable))
        k = int(open_[j])
        worst = g[j].max(axis=1)
        best = g[j][int(np.argmin(worst))]
        bad = sorted(((v, n) for n, v in zip(self.stage.names, best) if v > 0), reverse=True)
        return float(angles[k]), [n for _, n in bad]

    def static_turn_limit(self, task: Task, patient: Patient, limits: Limits) -> float:
        """Largest angle [rad] up to ``task.angle`` up to which the body can rest at every
        inclination (:meth:`path_rest_rows`, then :meth:`goal_rest_rows` by
        :data:`TURN_STATIC_BISECTIONS` bisection steps between the last angle that rests and
        the first that does not); 0 if none."""
        first, _ = self.path_rest_rows(task, patient, limits)
        if first is None:
            if self.goal_rest_rows(task, patient, limits, task.angle)[0]:
                return task.angle
            first = task.angle
        lo, hi = max(0.0, first - PATH_REST_STEP), first
        if lo > 0.0 and not self.goal_rest_rows(task, patient, limits, lo)[0]:
            lo = 0.0
        for _ in range(TURN_STATIC_BISECTIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.goal_rest_rows(task, patient, limits, mid)[0] else (lo, mid)
        return lo


def binding_rows(sol, spec: TaskSpec) -> list[str]:
    """Names of the limits violated (above :data:`INFEASIBLE_TOL`) at the solver's final
    point ``sol`` (a :class:`planner.nlp.NLPSolution`), worst first, at most 4; "goal not
    reached" when an imposed goal component misses by more than 1e-4."""
    worst = sol.g_stage.max(axis=0)
    order = np.argsort(-worst)
    names = [sol.names[i] for i in order if worst[i] > INFEASIBLE_TOL]
    goal_gap = np.abs(spec.goal_mask * (sol.x[-1, :4] - spec.p_goal))
    if np.any(goal_gap > 1e-4):
        names.append("goal not reached")
    if not names:
        names.append(f"none violated at the solver's last point ({sol.status})")
    return names[:4]


def turn_to(task: Task, angle: float) -> Task:
    """``task`` with its angle replaced by ``angle`` [rad], from the same start (its
    ``x_start``, and its :attr:`~planner.tasks.Task.start` when it has one: before, the
    start was dropped, so that the largest turn from a ``--from-plan`` start was searched,
    rest-checked and confirmed from supine at the bed's centre, and the angle it named was
    then refused for the real start; found by a hostile test)."""
    return dataclasses.replace(task, angle=angle)


def largest_nlp_turn(solves: Callable[[Task], bool], static_limit: float, task: Task,
                     upper: float | None = None,
                     progress: Callable[[str], None] = lambda msg: None,
                     hint: float | None = None, upper_fails: bool = False) -> float | None:
    """Largest turn angle [rad] up to ``upper`` (default ``task.angle``) and
    ``static_limit`` (:meth:`RestChecks.static_turn_limit`) whose NLP solves
    (``solves(task)`` True; a :class:`PlanInfeasible` counts as False): the upper bound
    first, then ``hint`` [rad] if it is below it (a likely answer, e.g. just below where a
    larger turn crossed the fold), then bisection of the bracket, at most
    :data:`ANGLE_SEARCH_STEPS` steps and until it is :data:`ANGLE_SEARCH_TOL` narrow;
    None if none solves. ``upper_fails``: ``task.angle`` is known not to plan (the request
    itself), so it is not tried again (a lower static limit still is, unless a ``hint`` below
    it is given: a turn to the static limit itself rests at a single alpha with nothing to
    spare, and its NLP did not solve in any case measured — 41.5 deg at mu 0.1, 3.5 s of
    failed solves before the hint's 40.5 solved; the 9 poses held after a slip at 35 % of
    the planned friction, :data:`runtime.replan.LARGEST_TURN_SHARE` — so the search starts
    at the hint)."""
    upper = task.angle if upper is None else upper
    known = (upper_fails and upper <= static_limit) or (
        static_limit < upper and hint is not None and 0.0 < hint < static_limit)
    upper = min(upper, static_limit)
    if upper <= 0:
        return None

    def ok(angle):
        try:
            good = solves(turn_to(task, angle))
        except PlanInfeasible:
            good = False
        progress(f"largest turn search: {math.degrees(angle):.1f} deg "
                 f"{'feasible' if good else 'infeasible'}")
        return good

    if not known and ok(upper):
        return upper
    lo, hi = 0.0, upper
    best = None
    if hint is not None and 0.0 < hint < upper:
        if ok(hint):
            best, lo = hint, hint
        else:
            hi = hint
    for _ in range(ANGLE_SEARCH_STEPS):
        if best is not None and hi - lo <= ANGLE_SEARCH_TOL:
            break
        mid = 0.5 * (lo + hi)
        if ok(mid):
            best, lo = mid, mid
        else:
            hi = mid
    return best


def confirm_largest_turn(candidate: float | None, plans_valid: Callable[[Task], bool],
                         task: Task, progress: Callable[[str], None] = lambda msg: None
                         ) -> float | None:
    """The largest turn [rad] that the whole pipeline plans valid (``plans_valid(task)``;
    a :class:`PlanInfeasible` counts as False), starting from ``candidate`` and backing off
    by :data:`VERIFY_BACKOFF_FACTOR` at most :data:`VERIFY_BACKOFFS` times; when none of
    those plans, a bisection below the last one tried (at most :data:`ANGLE_SEARCH_STEPS`
    steps, until its bracket is :data:`ANGLE_SEARCH_TOL` narrow), so that a turn the
    pipeline does plan is found rather than reported as none (measured with ``--knots
    10`` at mu 0.1 and FoS 2: the NLP solved 27.1 deg, the check refused it and the three
    back-offs to 24.7 deg, and "no turn at all can be planned" was printed although 20 deg
    planned VALID). None only if nothing down to the bisection's floor (or to
    :data:`planner.params.MIN_TURN_DEG`, the smallest turn one can ask for) plans."""
    floor = math.radians(MIN_TURN_DEG)
    if candidate is None or candidate < floor:
        return None

    def valid(angle: float) -> bool:
        try:
            good = bool(plans_valid(turn_to(task, shown(angle))))
        except PlanInfeasible:
            good = False
        progress(f"largest turn, whole pipeline: {math.degrees(angle):.1f} deg "
                 f"{'VALID' if good else 'not valid'}")
        return good

    angle = hi = candidate
    for _ in range(VERIFY_BACKOFFS):
        if angle < floor:
            return None
        if valid(angle):
            return shown(angle)
        hi = angle
        angle *= VERIFY_BACKOFF_FACTOR
    lo, best = 0.0, None
    for _ in range(ANGLE_SEARCH_STEPS):
        if best is not None and hi - lo <= ANGLE_SEARCH_TOL:
            break
        mid = 0.5 * (lo + hi)
        if best is None and mid < floor:
            break          # below the smallest turn one can ask for: none (None)
        if valid(mid):
            best, lo = shown(mid), mid
        else:
            hi = mid
    return best


SHOWN_DEG = 0.1
"""The precision [deg] a largest turn is shown with (:class:`PlanInfeasible`'s message)."""


def shown(angle: float) -> float:
    """``angle`` [rad] rounded down to :data:`SHOWN_DEG` degrees, as the message shows it:
    the largest turn confirmed is the very number the user reads and may ask for. Before,
    31.53 deg was confirmed and "31.5 deg ... it plans VALID" printed, and a request of 31.5
    deg was refused (a theta_rate of 1 deg/s; near such limits the pipeline's answer is not
    monotonic in the angle; found by a hostile test)."""
    return math.radians(round(math.floor(math.degrees(angle) / SHOWN_DEG + 1e-9) * SHOWN_DEG, 1))

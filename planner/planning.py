"""From a caregiver's request to a checked, smoothed plan: the planner.

:class:`Planner` holds one bed's :class:`planner.strategies.PlanContext` (model, forward
model, stage constraints, the NLP built once) and plans a task with a strategy looked up by
name in :data:`STRATEGIES`:

* ``optimal`` (:mod:`planner.strategies.optimal`): the minimum-time NLP, smoothed by the
  ruckig chain, replayed and checked, re-planned with tightened margins if the check fails;
* ``thesis`` (:mod:`planner.strategies.thesis`): the thesis's sequential scheme (3.2)
  stepped by its controller (3.17)-(3.18), smoothed and checked the same way.

An infeasible request raises :class:`PlanInfeasible` (:mod:`planner.feasibility`) naming
the binding limits and, for a turn, the largest angle that can be planned.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .constraints import StageConstraints
from .document import build_document
from .errors import ParameterError
from .feasibility import PlanInfeasible, RestChecks, binding_rows
from .guess import SAFE_ALPHA_MARGIN, safe_alpha, safe_alpha_path
from .model.forward import ForwardModel
from .model.functions import BedModel
from .nlp import DEFAULT_INTERVALS, NLPSolution, RepositioningNLP, Weights
from .params import Bed, Limits, Patient
from .smoothing import CONTROL_RATE_HZ, MAX_SAMPLE_RATE_HZ, SmoothProfile
from .strategies import PlanContext, PlanResult, Strategy, optimal
from .strategies.optimal import OptimalStrategy
from .strategies.thesis import ThesisStrategy
from .tasks import Task, TaskSpec

__all__ = ["Planner", "PlanInfeasible", "PlanResult", "STRATEGIES", "build_document"]

STRATEGIES: dict[str, Strategy] = {s.name: s for s in (OptimalStrategy(), ThesisStrategy())}
"""The planning strategies by name."""


class Planner:
    """Plans for one bed. The NLP is built once (per knot count) and re-used for every
    patient, task and limit set; ``compiled``: see :class:`planner.strategies.PlanContext`.
    ``context`` is what the strategies plan with; the other
    attributes and methods reach into it."""

    def __init__(self, bed: Bed | None = None, n_intervals: int = DEFAULT_INTERVALS,
                 progress: Callable[[str], None] | None = None, compiled: bool | str | None = None):
        if bed is not None:      # plausible, as a bed file's is (found by a hostile test:
            if not isinstance(bed, Bed):    # Bed(arm1=60, arm2=60), centimetres typed as
                raise ParameterError("bed", bed, "must be a Bed (or None)")   # metres,
            bed.check_plausible()           # planned a VALID turn)
        self.context = PlanContext(bed, n_intervals, progress, compiled)

    # ------------------------------------------------------------------ the context
    @property
    def bed(self) -> Bed:
        return self.context.bed

    @property
    def model(self) -> BedModel:
        return self.context.model

    @property
    def forward(self) -> ForwardModel:
        return self.context.forward

    @property
    def stage(self) -> StageConstraints:
        return self.context.stage

    @property
    def rest(self) -> RestChecks:
        return self.context.rest

    @property
    def n_intervals(self) -> int:
        return self.context.n_intervals

    @property
    def nlp(self) -> RepositioningNLP:
        return self.context.nlp

    @property
    def progress(self) -> Callable[[str], None]:
        return self.context.progress

    @progress.setter
    def progress(self, fn: Callable[[str], None]) -> None:
        self.context.progress = fn

    # ------------------------------------------------------------------ planning
    def plan(self, task: Task, patient: Patient | None = None, limits: Limits | None = None,
             strategy: str = "optimal", weights: Weights = Weights(),
             rate_hz: float = CONTROL_RATE_HZ) -> PlanResult:
        """Plan ``task`` for ``patient`` under ``limits`` with the strategy named
        ``strategy`` (:data:`STRATEGIES`), sampled at ``rate_hz`` [Hz]; ``weights`` are the
        optimal strategy's objective weights. Raises :class:`PlanInfeasible`, and
        :class:`planner.errors.ParameterError` for an unknown strategy."""
        if strategy not in STRATEGIES:
            raise ParameterError("strategy", strategy,
                                 f"must be {' or '.join(STRATEGIES)}")
        # the types, named (found by a hostile test: a dict for the patient, or the
        # arguments swapped, was an AttributeError from deep inside)
        for name, value, kind in (("task", task, Task), ("patient", patient, Patient),
                                  ("limits", limits, Limits)):
            if not isinstance(value, kind) and (value is not None or name == "task"):
                raise ParameterError(name, value, f"must be a {kind.__name__}"
                                     + ("" if name == "task" else " (or None)"))
        for given in (patient, limits):   # plausible, as a file's are (a hostile test:
            if given is not None:         # Patient(mu=20.0) planned, execute refused it)
                given.check_plausible()
        # (found by a hostile test: 0 crashed the interpreter, a negative or NaN rate was a
        # bare error, 10 Hz a VALID plan that its document's check and the executor refused
        # for its sample spacing, 1e6 Hz ran for minutes)
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float, np.integer,
                                                                 np.floating)) \
                or not CONTROL_RATE_HZ <= rate_hz <= MAX_SAMPLE_RATE_HZ:
            raise ParameterError("rate_hz", rate_hz, f"must be a number of samples a second "
                                 f"from the control rate, {CONTROL_RATE_HZ:g}, to "
                                 f"{MAX_SAMPLE_RATE_HZ:g} [Hz] (the samples the bed executes "
                                 "are at most a control period apart)")
        return STRATEGIES[strategy].plan(self.context.for_task(task), task, patient or Patient(),
                                         limits or Limits(), rate_hz, weights=weights)

    def spec(self, task: Task, patient: Patient, limits: Limits) -> TaskSpec:
        """:meth:`planner.strategies.PlanContext.spec`."""
        return self.context.spec(task, patient, limits)

    def solve_nlp(self, task: Task, patient: Patient, limits: Limits,
                  weights: Weights = Weights(), slip_tightening: float = 0.0):
        """:func:`planner.strategies.optimal.solve_nlp`: ``(solution, spec, sheet, params)``."""
        return optimal.solve_nlp(self.context, task, patient, limits, weights, slip_tightening)

    def joint_knots(self, sol: NLPSolution, patient: Patient, sheet) -> dict:
        """:func:`planner.strategies.optimal.joint_knots`."""
        return optimal.joint_knots(self.context, sol, patient, sheet)

    @staticmethod
    def planned_pose(sol: NLPSolution, profile: SmoothProfile, t: np.ndarray):
        """:func:`planner.strategies.optimal.planned_pose`."""
        return optimal.planned_pose(sol, profile, t)

    # ------------------------------------------------------------------ feasibility
    def safe_alpha(self, phi: float, patient: Patient, limits: Limits,
                   margin: float = SAFE_ALPHA_MARGIN) -> float:
        """:func:`planner.guess.safe_alpha` for this bed [rad]."""
        return safe_alpha(self.model, phi, patient, limits, margin)

    def safe_alpha_path(self, phi: np.ndarray, patient: Patient, limits: Limits,
                        margin: float = SAFE_ALPHA_MARGIN) -> np.ndarray:
        """:func:`planner.guess.safe_alpha_path` for this bed [rad]."""
        return safe_alpha_path(self.model, phi, patient, limits, margin)

    def rest_rows(self, p, patient: Patient, limits: Limits, sheet) -> np.ndarray:
        """:meth:`planner.feasibility.RestChecks.rest_rows`."""
        return self.rest.rest_rows(p, patient, limits, sheet)

    def max_transfer_shift(self, task: Task, patient: Patient, limits: Limits) -> tuple[float, list[str]]:
        """:meth:`planner.feasibility.RestChecks.max_transfer_shift` [m]."""
        return self.rest.max_transfer_shift(task, patient, limits)

    def goal_rest_rows(self, task: Task, patient: Patient, limits: Limits, angle: float):
        """:meth:`planner.feasibility.RestChecks.goal_rest_rows`."""
        return self.rest.goal_rest_rows(task, patient, limits, angle)

    def static_turn_limit(self, task: Task, patient: Patient, limits: Limits) -> float:
        """:meth:`planner.feasibility.RestChecks.static_turn_limit` [rad]."""
        return self.rest.static_turn_limit(task, patient, limits)

    def binding_rows(self, sol: NLPSolution, spec: TaskSpec) -> list[str]:
        """:func:`planner.feasibility.binding_rows`."""
        return binding_rows(sol, spec)

    def largest_turn(self, task: Task, patient: Patient, limits: Limits,
                     weights: Weights = Weights()) -> float | None:
        """:func:`planner.strategies.optimal.largest_turn` [rad]."""
        return optimal.largest_turn(self.context, task, patient, limits, weights)

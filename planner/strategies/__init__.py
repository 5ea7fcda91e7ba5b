"""The planning strategies' common interface: what a strategy plans with, and what it returns.

A strategy turns a task into a checked plan document::

    strategy.plan(context, task, patient, limits, rate_hz, weights=None) -> PlanResult

``context`` (:class:`PlanContext`) holds what every strategy needs for one bed: the model
(:class:`planner.model.functions.BedModel`), its forward model, the stage constraints, the
rest checks (:class:`planner.feasibility.RestChecks`), the NLP (built on first use), the
joint acceleration function and the task specification. ``rate_hz`` [Hz] is the sampling
(control) rate; ``weights`` the NLP objective's weights (:class:`planner.nlp.Weights`), for
the strategies that have an objective.

The strategies themselves live in :mod:`planner.strategies.optimal` (the minimum-time NLP)
and :mod:`planner.strategies.thesis` (the thesis's sequential scheme, 3.2); they are
registered by name in :data:`planner.planning.STRATEGIES`. This module imports neither.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Protocol

import casadi as ca
import numpy as np

from ..constraints import StageConstraints
from ..errors import ParameterError
from ..feasibility import RestChecks
from ..function_cache import cached_functions
from ..guess import branch_alpha_max, safe_alpha
from ..model import trajectory as tr
from ..model.forward import ForwardModel
from ..model.functions import BedModel
from ..nlp import DEFAULT_INTERVALS, RepositioningNLP, Weights
from ..params import Bed, Limits, Patient
from ..plan import Plan
from ..tasks import Task, TaskSpec, task_spec

PlanResult = Plan
"""What a strategy returns: a :class:`planner.plan.Plan` (document, report, NLP solution,
attempts, timings)."""


def _build_qacc(bed: Bed) -> dict[str, ca.Function]:
    """``qacc``: :func:`planner.model.trajectory.joint_acceleration` as a function."""
    pdot, pacc = ca.SX.sym("pdot", 4), ca.SX.sym("pacc", 4)
    p, b, pat = ca.SX.sym("p", 4), ca.SX.sym("b"), ca.SX.sym("pat", 6)
    return {"qacc": ca.Function("qacc", [p, pdot, pacc, b, pat],
                                [tr.joint_acceleration(p, pdot, pacc, b, pat, bed)])}


class PlanContext:
    """Everything a strategy plans with for one bed (``bed``, default :class:`Bed`).

    ``model``, ``forward`` and ``stage`` are built here; ``nlp`` (``n_intervals``
    intervals) on first use and then re-used for every patient, task and limit set; it is
    compiled (cached C, :mod:`planner.nlp_codegen`) if ``compiled`` (``None``: when
    ``$CRADLE_NLP_CODEGEN`` is not ``0`` and a C compiler is found).
    ``progress(msg)`` reports what is being done. ``qacc(p, pdot, pacc, beta1, patient)``
    is the joint acceleration ``qddot`` [rad/s^2] by the chain rule
    (:func:`planner.model.trajectory.joint_acceleration`; ``p`` 4 pose, ``pdot`` [m/s,
    rad/s], ``pacc`` [m/s^2, rad/s^2], ``beta1`` [rad], ``patient`` the 6-vector of
    :meth:`planner.params.Patient.vector`)."""

    def __init__(self, bed: Bed | None = None, n_intervals: int = DEFAULT_INTERVALS,
                 progress: Callable[[str], None] | None = None, compiled: bool | str | None = None):
        if bed is not None and not isinstance(bed, Bed):   # (a hostile test: bed='sim' was
            raise ParameterError("bed", bed, "must be a Bed (or None: the nominal bed)")
        if isinstance(n_intervals, bool) or not isinstance(n_intervals, int) or n_intervals < 2:
            raise ParameterError("n_intervals", n_intervals, "must be a whole number of knot "
                                 "intervals, at least 2")  # a TypeError from dataclasses)
        self.bed = bed or Bed()
        self.compiled = compiled
        self.model = BedModel(self.bed)
        self.forward = ForwardModel(self.model)
        self.stage = StageConstraints(self.bed)
        self.rest = RestChecks(self.bed, self.model, self.stage)
        self.n_intervals = n_intervals
        self.progress = progress or (lambda msg: None)
        self._nlp: RepositioningNLP | None = None
        self.qacc = cached_functions("qacc", self.bed, lambda: _build_qacc(self.bed),
                                     compiled=True)["qacc"]

    _parent: PlanContext | None = None

    def for_task(self, task: Task) -> PlanContext:
        """The context to plan ``task`` with: this one, or for a task that starts from a
        known sheet state (:attr:`planner.tasks.StartState.sheet`) a view of it sharing
        everything (the NLP too) but a model whose
        :meth:`~planner.model.functions.BedModel.reference_sheet` at the start pose is that
        sheet state, so every strategy starts from it."""
        if task.start is None or task.start.sheet is None:
            return self
        view = copy.copy(self)
        view._parent = self._parent or self
        view.model = _StartSheetModel(self.model, task.start.p, task.start.sheet)
        return view

    @property
    def nlp_built(self) -> bool:
        """Whether :attr:`nlp` has been built (a plan that builds it reports the build time)."""
        if self._parent is not None:
            return self._parent.nlp_built
        return self._nlp is not None

    @property
    def nlp(self) -> RepositioningNLP:
        """The NLP for this bed, built once (a few seconds; its ``build_time_s`` [s])."""
        if self._parent is not None:
            return self._parent.nlp
        if self._nlp is None:
            self.progress(f"building the NLP for this bed ({self.n_intervals} intervals, once)")
            self._nlp = RepositioningNLP(self.bed, self.n_intervals, compiled=self.compiled,
                                         progress=self.progress)
        return self._nlp

    def spec(self, task: Task, patient: Patient, limits: Limits) -> TaskSpec:
        """Start and goal of ``task`` (:func:`planner.tasks.task_spec`); a supine task starts
        held at the statically safe alpha of its tilt (:func:`planner.guess.safe_alpha`),
        at most :func:`planner.guess.branch_alpha_max` (on the flat pose's side of the
        fold, where a turn by that angle leaves the patient; from the other side no
        quasi-static motion reaches the supine pose); a
        task with a start state starts there (:attr:`planner.tasks.Task.start`)."""
        start_alpha = None
        if task.kind == "supine" and task.start is None:
            start_alpha = safe_alpha(self.model, task.sign * task.angle, patient, limits)
            p0 = task_spec(task, patient, self.bed, limits, start_alpha).p_start
            start_alpha = max(min(start_alpha, branch_alpha_max(self.model, p0, patient,
                                                                limits)), limits.alpha_min)
        return task_spec(task, patient, self.bed, limits, start_alpha)


class _StartSheetModel(BedModel):
    """``model`` (its functions shared, nothing rebuilt) whose reference sheet at the pose
    ``p`` is ``sheet``: the sheet state a task starting there really has."""

    def __init__(self, model: BedModel, p, sheet):  # noqa: D107 - no BedModel.__init__
        self.__dict__.update(model.__dict__)
        self._start_p = np.asarray(p, float)
        self._start_sheet = np.asarray(sheet, float)

    def reference_sheet(self, p, patient, limits=None) -> np.ndarray:
        if np.array_equal(np.asarray(p, float), self._start_p):
            return self._start_sheet.copy()
        return super().reference_sheet(p, patient, limits)


class Strategy(Protocol):
    """A planning strategy, registered under ``name``."""

    name: str

    def plan(self, context: PlanContext, task: Task, patient: Patient, limits: Limits,
             rate_hz: float, weights: Weights | None = None) -> PlanResult:
        """Plan ``task``: smoothed, replayed and checked, as a plan document. Raises
        :class:`planner.feasibility.PlanInfeasible`."""
        ...

"""A plan executed on the virtual bed: the executor over a fresh
:class:`~runtime.sim.virtual_bed.VirtualBed` whose true patient, sensors and disturbances
come from a :class:`~runtime.sim.scenario.Scenario`."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from planner.errors import ParameterError
from planner.model.functions import BedModel
from planner.params import Patient
from planner.plan import Plan, as_document
from planner.planfile import plan_objects

from .executor import SETTLE_S, ExecutionResult, Executor
from .replan import ReplanWorker
from .sim.scenario import Scenario
from .sim.virtual_bed import VirtualBed
from .supervisor import SupervisorConfig

logger = logging.getLogger(__name__)


def execute_on_virtual_bed(plan: Plan | dict, scenario: Scenario | None = None, mode: str = "qp",
                           log_path: str | Path | None = None,
                           progress: Callable[[str], None] | None = None,
                           tick_hook: Callable[[Executor, float], None] | None = None,
                           patient: Patient | None = None,
                           supervisor: SupervisorConfig | None = None,
                           replan_on_slip: bool = True,
                           replan_worker: ReplanWorker | None = None,
                           relieve_on_slip: bool = True,
                           weight_check: bool = True) -> ExecutionResult:
    """Run ``plan`` (a :class:`~planner.plan.Plan` or its document) on the virtual
    bed under ``scenario`` (default: the nominal one), with the executor in ``mode``
    (``qp``, ``open`` or ``thesis``); the per-tick log goes to ``log_path`` when given;
    ``tick_hook`` is the executor's (an operator's stop: :mod:`runtime.operator_stop`).
    ``patient``: the patient on the bed (default: the plan's), the executor's configured
    patient and the virtual bed's nominal one (its start check refuses a plan made for
    another); ``supervisor``: the supervisor's thresholds; ``replan_on_slip`` and
    ``replan_worker``: the executor's (after a slip: re-plan the rest of the task, in this
    worker process if given); ``relieve_on_slip``: the executor's (the stop of a detected
    slip turns the joints towards more margin first, :mod:`runtime.slip_stop`);
    ``weight_check``: the executor's (where the patient's weight lies, measured before
    anything moves, :mod:`runtime.weight_check`; off only to study the later checks)."""
    doc = _plan_document(plan)
    scenario = scenario if scenario is not None else Scenario()
    for value, kind, name in ((scenario, Scenario, "scenario"), (patient, Patient, "patient"),
                              (supervisor, SupervisorConfig, "supervisor")):
        if value is not None and not isinstance(value, kind):   # (a dict or the class: an
            # AttributeError from deep inside, found by a hostile test)
            raise ParameterError(name, value, f"must be a {kind.__name__} (or None)")
    for value, name in ((replan_on_slip, "replan_on_slip"), (relieve_on_slip, "relieve_on_slip"),
                        (weight_check, "weight_check")):
        if not isinstance(value, bool):      # ('no' counted as true: a hostile test)
            raise ParameterError(name, value, "must be True or False")
    for value, name in ((progress, "progress"), (tick_hook, "tick_hook")):
        if value is not None and not callable(value):
            raise ParameterError(name, value, "must be a function (or None)")
    if log_path is not None and not isinstance(log_path, (str, Path)):
        raise ParameterError("log_path", log_path, "must be a path (str or pathlib.Path)")
    plan_patient, bed, limits = plan_objects(doc)
    patient = patient or plan_patient
    late = scenario.events_after(float(doc["samples"]["t"][-1]) + SETTLE_S)
    if late:    # (found by a hostile test: a push timed in milliseconds never came, and the
        # run "completed, slip 0")
        logger.warning("the scenario's %s %s after the run's end (%.2f s): never in this run "
                       "(times in milliseconds?)", ", ".join(late),
                       "begins" if len(late) == 1 else "begin",
                       float(doc["samples"]["t"][-1]) + SETTLE_S)
    model = BedModel(bed)
    device = VirtualBed(model, patient, limits, scenario, doc["samples"]["p"][0])
    return Executor(doc, device, patient=patient, model=model, mode=mode, log_path=log_path,
                    progress=progress, tick_hook=tick_hook, supervisor=supervisor,
                    replan_on_slip=replan_on_slip, replan_worker=replan_worker,
                    relieve_on_slip=relieve_on_slip, weight_check=weight_check).run()


def _plan_document(plan) -> dict:
    """The plan document of ``plan`` (a :class:`~planner.plan.Plan` or a document), else a
    :class:`ParameterError` (a file name, None: a TypeError from deep inside before)."""
    missing = [k for k in ("task", "patient", "bed", "limits", "samples") if k not in plan] \
        if isinstance(plan, dict) else []
    if not isinstance(plan, (Plan, dict)) or missing:
        raise ParameterError("plan", plan if not isinstance(plan, dict) else "{...}",
                             "must be a Plan or a plan document (planner.planfile.load of "
                             "a plan file)" + (f"; missing {', '.join(missing)}" if missing
                                               else ""))
    return as_document(plan)


def execute_then_hold(plan: Plan | dict, scenario: Scenario, hold_s: float = 3.0,
                      **executor_kw) -> tuple[ExecutionResult, VirtualBed]:
    """Run ``plan`` on a fresh virtual bed under ``scenario`` without re-plan (the
    executor's other keywords: ``executor_kw``), then let the bed hold ``hold_s`` [s] more
    where the run left it, in 10 ms steps (the scenario's disturbances go on): ``(result,
    bed)``, the bed's :attr:`~runtime.sim.virtual_bed.VirtualBed.slip_total` and
    ``margin_true`` those after the hold."""
    doc = _plan_document(plan)
    patient, bed_geometry, limits = plan_objects(doc)
    model = BedModel(bed_geometry)
    bed = VirtualBed(model, patient, limits, scenario, doc["samples"]["p"][0])
    result = Executor(doc, bed, model=model, replan_on_slip=False, **executor_kw).run()
    t = bed.now()
    for k in range(int(round(hold_s / 0.01))):
        bed.wait_until(t + 0.01 * (k + 1))
    return result, bed

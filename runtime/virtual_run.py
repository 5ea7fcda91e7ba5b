"""A plan executed on the virtual bed: the executor over a fresh
:class:`~runtime.sim.virtual_bed.VirtualBed` whose true patient, sensors and disturbances
come from a :class:`~runtime.sim.scenario.Scenario`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from planner.model.functions import BedModel
from planner.params import Patient
from planner.plan import Plan, as_document
from planner.planfile import plan_objects

from .executor import ExecutionResult, Executor
from .replan import ReplanWorker
from .sim.scenario import Scenario
from .sim.virtual_bed import VirtualBed
from .supervisor import SupervisorConfig


def execute_on_virtual_bed(plan: Plan | dict, scenario: Scenario | None = None, mode: str = "qp",
                           log_path: str | Path | None = None,
                           progress: Callable[[str], None] | None = None,
                           tick_hook: Callable[[Executor, float], None] | None = None,
                           patient: Patient | None = None,
                           supervisor: SupervisorConfig | None = None,
                           replan_on_slip: bool = True,
                           replan_worker: ReplanWorker | None = None,
                           relieve_on_slip: bool = True) -> ExecutionResult:
    """Run ``plan`` (a :class:`~planner.plan.Plan` or its document) on the virtual
    bed under ``scenario`` (default: the nominal one), with the executor in ``mode``
    (``qp``, ``open`` or ``thesis``); the per-tick log goes to ``log_path`` when given;
    ``tick_hook`` is the executor's (an operator's stop: :mod:`runtime.operator_stop`).
    ``patient``: the patient on the bed (default: the plan's), the executor's configured
    patient and the virtual bed's nominal one (its start check refuses a plan made for
    another); ``supervisor``: the supervisor's thresholds; ``replan_on_slip`` and
    ``replan_worker``: the executor's (after a slip: re-plan the rest of the task, in this
    worker process if given); ``relieve_on_slip``: the executor's (the stop of a detected
    slip turns the joints towards more margin first, :mod:`runtime.slip_stop`)."""
    doc = as_document(plan)
    scenario = scenario if scenario is not None else Scenario()
    plan_patient, bed, limits = plan_objects(doc)
    patient = patient or plan_patient
    model = BedModel(bed)
    device = VirtualBed(model, patient, limits, scenario, doc["samples"]["p"][0])
    return Executor(doc, device, patient=patient, model=model, mode=mode, log_path=log_path,
                    progress=progress, tick_hook=tick_hook, supervisor=supervisor,
                    replan_on_slip=replan_on_slip, replan_worker=replan_worker,
                    relieve_on_slip=relieve_on_slip).run()


def execute_then_hold(plan: Plan | dict, scenario: Scenario, hold_s: float = 3.0,
                      **executor_kw) -> tuple[ExecutionResult, VirtualBed]:
    """Run ``plan`` on a fresh virtual bed under ``scenario`` without re-plan (the
    executor's other keywords: ``executor_kw``), then let the bed hold ``hold_s`` [s] more
    where the run left it, in 10 ms steps (the scenario's disturbances go on): ``(result,
    bed)``, the bed's :attr:`~runtime.sim.virtual_bed.VirtualBed.slip_total` and
    ``margin_true`` those after the hold."""
    doc = as_document(plan)
    patient, bed_geometry, limits = plan_objects(doc)
    model = BedModel(bed_geometry)
    bed = VirtualBed(model, patient, limits, scenario, doc["samples"]["p"][0])
    result = Executor(doc, bed, model=model, replan_on_slip=False, **executor_kw).run()
    t = bed.now()
    for k in range(int(round(hold_s / 0.01))):
        bed.wait_until(t + 0.01 * (k + 1))
    return result, bed

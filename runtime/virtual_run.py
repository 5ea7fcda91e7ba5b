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

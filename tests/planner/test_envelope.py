"""A representative subset of the planner's envelope (issue 11): each request plans VALID
or raises PlanInfeasible naming the binding limits and, for a turn, a largest angle that
the whole pipeline then plans VALID. Slow: a search for the largest turn takes minutes.
``make bench`` prints the whole envelope (bench/planner_bench.py, envelope)."""

from __future__ import annotations

import math

import pytest

from planner.feasibility import PlanInfeasible
from planner.params import Limits, Patient
from planner.planning import Planner
from planner.tasks import Task

pytestmark = pytest.mark.slow

SMALL = Patient(a=0.15, b=0.10, mass=55.0)
LARGE = Patient(a=0.22, b=0.13, mass=110.0)


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner()


def valid_or_named(planner: Planner, task: Task, patient: Patient, limits: Limits) -> str:
    try:
        plan = planner.plan(task, patient, limits)
    except PlanInfeasible as exc:
        assert exc.binding and all(isinstance(b, str) and b for b in exc.binding)
        assert exc.largest_angle is not None, f"{task}: no largest angle ({exc.binding})"
        assert 0 < exc.largest_angle < task.angle
        smaller = Task.turn(task.side, math.degrees(exc.largest_angle), task.x_start)
        assert planner.plan(smaller, patient, limits).valid
        return "infeasible"
    assert plan.valid, plan.summary
    return "valid"


@pytest.mark.parametrize("label, task, patient, limits", [
    ("small patient, 60 deg", Task.turn("left", 60.0), SMALL, Limits()),
    ("large patient, 40 deg", Task.turn("right", 40.0), LARGE, Limits()),
    ("mu 0.35, FoS 2, 70 deg", Task.turn("left", 70.0), Patient(mu=0.35),
     Limits(factor_of_safety=2.0)),
])
def test_envelope_request_is_valid_or_infeasible_with_a_plannable_largest_angle(
        planner, label, task, patient, limits):
    assert valid_or_named(planner, task, patient, limits) in ("valid", "infeasible"), label


@pytest.mark.slow
def test_supine_from_80_degrees_ends_in_a_documented_outcome(planner):
    """The replay's forward model stalls on the way back from 80 deg (Newton residual ~2e-7
    against its 1e-11 tolerance): the check names it (``replay_unconverged``) instead of
    raising, and the request ends VALID or as PlanInfeasible (exit 3), never as a
    SolverError (the undocumented exit 1). Measured: PlanInfeasible after the re-plans,
    in about a minute (issue 11's "a few seconds" is not met here)."""
    try:
        plan = planner.plan(Task.supine("left", 80.0))
    except PlanInfeasible as exc:
        assert exc.binding
    else:
        assert plan.valid

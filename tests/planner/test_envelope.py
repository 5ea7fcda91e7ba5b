"""A representative subset of the planner's envelope (issue 11): each request plans VALID
or raises PlanInfeasible naming the binding limits and, for a turn, a largest angle that
the whole pipeline then plans VALID. Slow: a search for the largest turn takes minutes.
``make bench`` prints the whole envelope (bench/planner_bench.py, envelope)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.feasibility import PlanInfeasible
from planner.guess import fold_sign
from planner.params import Limits, Patient
from planner.planning import Planner
from planner.tasks import Task

pytestmark = pytest.mark.slow

SMALL = Patient(a=0.15, b=0.10, mass=55.0)
LARGE = Patient(a=0.22, b=0.13, mass=110.0)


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


def test_supine_from_80_degrees_starts_below_the_fold_and_plans_valid_at_once(planner):
    """A supine from 80 deg used to start at the statically safe alpha (65.5 deg), across
    the fold of the equilibrium from the supine pose (planner.guess): every motion crossed
    it, ruckig's small departures were amplified a thousand-fold through J^-1 (phi_acc
    +1600), the replay lost the plan, the re-plans crushed the limits and the request ran
    for more than nine minutes. It now starts on the flat pose's side (where a turn by 80
    deg leaves the patient) and plans VALID with one NLP solve."""
    spec = planner.spec(Task.supine("left", 80.0), Patient(), Limits())
    assert spec.p_start[3] < math.radians(50.0)
    plan = planner.plan(Task.supine("left", 80.0))
    assert plan.valid and plan.summary["attempts"] == 1, plan.summary


def test_a_large_turn_at_high_friction_stays_below_the_fold_and_plans_valid(planner):
    """At mu 0.35 the minimum-time turn by 80 deg used to keep alpha high and cross the fold
    near phi 74 deg from both guesses, and the request was refused (PlanInfeasible
    ``fold``, "largest 72.5 deg") although the plan for mu 0.2 is valid for mu 0.35 too.
    With the NLP's alpha ceiling below the fold (planner.fold) it plans VALID in one
    attempt, every sample on the flat pose's side."""
    plan = planner.plan(Task.turn("left", 80.0), Patient(mu=0.35), Limits())
    assert plan.valid and plan.summary["attempts"] == 1, plan.summary
    p = np.asarray(plan.doc["samples"]["p"])
    assert p[-1, 2] == pytest.approx(math.radians(80.0), abs=1e-6)
    side = fold_sign(planner.model, p[::10], Patient(mu=0.35), np.asarray(plan.doc["sheet"]))
    assert np.all(side == side[0])


def test_the_way_of_a_turn_must_hold_at_rest(planner):
    """At mu 0.1 (FoS 1.5) the body rests at 80 deg but at no inclination from 42 to 70
    deg: the way is checked at every 2.5 deg (planner.feasibility.RestChecks.path_rest_rows);
    with the planned friction every inclination of the envelope's turns rests."""
    first, rows = planner.rest.path_rest_rows(Task.turn("left", 80.0), Patient(mu=0.1),
                                              Limits())
    assert first == pytest.approx(math.radians(42.5)) and rows[0] == "no_slip_-"
    assert planner.rest.goal_rest_rows(Task.turn("left", 80.0), Patient(mu=0.1), Limits(),
                                       math.radians(80.0))[0]
    assert planner.rest.path_rest_rows(Task.turn("left", 80.0), Patient(), Limits()) == (None, [])


@pytest.mark.parametrize("mu, a, b, mass", [(0.1, 0.18, 0.11, 75.0), (0.1, 0.22, 0.13, 110.0),
                                          (0.12, 0.22, 0.13, 110.0), (0.1, 0.15, 0.10, 55.0),
                                          (0.35, 0.18, 0.11, 75.0)])
def test_the_way_of_a_turn_is_what_the_goal_check_says_at_each_inclination(planner, mu, a, b,
                                                                           mass):
    """path_rest_rows (the first alpha at every inclination first, then every alpha only
    where that one does not hold) answers as goal_rest_rows asked at each inclination of
    its 2.5-degree grid: the first that cannot rest, with the same rows (at 42.5, 40 and 50
    deg for the first three), or none."""
    from planner.feasibility import PATH_REST_STEP

    patient, limits, task = Patient(mu=mu, a=a, b=b, mass=mass), Limits(), Task.turn("left", 80.0)
    first, rows = planner.rest.path_rest_rows(task, patient, limits)
    want = (None, [])
    for k in range(1, int(round(task.angle / PATH_REST_STEP)) + 1):
        ok, bad = planner.rest.goal_rest_rows(task, patient, limits, k * PATH_REST_STEP)
        if not ok:
            want = (k * PATH_REST_STEP, bad)
            break
    assert (first is None) == (want[0] is None)
    if first is not None:
        assert first == pytest.approx(want[0]) and rows == want[1] and rows


def test_a_turn_through_inclinations_that_cannot_hold_is_refused_with_a_largest_angle(planner):
    """It used to take three IPOPT solves of 150 iterations for the request and a bisection
    with failing candidates (309 s wall under load); now refused before any solve of the
    request, the largest turn searched from just below the static limit."""
    with pytest.raises(PlanInfeasible) as info:
        planner.plan(Task.turn("left", 80.0), Patient(mu=0.1), Limits())
    assert "no rest at 42.5 deg on the way" in str(info.value)
    assert info.value.binding[0] == "no_slip_-" and info.value.exit_code == 3
    largest = info.value.largest_angle
    assert math.radians(39.0) < largest < math.radians(42.5)
    assert planner.plan(Task.turn("left", math.degrees(largest)), Patient(mu=0.1),
                        Limits()).valid

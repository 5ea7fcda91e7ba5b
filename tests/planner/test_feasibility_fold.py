"""The fold of the quasi-static equilibrium (planner.guess), the bounded tightening of a
re-plan and the largest-turn search's bracket (issue 11, item 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.feasibility import (
    ANGLE_SEARCH_TOL,
    VERIFY_BACKOFF_FACTOR,
    VERIFY_BACKOFFS,
    PlanInfeasible,
    confirm_largest_turn,
    largest_nlp_turn,
    shown,
)
from planner.guess import branch_alpha_max, fold_sign
from planner.model.functions import BedModel
from planner.params import Bed, Limits, Patient
from planner.strategies.optimal import MIN_TIGHTENING_FACTOR, tighten
from planner.tasks import Task, task_spec

DEG = math.pi / 180


@pytest.fixture(scope="module")
def model() -> BedModel:
    return BedModel(Bed())


def pose_at(phi_deg: float, alpha_deg: float, patient: Patient) -> np.ndarray:
    """The pose hung at ``phi_deg`` (0: supine) with the sheet angle ``alpha_deg``."""
    spec = task_spec(Task.supine("left", max(phi_deg, 1.0)), patient, Bed(), Limits())
    p = (spec.p_start if phi_deg > 0 else spec.p_goal).copy()
    p[3] = alpha_deg * DEG
    return p


def test_the_fold_separates_a_high_alpha_at_80_degrees_from_the_flat_pose(model):
    """At phi 80 deg the default patient's dq/dp is singular near alpha 52 deg: alpha 65.5
    deg (the statically safe alpha at mu 0.2, FoS 1.5, where a supine used to start) is on
    the other side of it from the flat pose and from alpha 25 deg (where a turn by 80 deg
    ends), so no quasi-static motion joins them."""
    pat = Patient()
    signs = {}
    for phi, alpha in ((0.0, 100.0), (80.0, 25.0), (80.0, 65.5)):
        p = pose_at(phi, alpha, pat)
        signs[(phi, alpha)] = fold_sign(model, p, pat, model.reference_sheet(p, pat))[0]
    assert signs[(0.0, 100.0)] == signs[(80.0, 25.0)] != signs[(80.0, 65.5)]


def test_branch_alpha_max_is_below_the_fold_and_the_whole_range_at_small_angles(model):
    pat, lim = Patient(), Limits()
    a80 = branch_alpha_max(model, pose_at(80.0, 90.0, pat), pat, lim)
    assert 40 * DEG < a80 < 55 * DEG
    p = pose_at(80.0, a80 / DEG + 5.0 - 0.5, pat)    # just below the fold: the flat side
    flat = pose_at(0.0, 100.0, pat)
    assert (fold_sign(model, p, pat, model.reference_sheet(p, pat))[0]
            == fold_sign(model, flat, pat, model.reference_sheet(flat, pat))[0])
    assert branch_alpha_max(model, pose_at(50.0, 90.0, pat), pat, lim) == lim.alpha_max


def test_tightening_is_bounded_per_replan():
    """A replay that exceeds phi_acc 1600-fold (a motion across the fold) lowered the limit
    to 6e-4 of itself, and the NLP then ran for many minutes."""
    lim = Limits()
    out = tighten(lim, [{"limit": "phi_acc+", "excess": 1600.0},
                        {"limit": "theta_rate_1+", "excess": 0.02}])
    assert out.phi_acc == pytest.approx(MIN_TIGHTENING_FACTOR * lim.phi_acc)
    assert out.theta_rate == pytest.approx(0.95 * lim.theta_rate)   # the smaller factor
    assert out.com_speed == pytest.approx(0.95 * lim.com_speed)


def test_largest_turn_search_tries_the_hint_and_stops_at_its_tolerance():
    """A turn feasible up to 72.5 deg, hinted at 71.6: the upper bound, the hint, then
    bisection of [71.6, 80] down to ANGLE_SEARCH_TOL."""
    tried = []

    def solves(task):
        tried.append(task.angle)
        return task.angle <= 72.5 * DEG

    best = largest_nlp_turn(solves, 90 * DEG, Task.turn("left", 80.0), hint=71.6 * DEG)
    assert tried[:2] == [80 * DEG, 71.6 * DEG]
    assert 72.5 * DEG - ANGLE_SEARCH_TOL <= best <= 72.5 * DEG
    assert len(tried) <= 6


def test_largest_turn_search_does_not_retry_a_request_known_to_fail():
    tried = []

    def solves(task):
        tried.append(task.angle)
        return task.angle <= 60 * DEG

    best = largest_nlp_turn(solves, 90 * DEG, Task.turn("left", 70.0), hint=0.97 * 70 * DEG,
                            upper_fails=True)
    assert 70 * DEG not in tried and tried[0] == pytest.approx(0.97 * 70 * DEG)
    assert 60 * DEG - ANGLE_SEARCH_TOL <= best <= 60 * DEG
    # a static limit below the request is still tried: it is not the request
    tried.clear()
    assert largest_nlp_turn(solves, 55 * DEG, Task.turn("left", 70.0), upper_fails=True) \
        == 55 * DEG
    assert tried == [55 * DEG]


def test_a_binding_static_limit_is_not_tried_when_a_hint_lies_below_it():
    """A static limit below the request, hinted just below it (largest_turn's hint): the
    limit itself is not solved (its goal rests at one alpha with nothing to spare; at mu 0.1
    its failed solves cost 3.5 s of the 6.75 s `cradle plan` took), the search starts at the
    hint and bisects up to the tolerance."""
    tried = []

    def solves(task):
        tried.append(task.angle)
        return task.angle <= 41.2 * DEG

    best = largest_nlp_turn(solves, 41.5 * DEG, Task.turn("left", 60.0), hint=40.5 * DEG)
    assert 41.5 * DEG not in tried and tried[0] == pytest.approx(40.5 * DEG)
    assert 40.5 * DEG <= best <= 41.2 * DEG
    # without a hint the static limit is still the first candidate
    tried.clear()
    largest_nlp_turn(solves, 41.5 * DEG, Task.turn("left", 60.0))
    assert tried[0] == pytest.approx(41.5 * DEG)


def test_the_largest_turn_is_confirmed_below_the_back_offs_not_reported_as_none():
    """Found by trying ``--knots 10`` at mu 0.1, FoS 2: the NLP solved up to 27.1 deg, the
    whole pipeline refused it and its back-offs (to 24.7 deg), and the answer was "no turn
    at all can be planned" although 20 deg plans VALID. Below the back-offs a bisection now
    finds the largest turn the pipeline plans, within the search's tolerance."""
    tried = []

    def plans_valid(task):
        tried.append(task.angle)
        if task.angle > 25 * DEG:
            raise PlanInfeasible("turn", ["deviation_from_plan"])
        return task.angle <= 20.0 * DEG

    task = Task.turn("left", 40.0)
    best = confirm_largest_turn(27.1 * DEG, plans_valid, task)
    backoffs = [27.1 * DEG * VERIFY_BACKOFF_FACTOR ** i for i in range(VERIFY_BACKOFFS)]
    assert tried[:VERIFY_BACKOFFS] == pytest.approx([shown(b) for b in backoffs])
    assert 20.0 * DEG - ANGLE_SEARCH_TOL <= best <= 20.0 * DEG
    # the first that plans is taken as it is; nothing that plans: None
    tried.clear()
    assert confirm_largest_turn(19.0 * DEG, plans_valid, task) == 19.0 * DEG and len(tried) == 1
    assert confirm_largest_turn(27.1 * DEG, lambda t: False, task) is None
    assert confirm_largest_turn(None, plans_valid, task) is None


def test_no_largest_turn_below_the_smallest_one_can_ask_for():
    """Found by a hostile test: with a tight jerk limit the search named 0.3 deg, a turn
    --angle-deg refuses (at least 1 deg). Below MIN_TURN_DEG the search stops: None."""
    from planner.params import MIN_TURN_DEG

    tried = []

    def plans_valid(task):
        tried.append(task.angle)
        return task.angle <= 0.3 * DEG

    assert confirm_largest_turn(26.6 * DEG, plans_valid, Task.turn("left", 30.0)) is None
    assert min(tried) >= MIN_TURN_DEG * DEG
    tried.clear()       # a candidate below it, or back-offs that would pass below it
    assert confirm_largest_turn(0.5 * DEG, plans_valid, Task.turn("left", 30.0)) is None
    assert confirm_largest_turn(1.02 * DEG, plans_valid, Task.turn("left", 30.0)) is None
    assert min(tried) >= MIN_TURN_DEG * DEG
    e = PlanInfeasible("turn by 30.0 deg", ["deviation_from_plan"])
    assert e.largest_angle is None and "no turn of 1 deg or more" in e.hint


def test_the_largest_turn_confirmed_is_the_number_shown():
    """Found by a hostile test (theta_rate 1 deg/s): 31.53 deg was confirmed VALID and
    "31.5 deg ... it plans VALID" printed, and a request of 31.5 deg was refused: near
    such limits the pipeline's answer is not monotonic in the angle. Every angle tried is
    the one shown, rounded down to 0.1 deg, the very request `--angle-deg 31.5` makes."""
    tried = []

    def plans_valid(task):
        tried.append(task.angle)
        return task.angle == Task.turn("left", 31.5).angle      # 31.53 would not

    best = confirm_largest_turn(31.53 * DEG, plans_valid, Task.turn("left", 80.0))
    assert best == Task.turn("left", 31.5).angle and tried == [best]
    err = PlanInfeasible("turn by 80.0 deg", ["clearance"], best)
    assert "is 31.5 deg" in err.hint and err.details()["largest_angle_deg"] == 31.5
    assert shown(math.radians(29.99999)) == Task.turn("left", 29.9).angle
    assert shown(math.radians(30.0)) == Task.turn("left", 30.0).angle

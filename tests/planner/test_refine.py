"""The NLP's motion between its knots (planner.refine) and plans of few knots smoothed
through it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.knots import DEFAULT_INTERVALS
from planner.model import statics as st
from planner.nlp import triple_integrator_step
from planner.planning import Planner
from planner.refine import SMOOTHING_SEGMENTS, refined, refinement
from planner.strategies.optimal import NO_SLIP_MARGIN, no_slip_margin
from planner.tasks import Task


def test_refinement_counts():
    assert SMOOTHING_SEGMENTS == 100
    assert [refinement(n) for n in (100, 150, 50, 34, 33, 30, 25, 20, 1)] == \
        [1, 1, 2, 3, 4, 4, 4, 5, 100]


def test_no_slip_margin_grows_with_the_interval():
    assert no_slip_margin(100) == NO_SLIP_MARGIN
    assert no_slip_margin(200) == NO_SLIP_MARGIN            # never less than at 100
    assert no_slip_margin(50) == pytest.approx(4 * NO_SLIP_MARGIN)
    assert no_slip_margin(30) == pytest.approx(NO_SLIP_MARGIN * (100 / 30) ** 2)


@pytest.fixture(scope="module")
def coarse(planner, turn_plan):
    """The session's planner (the default 30 knots) and its 30-degree left turn."""
    assert planner.n_intervals == DEFAULT_INTERVALS == 30
    return planner, turn_plan


def test_refined_is_the_nlp_motion_between_its_knots(coarse, patient):
    planner, plan = coarse
    sol = plan.nlp
    assert refined(sol, None, 1) is sol
    m = 4
    fine = refined(sol, lambda phi, alpha: planner.model.solve_beta1(phi, alpha, patient), m)
    N = len(sol.jerk)
    assert fine.x.shape == (N * m + 1, 12) and fine.jerk.shape == (N * m, 4)
    assert fine.beta1.shape == (N * m + 1,) and fine.duration == sol.duration
    np.testing.assert_allclose(fine.t, np.linspace(0, sol.duration, N * m + 1), rtol=0, atol=1e-12)
    # the NLP's own knots unchanged
    np.testing.assert_array_equal(fine.x[::m], sol.x)
    np.testing.assert_array_equal(fine.beta1[::m], sol.beta1)
    np.testing.assert_array_equal(fine.jerk[::m], sol.jerk)
    # each sub-knot one sub-interval of the interval's constant jerk after the one before,
    # and the last sub-interval of each interval lands on the NLP's next knot (its defect
    # constraint, to IPOPT's tolerance)
    hs = sol.duration / (N * m)
    X, J = fine.x, fine.jerk
    p, v, a = triple_integrator_step(X[:-1, 0:4], X[:-1, 4:8], X[:-1, 8:12], J, hs)
    np.testing.assert_allclose(np.hstack([p, v, a]), X[1:], rtol=0, atol=1e-7)
    # between the knots beta1 is the equilibrium (2.21): the moment residual vanishes
    pv = patient.vector()
    inner = np.arange(len(fine.t)) % m != 0
    res = [float(st.moment_residual(x[2], x[3], b, pv)) for x, b in zip(fine.x[inner],
                                                                        fine.beta1[inner])]
    assert max(abs(r) for r in res) < 1e-9
    # and it moves smoothly from the NLP's knots' values (no other root)
    assert np.max(np.abs(np.diff(fine.beta1))) < 0.05


def test_a_plan_of_30_knots_keeps_the_duration_of_100(coarse):
    """Smoothed through the refined motion, 30 knots plan the default turn in one attempt
    as long as 100 knots do, to 1 % (unrefined: 7.10 s against 6.66 s)."""
    _, plan = coarse
    ref = Planner(n_intervals=100).plan(Task("turn", "left", math.radians(30.0))).summary
    s = plan.summary
    assert s["valid"] and s["attempts"] == 1 and ref["valid"]
    assert abs(s["duration_s"] / ref["duration_s"] - 1) < 0.01
    # the plan's knots are the refined ones: 4 sub-intervals of each of the 30
    assert len(plan.doc["knots"]["t"]) == 30 * 4 + 1
    assert len(plan.nlp.t) == 31


def test_time_scaled_is_the_same_motion_slower(coarse):
    """time_scaled(sol, s): knots at s t, the same poses, rates / s, accelerations / s^2,
    jerks / s^3, and still the triple integrator's motion (each knot one interval of its
    constant jerk after the one before)."""
    from planner.refine import time_scaled

    _, plan = coarse
    sol = plan.nlp
    assert time_scaled(sol, 1.0) is sol
    s = 1.7
    slow = time_scaled(sol, s)
    np.testing.assert_allclose(slow.t, s * sol.t, rtol=1e-15)
    assert slow.duration == pytest.approx(s * sol.duration, rel=1e-15)
    np.testing.assert_array_equal(slow.x[:, 0:4], sol.x[:, 0:4])
    np.testing.assert_allclose(slow.x[:, 4:8], sol.x[:, 4:8] / s, rtol=1e-15)
    np.testing.assert_allclose(slow.x[:, 8:12], sol.x[:, 8:12] / s ** 2, rtol=1e-15)
    np.testing.assert_allclose(slow.jerk, sol.jerk / s ** 3, rtol=1e-15)
    np.testing.assert_array_equal(slow.beta1, sol.beta1)
    h = slow.duration / len(slow.jerk)
    X = slow.x
    p, v, a = triple_integrator_step(X[:-1, 0:4], X[:-1, 4:8], X[:-1, 8:12], slow.jerk, h)
    np.testing.assert_allclose(np.hstack([p, v, a]), X[1:], rtol=0, atol=1e-7)
    for bad in (0.5, 0.0, -2.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            time_scaled(sol, bad)

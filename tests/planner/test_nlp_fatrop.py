"""The fatrop formulation (planner.nlp_fatrop) solves the planner's NLP: same duration and
goal as IPOPT on the default turn, from the same parameters and initial guess."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from planner.guess import initial_guess
from planner.nlp_fatrop import FatropRepositioningNLP
from planner.params import Limits, Patient
from planner.tasks import Task


@pytest.fixture(scope="module")
def turn_ipopt(planner):
    """IPOPT's solution of the default 30-degree left turn, with its params and guess."""
    task, patient, limits = Task("turn", "left", math.radians(30.0)), Patient(), Limits()
    sol, spec, _, params = planner.solve_nlp(task, patient, limits)
    assert sol.success
    return sol, spec, params, initial_guess(planner.model, planner.nlp, spec, patient, limits)


@pytest.fixture(scope="module")
def fatrop_nlp(planner):
    return FatropRepositioningNLP(planner.bed, planner.n_intervals)


def test_layout_round_trip(fatrop_nlp, turn_ipopt):
    _, _, params, w0 = turn_ipopt
    w = fatrop_nlp.from_ipopt_layout(w0, params)
    assert w.size == fatrop_nlp.n_w
    np.testing.assert_array_equal(fatrop_nlp.to_ipopt_layout(w), w0)


def test_fatrop_matches_ipopt_on_the_turn(fatrop_nlp, turn_ipopt, planner):
    ref, spec, params, w0 = turn_ipopt
    sol = fatrop_nlp.solve(params, w0)
    assert sol.success
    s = fatrop_nlp.structure()          # the OCP structure was detected, stage by stage
    assert s["N"] == planner.n_intervals
    assert set(s["nx"]) == {fatrop_nlp.nx}
    assert sol.duration == pytest.approx(ref.duration, abs=1e-4)
    assert sol.x[-1, 2] == pytest.approx(spec.p_goal[2], abs=1e-6)
    assert sol.x[-1, 2] == pytest.approx(math.radians(30.0), abs=1e-6)
    assert np.abs(sol.x[:, :4] - ref.x[:, :4]).max() < 1e-3
    # the fatrop solution is feasible for RepositioningNLP's own constraints
    nlp = planner.nlp
    g = ca.Function("g", [nlp._nlp_def["x"], nlp._nlp_def["p"]], [nlp._nlp_def["g"]])
    gv = np.asarray(g(sol.raw["w"], params)).ravel()
    assert np.abs(gv[:nlp._n_eq]).max() < 1e-6
    assert gv[nlp._n_eq:].max() < 1e-6

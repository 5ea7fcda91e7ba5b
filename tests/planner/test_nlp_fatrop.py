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
    g = ca.Function("g", [nlp._nlp_def["x"], nlp._nlp_def["p"]], [nlp.g_full])
    gv = np.asarray(g(sol.raw["w"], params)).ravel()
    assert np.abs(gv[:nlp._n_eq]).max() < 1e-6
    assert gv[nlp._n_eq:].max() < 1e-6


@pytest.mark.slow
def test_compiled_fatrop_gives_the_interpreted_solution_and_is_loaded_from_the_cache(
        tmp_path, monkeypatch, planner):
    """fatrop on the compiled library (its stage sizes given, structure_detection manual)
    reaches the interpreted fatrop's solution (1e-9) and IPOPT's optimum; the next build
    loads the library from the cache; without a compiler it is the interpreted NLP."""
    from planner import nlp_codegen as cg

    if cg.compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "cache"))
    # compiled without optimisation (the same IEEE arithmetic) and without unwind tables:
    # 27 s instead of 65 (and 32 with them)
    monkeypatch.setattr(cg, "CFLAGS", ("-O0", "-fno-asynchronous-unwind-tables", "-fPIC",
                                       "-shared"))
    n = 8
    from planner.planning import Planner

    small = Planner(n_intervals=n, compiled=False)
    task, patient, limits = Task("turn", "left", math.radians(30.0)), Patient(), Limits()
    ref, spec, _, params = small.solve_nlp(task, patient, limits)
    w0 = initial_guess(small.model, small.nlp, spec, patient, limits)
    interpreted = FatropRepositioningNLP(planner.bed, n)
    compiled = FatropRepositioningNLP(planner.bed, n, compiled=True)
    assert compiled.compiled and compiled.codegen_status == "compiled", compiled.codegen_status
    assert compiled.opts["structure_detection"] == "manual"
    a, b = interpreted.solve(params, w0), compiled.solve(params, w0)
    # the stage sizes given are those the interpreted NLP's structure detection found
    s = interpreted.structure()
    assert list(s["ng"]) == compiled.ng and list(s["nu"]) == [compiled.nu] * n + [0]
    assert a.success and b.success and a.iterations == b.iterations
    np.testing.assert_allclose(b.raw["w"], a.raw["w"], rtol=0, atol=1e-9)
    assert b.duration == pytest.approx(ref.duration, abs=1e-6)
    again = FatropRepositioningNLP(planner.bed, n, compiled="cached")
    assert again.compiled and again.codegen_status == "cache"
    # another solver's library under another key: IPOPT's is not in this cache
    assert cg.cache_key(planner.bed, n, "fatrop") != cg.cache_key(planner.bed, n)
    monkeypatch.setattr(cg, "compiler", lambda: None)
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "empty"))
    none = FatropRepositioningNLP(planner.bed, n, compiled=True)
    assert not none.compiled and none.codegen_status == "no C compiler found"
    np.testing.assert_allclose(none.solve(params, w0).raw["w"], a.raw["w"], rtol=0, atol=1e-12)

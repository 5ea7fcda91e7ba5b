"""The repositioning NLP (planner.nlp): its parameter layout, its exact triple-integrator
step, and a real IPOPT solve of a short turn on a coarse grid (20 intervals) whose solution
satisfies its own constraints."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from planner.constraints import LIMIT_FIELDS, StageConstraints, limits_vector
from planner.errors import CradleError, ParameterError
from planner.fold import FOLD_NODES, inactive_values
from planner.nlp import (
    PARAMETER_LAYOUT,
    STATE,
    RepositioningNLP,
    Weights,
    nlp_parameters,
    pack_nlp_params,
    triple_integrator_step,
)
from planner.tasks import Task, task_spec

DEG = math.pi / 180
N = 20
"""Knot count of the NLP under test: coarse, so that it builds and solves in about 2 s."""
TOL = 1e-6
"""Constraint tolerance the solution must meet (IPOPT's tol is 1e-8)."""
SIZES = [6, 1, 2, len(LIMIT_FIELDS) + 1, 4, 4, 4, 1, 5, len(FOLD_NODES)]


# ------------------------------------------------------------------ parameter layout
def test_nlp_parameters_follow_the_layout():
    syms = nlp_parameters()
    assert [s.name() for s in syms] == [name for name, _ in PARAMETER_LAYOUT]
    assert [int(s.numel()) for s in syms] == SIZES
    assert all(isinstance(s, ca.MX) for s in syms)


def _parts(seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=n) if n > 1 else float(rng.normal()) for n in SIZES]


def test_pack_nlp_params_round_trips_through_the_symbols():
    """Each packed part comes back out of the concatenated parameter symbols unchanged:
    the numerical packing and the symbolic layout agree."""
    parts = _parts()
    vec = pack_nlp_params(SIZES, *parts)
    assert vec.shape == (sum(SIZES),)
    syms = nlp_parameters()
    split = ca.Function("split", [ca.vertcat(*syms)], syms)
    for (name, _), part, got in zip(PARAMETER_LAYOUT, parts, split(vec)):
        np.testing.assert_array_equal(np.asarray(got).ravel(), np.atleast_1d(part), err_msg=name)
    offsets = np.cumsum([0] + SIZES)
    np.testing.assert_array_equal(vec[offsets[3]:offsets[4]], parts[3])   # lim


def test_the_fold_ceiling_is_inactive_unless_given():
    """Without ``fold`` the packed ceiling is the one that never binds."""
    parts = _parts()[:-1]
    vec = pack_nlp_params(SIZES, *parts)
    np.testing.assert_array_equal(vec[-len(FOLD_NODES):], inactive_values())


def test_pack_nlp_params_refuses_a_part_of_the_wrong_size():
    parts = _parts()
    parts[2] = np.zeros(3)                  # sheet must have 2 entries
    with pytest.raises(ValueError, match="sheet of size 3, expected 2"):
        pack_nlp_params(SIZES, *parts)


# ------------------------------------------------------------------ dynamics
@pytest.mark.parametrize("h", [0.0, 0.01, 0.37, 2.0])
def test_triple_integrator_step_is_the_cubic_polynomial(h):
    rng = np.random.default_rng(3)
    p, v, a, j = (rng.normal(size=4) for _ in range(4))
    p1, v1, a1 = triple_integrator_step(p, v, a, j, h)
    np.testing.assert_allclose(p1, p + v * h + a * h ** 2 / 2 + j * h ** 3 / 6, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(v1, v + a * h + j * h ** 2 / 2, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a1, a + j * h, rtol=1e-14, atol=1e-15)


def test_triple_integrator_step_is_exact_for_constant_jerk():
    """Two half steps equal one whole step (the flow property of an exact integrator), and
    the symbolic step (the NLP's dynamics) evaluates to the numerical one."""
    p, v, a, j, h = np.array([0.1, -0.2]), np.array([0.5, 0.0]), np.array([-1.0, 2.0]), \
        np.array([3.0, -4.0]), 0.8
    whole = triple_integrator_step(p, v, a, j, h)
    half = triple_integrator_step(*triple_integrator_step(p, v, a, j, h / 2), j, h / 2)
    for w, hh in zip(whole, half):
        np.testing.assert_allclose(hh, w, rtol=1e-13)
    xs, js, hs = ca.SX.sym("x", 6), ca.SX.sym("j", 2), ca.SX.sym("h")
    fn = ca.Function("step", [xs, js, hs],
                     [ca.vertcat(*triple_integrator_step(xs[0:2], xs[2:4], xs[4:6], js, hs))])
    got = np.asarray(fn(np.concatenate([p, v, a]), j, h)).ravel()
    np.testing.assert_allclose(got, np.concatenate(whole), rtol=1e-14)


# ------------------------------------------------------------------ a real solve
@pytest.fixture(scope="module")
def nlp(bed) -> RepositioningNLP:
    return RepositioningNLP(bed, N)


@pytest.fixture(scope="module")
def short_turn(nlp, model, patient, bed, limits):
    """A 10-degree left turn of the default patient, solved from a minimum-jerk guess."""
    spec = task_spec(Task("turn", "left", 10 * DEG), patient, bed, limits)
    sheet = model.reference_sheet(spec.p_start, patient, limits)
    params = nlp.pack_params(patient.vector(), patient.mu / limits.factor_of_safety, sheet,
                             limits_vector(limits), spec.p_start, spec.p_goal, spec.goal_mask,
                             spec.phi_abs_max, Weights().vector())
    tau = np.linspace(0.0, 1.0, N + 1)
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    goal = np.where(spec.goal_mask.astype(bool), spec.p_goal, spec.p_start)
    X = np.zeros((N + 1, STATE))
    X[:, 0:4] = spec.p_start + np.outer(s, goal - spec.p_start)
    B = model.solve_beta1(X[:, 2], X[:, 3], patient)
    w0 = nlp.pack(X, np.zeros((N, 4)), B, 4.0)
    return nlp.solve(params, w0), spec, params, w0


def test_short_turn_solves(short_turn, nlp):
    sol, *_ = short_turn
    assert sol.success, sol.status
    assert sol.status == "Solve_Succeeded"
    assert 0 < sol.iterations <= 150
    assert sol.x.shape == (N + 1, STATE) and sol.jerk.shape == (N, 4) and sol.beta1.shape == (N + 1,)
    assert sol.g_stage.shape == (N + 1, nlp.stage.size)


def test_solution_satisfies_its_stage_constraints(short_turn, bed):
    sol, *_ = short_turn
    assert sol.names == StageConstraints(bed).names
    worst = sol.g_stage.max(axis=0)
    assert np.all(worst <= TOL), {n: v for n, v in zip(sol.names, worst) if v > TOL}


def test_solution_reaches_the_goal_at_rest(short_turn):
    sol, spec, _, _ = short_turn
    np.testing.assert_allclose(sol.x[0, 0:4], spec.p_start, atol=TOL)
    m = spec.goal_mask.astype(bool)
    assert m.tolist() == [True, True, True, False]        # alpha at the goal is free
    np.testing.assert_allclose(sol.x[-1, 0:4][m], spec.p_goal[m], atol=TOL)
    assert sol.x[-1, 2] == pytest.approx(10 * DEG, abs=TOL)
    np.testing.assert_allclose(sol.x[[0, -1], 4:12], 0.0, atol=TOL)   # at rest at both ends


def test_solution_duration_and_comfort(short_turn, limits):
    sol, spec, _, _ = short_turn
    assert sol.duration > 0
    # 10 degrees at no more than 6 deg/s takes more than 10/6 s
    assert sol.duration > 10 / 6
    np.testing.assert_allclose(sol.t, np.linspace(0.0, sol.duration, N + 1))
    assert np.max(np.abs(sol.jerk[:, 2])) <= limits.phi_jerk * (1 + TOL)
    assert np.max(np.abs(sol.x[:, 2])) <= spec.phi_abs_max
    assert sol.objective >= Weights().w_time * sol.duration


def test_solution_obeys_its_dynamics_and_moment_balance(short_turn, model, patient):
    """Stepping each knot with its interval's jerk gives the next knot, and each beta1 is
    the equilibrium of its (phi, alpha)."""
    sol, *_ = short_turn
    h = sol.duration / N
    for k in range(N):
        x = sol.x[k]
        nxt = np.concatenate(triple_integrator_step(x[0:4], x[4:8], x[8:12], sol.jerk[k], h))
        np.testing.assert_allclose(nxt, sol.x[k + 1], atol=1e-7)
    beta = model.solve_beta1(sol.x[:, 2], sol.x[:, 3], patient)
    np.testing.assert_allclose(sol.beta1, beta, atol=1e-7)


def test_decision_vector_packs_and_unpacks(short_turn, nlp):
    sol, *_ = short_turn
    w = nlp.pack(sol.x, sol.jerk, sol.beta1, sol.duration)
    assert w.size == nlp.n_w
    np.testing.assert_array_equal(w, sol.raw["w"])
    X, U, B, T = nlp.unpack(w)
    np.testing.assert_array_equal(X, sol.x)
    np.testing.assert_array_equal(U, sol.jerk)
    np.testing.assert_array_equal(B, sol.beta1)
    assert T == sol.duration
    lbw, ubw = nlp.bounds(duration_max=30.0)
    assert lbw[-1] == 0.5 and ubw[-1] == 30.0
    assert np.all(w >= lbw) and np.all(w <= ubw)


def test_warm_start_from_the_solution_stays_there(short_turn, nlp):
    sol, _, params, _ = short_turn
    again = nlp.solve(params, sol.raw["w"], warm=sol.raw)
    assert again.success
    assert again.duration == pytest.approx(sol.duration, rel=1e-4)
    assert again.iterations <= sol.iterations


def test_unknown_solver_is_refused_with_the_project_error(bed):
    with pytest.raises(ParameterError) as info:
        RepositioningNLP(bed, 5, solver="snopt")
    exc = info.value
    assert isinstance(exc, CradleError) and exc.exit_code == 2
    assert exc.name == "solver" and exc.value == "snopt"
    assert "fatrop" in exc.reason


def test_each_pair_of_one_sided_rows_is_posed_as_one_two_sided_row():
    """planner.nlp.TwoSidedRows: the rows it pairs are one quantity's two sides (``a + b =
    -2`` at any point), the solver's rows are the others plus ``a + 1``, their values map
    back to the one-sided rows exactly, and the bounds ``a <= u_a``, ``b <= u_b`` become ``-(1
    + u_b) <= a + 1 <= 1 + u_a``."""
    import casadi as ca

    from planner.nlp import RepositioningNLP
    from planner.params import Bed

    nlp = RepositioningNLP(Bed(), 4, compiled=False)
    ts = nlp.two_sided
    d = nlp._nlp_def
    fg = ca.Function("fg", [d["x"], d["p"]], [nlp.g_full, d["g"]])
    rng = np.random.default_rng(3)
    assert len(ts.plus) == 9 * (nlp.N + 1) + 5 * nlp.N     # 8 stage + |phi|; 4 joints + jerk
    names = nlp.stage.names
    paired = {names[(i - nlp._n_eq) % nlp._n_stage] for i in ts.plus if i < nlp._n_eq
              + nlp._n_stage * (nlp.N + 1)}
    assert "no_slip_+" not in paired and "phi_acc+" in paired and "theta_rate_2+" in paired
    for _ in range(3):
        w0 = rng.uniform(0.1, 1.0, nlp.n_w)
        w0[-1] = rng.uniform(2.0, 8.0)
        p0 = rng.uniform(0.5, 1.5, int(d["p"].numel()))
        g_full, g = (np.asarray(v).ravel() for v in fg(w0, p0))
        np.testing.assert_allclose(g_full[ts.plus] + g_full[ts.minus], -2.0, atol=1e-12)
        np.testing.assert_array_equal(g, ts.rows(g_full))
        np.testing.assert_allclose(ts.full(g), g_full, rtol=0, atol=1e-12)
    ubg = np.zeros(ts.n_full)
    ubg[ts.plus[0]], ubg[ts.minus[0]] = 0.5, 0.25
    lbg = np.concatenate([np.zeros(nlp._n_eq), np.full(nlp._n_ineq, -np.inf)])
    lo, hi = ts.bounds(lbg, ubg)
    k = ts.plus_pos[0]
    assert (lo[k], hi[k]) == (-1.25, 1.5)
    assert len(lo) == ts.n < ts.n_full

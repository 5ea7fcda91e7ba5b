"""The NLP's derivatives assembled block by block (planner.nlp_blocks): the same constraint
vector, Jacobian and Lagrangian Hessian as CasADi's own of the whole MX NLP; block tables that
cannot be right are refused; and the compiled library's check of its derivatives
(planner.nlp_codegen.derivatives_agree) refuses derivatives of another formulation."""

from __future__ import annotations

import subprocess

import casadi as ca
import numpy as np
import pytest

from planner import nlp_codegen as cg
from planner.nlp import RepositioningNLP, block_groups
from planner.nlp_blocks import BlockGroup, block_function, constraint_vector
from planner.params import Bed


@pytest.fixture(scope="module")
def small_nlp() -> RepositioningNLP:
    return RepositioningNLP(Bed(), 5, compiled=False)


def _references(nlp):
    d = nlp._nlp_def
    w, P = d["x"], d["p"]
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", d["g"].numel())
    jac = ca.Function("jac_ref", [w, P], [d["g"], ca.jacobian(d["g"], w)])
    hess = ca.Function("hess_ref", [w, P, lam_f, lam_g],
                       [ca.triu(ca.hessian(lam_f * d["f"] + ca.dot(lam_g, d["g"]), w)[0])])
    return jac, hess


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_blocks_give_the_nlps_rows_jacobian_and_hessian(small_nlp, seed):
    nlp = small_nlp
    own = nlp.structured_derivatives()
    jac_ref, hess_ref = _references(nlp)
    rng = np.random.default_rng(seed)
    w0 = rng.uniform(0.1, 1.0, nlp.n_w)
    w0[-1] = rng.uniform(2.0, 8.0)                       # the duration
    p0 = rng.uniform(0.5, 1.5, int(nlp._nlp_def["p"].numel()))
    lam = rng.normal(size=nlp.two_sided.n)           # the solver's (two-sided) rows
    g_own, J_own = own["jac_g"](w0, p0)
    g_ref, J_ref = jac_ref(w0, p0)
    # the same rows in the same order, to the last bit (the blocks' layout of the one-sided
    # rows too, of which the solver's are a selection plus constants)
    np.testing.assert_array_equal(np.asarray(g_own), np.asarray(g_ref))
    w, P = nlp._nlp_def["x"], nlp._nlp_def["p"]
    blocks_g = ca.Function("blocks_g", [w, P], [constraint_vector(
        block_groups(nlp.stage, nlp.N, nlp._param_sizes), w, P)])
    full = ca.Function("g_full", [w, P], [nlp.g_full])
    np.testing.assert_array_equal(np.asarray(blocks_g(w0, p0)), np.asarray(full(w0, p0)))
    assert J_own.sparsity() == J_ref.sparsity()
    a, b = (np.asarray(ca.DM(m).nonzeros()) for m in (J_own, J_ref))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
    H_own, H_ref = own["hess_lag"](w0, p0, 0.7, lam), hess_ref(w0, p0, 0.7, lam)
    assert H_own.sparsity().is_triu()
    dense_own, dense_ref = np.asarray(ca.densify(H_own)), np.asarray(ca.densify(H_ref))
    assert np.abs(dense_ref).max() > 1.0                 # the test point has curvature
    np.testing.assert_allclose(dense_own, dense_ref, rtol=1e-9,
                               atol=1e-9 * np.abs(dense_ref).max())
    # every structural nonzero of CasADi's Hessian is in the assembled pattern
    ref_nz = set(zip(*H_ref.sparsity().get_triplet()))
    assert ref_nz <= set(zip(*H_own.sparsity().get_triplet()))


def test_the_groups_cover_every_row_once_in_the_nlps_order(small_nlp):
    nlp = small_nlp
    groups = block_groups(nlp.stage, nlp.N, nlp._param_sizes)
    rows = sum(g.rows * g.blocks for g in groups if not g.objective)
    assert rows == len(nlp.lbg) == nlp._n_eq + nlp._n_ineq
    eq = sum(g.rows * g.blocks for g in groups[:4])
    assert [g.name for g in groups[:4]] == ["defects", "moment", "start", "goal"]
    assert eq == nlp._n_eq
    assert groups[4].name == "stage" and groups[4].rows == nlp.stage.size


def test_a_block_table_that_cannot_be_right_is_refused():
    fn = block_function("pair", 2, 1, lambda v, P: v * P)
    with pytest.raises(ValueError, match="expected"):
        BlockGroup("pair", fn, np.zeros((3, 3), dtype=int))
    with pytest.raises(ValueError, match="twice"):
        BlockGroup("pair", fn, np.array([[0, 1], [2, 2]]))
    ok = BlockGroup("pair", fn, np.array([[0, 1], [2, 3]]))
    w, P = ca.MX.sym("w", 4), ca.MX.sym("P", 1)
    g = ca.Function("g", [w, P], [constraint_vector([ok], w, P)])
    np.testing.assert_array_equal(np.asarray(g([1, 2, 3, 4], 2.0)).ravel(), [2, 4, 6, 8])


def _tiny_library(tmp_path, hessian_factor: float) -> str:
    """A library of a two-variable NLP (f = x0^2 x1, g = (x0 x1, sin x0)) with its derivative
    functions under IPOPT's names; its Hessian scaled by ``hessian_factor``."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 1)
    f = x[0] ** 2 * x[1] * p
    g = ca.vertcat(x[0] * x[1], ca.sin(x[0]))
    lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", 2)
    fns = [ca.Function("nlp_f", [x, p], [f], ["x", "p"], ["f"]),
           ca.Function("nlp_g", [x, p], [g], ["x", "p"], ["g"]),
           ca.Function("nlp_grad_f", [x, p], [f, ca.gradient(f, x)], ["x", "p"],
                       ["f", "grad_f_x"]),
           ca.Function("nlp_jac_g", [x, p], [g, ca.jacobian(g, x)], ["x", "p"],
                       ["g", "jac_g_x"]),
           ca.Function("nlp_hess_l", [x, p, lf, lg],
                       [hessian_factor * ca.triu(ca.hessian(lf * f + ca.dot(lg, g), x)[0])],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])]
    gen = ca.CodeGenerator("tiny.c")
    for fn in fns:
        gen.add(fn)
    src = tmp_path / f"tiny_{hessian_factor}.c"
    src.write_text(gen.dump())
    lib = tmp_path / f"tiny_{hessian_factor}.so"
    subprocess.run([cg.compiler(), *cg.CFLAGS, str(src), "-o", str(lib), "-lm"], check=True)
    return str(lib)


def test_the_librarys_check_refuses_derivatives_of_another_formulation(tmp_path):
    if cg.compiler() is None:
        pytest.skip("no C compiler")
    w0, p0 = np.array([0.7, 1.3]), np.array([1.1])
    right = _tiny_library(tmp_path, 1.0)
    assert cg.derivatives_agree(right, w0, p0, np.random.default_rng(0))
    wrong = _tiny_library(tmp_path, 1.01)    # a Hessian off by 1 %
    assert not cg.derivatives_agree(wrong, w0, p0, np.random.default_rng(0))


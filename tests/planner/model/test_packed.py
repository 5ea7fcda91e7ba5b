"""One packed buffer per call (planner.model.packed): the wrapper of a Function gives the
Function's own results, on seeded random states, for the forward model's residuals and
Jacobians; and the forward model solved through it is the one solved through the
interpreted Functions."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from planner.model.forward import ForwardModel
from planner.model.packed import PackedFunction


def reference(fn: ca.Function, args) -> list[np.ndarray]:
    """The interpreted Function, called as before (one DM per argument and output)."""
    return [np.asarray(o, float) for o in fn(*args)]


class Interpreted:
    """The interpreted Function where the forward model expects a PackedFunction."""

    def __init__(self, fn: ca.Function):
        self.fn = fn

    def bind(self, *rest):
        return lambda z: reference(self.fn, (z, *rest))


def assert_same(got, ref):
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        g = np.atleast_1d(np.asarray(g, float))
        np.testing.assert_allclose(g.ravel(), r.reshape(g.shape).ravel() if r.size == g.size
                                   else r.ravel(), rtol=0, atol=1e-12, equal_nan=True)
        assert g.size == r.size


def forward_args(rng, p0, sheet, patient):
    z = np.concatenate([p0, [2.0, 0.0]]) + rng.normal(scale=[0.02, 0.02, 0.2, 0.2, 0.1, 0.01])
    q = rng.normal(scale=0.5, size=4)
    sh = np.asarray(sheet) + rng.normal(scale=0.01, size=2)
    pv = patient.vector() * (1 + 0.1 * rng.normal(size=6))
    return z, q, sh, pv


def test_packed_forward_functions_match_the_interpreted_ones(forward, p0, sheet, patient):
    rng = np.random.default_rng(11)
    stick, slip = PackedFunction(forward._stick), PackedFunction(forward._slip)
    for _ in range(200):
        z, q, sh, pv = forward_args(rng, p0, sheet, patient)
        c = float(rng.choice([0.0, 5e-5]))     # inextensible, or the virtual bed's sheet
        assert_same(stick(z, q, sh, pv, c), reference(forward._stick, (z, q, sh, pv, c)))
        sign = float(rng.choice([-1.0, 1.0]))
        assert_same(slip(z, q, sh, pv, sign, c),
                    reference(forward._slip, (z, q, sh, pv, sign, c)))


def test_packed_outputs_are_fresh_arrays(forward, p0, sheet, patient):
    rng = np.random.default_rng(3)
    stick = PackedFunction(forward._stick)
    a = stick(*forward_args(rng, p0, sheet, patient), 0.0)
    kept = [np.copy(o) for o in a]
    stick(*forward_args(rng, p0, sheet, patient), 0.0)
    for k, o in zip(kept, a):
        np.testing.assert_array_equal(k, o)


def test_packed_function_shapes_and_errors():
    x = ca.SX.sym("x", 2)
    s = ca.SX.sym("s")
    fn = ca.Function("f", [x, s], [s * x, ca.dot(x, x), ca.mtimes(x, x.T) * s])
    pf = PackedFunction(fn)
    v, n, m = pf(np.array([1.0, 2.0]), 3.0)
    assert v.shape == (2,) and isinstance(n, float) and m.shape == (2, 2)
    np.testing.assert_array_equal(v, [3.0, 6.0])
    assert n == 5.0
    np.testing.assert_array_equal(m, 3.0 * np.outer([1.0, 2.0], [1.0, 2.0]))
    with pytest.raises(TypeError):
        pf(np.zeros(2))
    f = pf.bind(2.0)                 # the inputs after the first, written once
    np.testing.assert_array_equal(f(np.array([1.0, -1.0]))[0], [2.0, -2.0])
    np.testing.assert_array_equal(f(np.array([0.5, 0.0]))[0], [1.0, 0.0])
    with pytest.raises(TypeError):
        pf.bind(1.0, 2.0)
    pf._eval = None      # a CasADi without Function.buffer: one DM in, one out
    got = pf(np.array([1.0, 2.0]), 3.0)
    np.testing.assert_array_equal(got[0], [3.0, 6.0])
    assert got[1] == 5.0


def test_forward_solve_is_the_interpreted_one(model, p0, sheet, patient):
    """The same solves (sticking and slipping) through the packed and the interpreted
    Functions: identical poses, beta1, slip and iterations."""
    packed = ForwardModel(model)
    interp = ForwardModel(model)
    interp._stick_packed = Interpreted(interp._stick)
    interp._slip_packed = Interpreted(interp._slip)
    rng = np.random.default_rng(5)
    slip_pose = np.array([0.0, 0.15, math.radians(40), math.radians(100)])   # slips
    n_slipped = 0
    for i in range(40):
        pose = p0 + (slip_pose - p0) * rng.uniform(0.0, 1.0) + rng.normal(scale=0.003, size=4)
        q = model.inverse_kinematics(pose, sheet, patient)
        guess = p0 if i % 2 else None
        a = packed.solve(q, sheet, patient, p0, None if guess is None else 2.0)
        b = interp.solve(q, sheet, patient, p0, None if guess is None else 2.0)
        np.testing.assert_allclose(a.p, b.p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.sheet, b.sheet, rtol=0, atol=1e-12)
        assert abs(a.beta1 - b.beta1) <= 1e-12 and abs(a.slip - b.slip) <= 1e-12
        assert (a.slipped, a.iterations) == (b.slipped, b.iterations)
        n_slipped += a.slipped
    assert n_slipped > 0

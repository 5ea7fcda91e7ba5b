"""Forward model q -> p with stick-slip (planner.model.forward)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from planner.params import Patient


def near_p0():
    return st.tuples(st.floats(-0.1, 0.1), st.floats(0.12, 0.2),
                     st.floats(math.radians(-40), math.radians(40)),
                     st.floats(math.radians(30), math.radians(100))).map(np.array)


@given(p=near_p0())
def test_inverse_then_forward_returns_the_pose(model, forward, grippy_patient, p0, p):
    pat = grippy_patient
    sheet = model.reference_sheet(p0, pat)
    assume(float(model.statics(p[2], p[3], pat).margin) > 1e-6)
    q = model.inverse_kinematics(p, sheet, pat)
    res = forward.solve(q, sheet, pat, guess_p=p0)
    assert res.slipped is False
    assert res.slip == 0.0
    assert res.p == pytest.approx(p, abs=1e-8)
    assert res.beta1 == pytest.approx(float(model.solve_beta1(p[2], p[3], pat)), abs=1e-8)
    assert res.sheet == pytest.approx(sheet, abs=0)
    assert res.margin == pytest.approx(float(model.statics(p[2], p[3], pat).margin), abs=1e-8)


def test_forward_at_the_reference_pose_is_immediate(model, forward, patient, p0, sheet):
    q = model.inverse_kinematics(p0, sheet, patient)
    res = forward.solve(q, sheet, patient, guess_p=p0)
    assert res.iterations == 0
    assert res.p == pytest.approx(p0, abs=1e-12)
    assert res.slipped is False


def test_forward_from_a_nearby_guess(model, forward, patient, p0, sheet):
    p = np.array([0.02, 0.14, math.radians(8), math.radians(90)])
    q = model.inverse_kinematics(p, sheet, patient)
    guess = p + np.array([0.01, -0.005, 0.05, -0.05])
    res = forward.solve(q, sheet, patient, guess_p=guess)
    assert not res.slipped
    assert res.p == pytest.approx(p, abs=1e-8)
    assert res.iterations > 0


@pytest.mark.parametrize("beta_offset", [0.0, 0.02, -0.3, 5.0, float("nan")])
def test_forward_with_a_beta1_guess_matches_the_cold_start(model, forward, patient, sheet,
                                                            beta_offset):
    """The previous step's beta1 as the start (the checker's replay) gives the same pose as
    the bisection; a guess outside the bracket or that fails falls back to the bisection."""
    p = np.array([0.02, 0.14, math.radians(8), math.radians(90)])
    q = model.inverse_kinematics(p, sheet, patient)
    guess = p + np.array([0.002, -0.001, 0.01, -0.01])
    cold = forward.solve(q, sheet, patient, guess_p=guess)
    b0 = float(model.solve_beta1(guess[2], guess[3], patient)) + beta_offset
    warm = forward.solve(q, sheet, patient, guess_p=guess, guess_beta1=b0)
    assert warm.p == pytest.approx(cold.p, abs=1e-10)
    assert warm.beta1 == pytest.approx(cold.beta1, abs=1e-10)
    assert warm.slipped is cold.slipped is False


# ------------------------------------------------------------------ slip
SLIP_POSE = np.array([0.0, 0.15, math.radians(40), math.radians(100)])


@pytest.fixture(scope="module")
def slipped(model, forward, patient, p0, sheet):
    assert float(model.statics(SLIP_POSE[2], SLIP_POSE[3], patient).margin) < 0
    q = model.inverse_kinematics(SLIP_POSE, sheet, patient)
    guess = np.array([0.0, 0.14, math.radians(15), math.radians(100)])
    assert float(model.statics(guess[2], guess[3], patient).margin) > 0
    return q, forward.solve(q, sheet, patient, guess_p=guess)


def test_slip_past_the_friction_limit(model, patient, sheet, slipped):
    q, res = slipped
    assert res.slipped is True
    assert res.slip != 0.0
    assert res.margin == 0.0
    # the capstan relation holds with equality at the true mu
    s = model.statics(res.p[2], res.p[3], patient)
    assert abs(float(s.log_ratio)) == pytest.approx(patient.mu * (math.pi - res.p[3]), abs=1e-9)
    assert abs(float(s.margin)) < 1e-9
    assert res.beta1 == pytest.approx(float(s.beta1), abs=1e-9)
    # sheet moves from one side to the other: the total is conserved
    assert res.sheet.sum() == pytest.approx(sheet.sum(), abs=1e-12)
    assert res.sheet - sheet == pytest.approx([res.slip, -res.slip], abs=1e-12)
    # the joints are where they were commanded, with the slipped sheet
    assert model.inverse_kinematics(res.p, res.sheet, patient) == pytest.approx(q, abs=1e-8)
    # the body did not reach the commanded inclination
    assert res.p[2] < SLIP_POSE[2]


def test_slip_result_is_stable(model, forward, patient, slipped):
    """Solving again from the slipped state does not slip further."""
    q, res = slipped
    again = forward.solve(q, res.sheet, patient, guess_p=res.p)
    assert abs(again.slip) < 1e-9
    assert again.p == pytest.approx(res.p, abs=1e-8)


def test_slip_does_not_depend_on_the_guess(model, forward, patient, sheet, slipped):
    q, res = slipped
    other = forward.solve(q, sheet, patient, guess_p=np.array([0.0, 0.13, 0.0, math.radians(100)]))
    assert other.slipped
    assert other.p == pytest.approx(res.p, abs=1e-8)
    assert other.slip == pytest.approx(res.slip, abs=1e-10)


def test_within_the_limit_does_not_slip(model, forward, patient, p0, sheet):
    p = np.array([0.0, 0.14, math.radians(10), math.radians(100)])
    margin = float(model.statics(p[2], p[3], patient).margin)
    assert margin > 0
    q = model.inverse_kinematics(p, sheet, patient)
    res = forward.solve(q, sheet, patient, guess_p=p0)
    assert res.slipped is False
    assert res.slip == 0.0
    assert res.sheet == pytest.approx(sheet, abs=0)
    assert res.p == pytest.approx(p, abs=1e-8)
    assert res.margin == pytest.approx(margin, abs=1e-9)


def test_more_friction_holds_the_slipping_pose(model, forward, p0):
    """The same command with mu = 0.8 does not slip and reaches the pose."""
    pat = Patient(mu=0.8)
    sheet = model.reference_sheet(p0, pat)
    assert float(model.statics(SLIP_POSE[2], SLIP_POSE[3], pat).margin) > 0
    q = model.inverse_kinematics(SLIP_POSE, sheet, pat)
    res = forward.solve(q, sheet, pat, guess_p=p0)
    assert not res.slipped
    assert res.p == pytest.approx(SLIP_POSE, abs=1e-8)


def test_quasi_static_stepping_accumulates_slip(model, forward, patient, p0, sheet):
    """Stepping towards the slipping pose: no slip until the limit, then the capstan
    relation is held with equality at every step and the sheet total is conserved."""
    cur_p, cur_sheet = p0.copy(), sheet.copy()
    total = 0.0
    first_slip = None
    for k, t in enumerate(np.linspace(0.0, 1.0, 9)[1:]):
        target = p0 + t * (SLIP_POSE - p0)
        q = model.inverse_kinematics(target, sheet, patient)
        res = forward.solve(q, cur_sheet, patient, guess_p=cur_p)
        total += res.slip
        if res.slipped:
            first_slip = k if first_slip is None else first_slip
            s = model.statics(res.p[2], res.p[3], patient)
            assert abs(float(s.margin)) < 1e-9
        else:
            assert first_slip is None  # once slipping on this monotone path, it keeps slipping
            assert res.p == pytest.approx(target, abs=1e-8)
        assert res.sheet.sum() == pytest.approx(sheet.sum(), abs=1e-12)
        assert model.inverse_kinematics(res.p, res.sheet, patient) == pytest.approx(q, abs=1e-8)
        cur_p, cur_sheet = res.p, res.sheet
    assert first_slip is not None and first_slip > 0
    assert cur_sheet - sheet == pytest.approx([total, -total], abs=1e-12)
    assert total != 0.0

"""The numerical wrappers of BedModel (planner.model.functions): beta1, statics,
inverse kinematics, AD Jacobians against finite differences, input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner.errors import ParameterError, WorkspaceError
from planner.params import Limits


def near_p0():
    return st.tuples(st.floats(-0.1, 0.1), st.floats(0.12, 0.2),
                     st.floats(math.radians(-40), math.radians(40)),
                     st.floats(math.radians(30), math.radians(100))).map(np.array)


# ------------------------------------------------------------------ beta1 and statics
def test_solve_beta1_vectorised_and_broadcast(model, patient):
    phi = np.linspace(-1.0, 1.0, 7)
    alpha = np.linspace(0.3, 2.8, 5)[:, None]
    beta = model.solve_beta1(phi, alpha, patient)
    assert beta.shape == (5, 7)
    for i in range(5):
        for j in range(7):
            one = float(model.solve_beta1(phi[j], alpha[i, 0], patient))
            assert beta[i, j] == pytest.approx(one, abs=1e-14)
            assert math.pi / 2 < beta[i, j] < math.pi / 2 + alpha[i, 0]
    res = [float(model.moment(phi[j], alpha[i, 0], beta[i, j], patient.vector()))
           for i in range(5) for j in range(7)]
    assert max(map(abs, res)) < 1e-13


def test_patient_may_be_given_as_vector(model, patient):
    s1 = model.statics(0.4, 1.1, patient)
    s2 = model.statics(0.4, 1.1, patient.vector())
    assert float(s1.beta1) == float(s2.beta1)
    assert float(s1.T1) == float(s2.T1)


def test_statics_mu_eff_scales_margin(model, patient):
    s = model.statics(0.4, 1.1, patient, mu_eff=0.1)
    assert float(s.margin) == pytest.approx(0.1 * (math.pi - 1.1) - abs(float(s.log_ratio)),
                                            abs=1e-13)
    d = model.statics(0.4, 1.1, patient)  # default: the patient's mu
    assert float(d.margin) == pytest.approx(patient.mu * (math.pi - 1.1) - abs(float(d.log_ratio)),
                                            abs=1e-13)


def test_statics_shapes(model, patient):
    s = model.statics(np.zeros((2, 3)), 1.0, patient)
    for field in ("beta1", "beta2", "T1", "T2", "psi1", "psi2", "margin", "log_ratio"):
        assert np.shape(getattr(s, field)) == (2, 3)
    assert np.all(s.T1 == pytest.approx(s.T2, rel=1e-12))


# ------------------------------------------------------------------ Jacobians
@given(p=near_p0())
def test_jacobian_q_p_against_central_differences(model, patient, sheet, p):
    J = model.jacobian_q_p(p, sheet, patient)
    assert J.shape == (4, 4)
    h = np.array([1e-6, 1e-6, 1e-6, 1e-6])
    fd = np.empty((4, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h[k]
        fd[:, k] = (model.inverse_kinematics(p + e, sheet, patient)
                    - model.inverse_kinematics(p - e, sheet, patient)) / (2 * h[k])
    rel = np.linalg.norm(J - fd) / np.linalg.norm(fd)
    assert rel < 1e-6
    # column by column too, each against its own scale
    for k in range(4):
        assert np.linalg.norm(J[:, k] - fd[:, k]) <= 1e-6 * np.linalg.norm(fd[:, k]) + 1e-9


@given(p=near_p0())
def test_jacobian_p_q_is_the_inverse(model, patient, sheet, p):
    Jqp = model.jacobian_q_p(p, sheet, patient)
    Jpq = model.jacobian_p_q(p, sheet, patient)
    assert Jpq @ Jqp == pytest.approx(np.eye(4), abs=1e-9)
    assert Jqp @ Jpq == pytest.approx(np.eye(4), abs=1e-9)


@given(p=near_p0())
def test_dbeta1_dp_against_central_differences(model, patient, p):
    ad = np.asarray(model.dbeta1_dp(p, float(model.solve_beta1(p[2], p[3], patient)),
                                    patient.vector())).ravel()
    h = 1e-6
    fd_phi = (model.solve_beta1(p[2] + h, p[3], patient)
              - model.solve_beta1(p[2] - h, p[3], patient)) / (2 * h)
    fd_alpha = (model.solve_beta1(p[2], p[3] + h, patient)
                - model.solve_beta1(p[2], p[3] - h, patient)) / (2 * h)
    assert ad[:2] == pytest.approx([0.0, 0.0], abs=1e-14)  # beta1 ignores the position
    assert ad[2] == pytest.approx(float(fd_phi), rel=1e-6, abs=1e-9)
    assert ad[3] == pytest.approx(float(fd_alpha), rel=1e-6, abs=1e-9)


def test_jacobian_at_reference_pose_has_mirror_structure(model, patient, p0, sheet):
    """At the symmetric pose, moving x_c right turns both arms the same way, lifting y_c
    turns them in opposite senses."""
    J = model.jacobian_q_p(p0, sheet, patient)
    assert J[0, 1] == pytest.approx(-J[1, 1], rel=1e-9)
    assert J[0, 0] == pytest.approx(J[1, 0], rel=1e-9)
    assert abs(np.linalg.det(J)) > 1e-6


# ------------------------------------------------------------------ round trips
@given(p=near_p0())
def test_sheet_for_round_trip(model, patient, sheet, p):
    q = model.inverse_kinematics(p, sheet, patient)
    assert model.sheet_for(p, q, patient) == pytest.approx(sheet, abs=1e-12)


def test_inverse_kinematics_accepts_beta1(model, patient, p0, sheet):
    b1 = float(model.solve_beta1(p0[2], p0[3], patient))
    assert model.inverse_kinematics(p0, sheet, patient, beta1=b1) == pytest.approx(
        model.inverse_kinematics(p0, sheet, patient), abs=1e-15)


def test_geometry_of_reference_pose(model, patient, p0, sheet):
    g = model.geometry(p0, sheet, patient)
    for key in ("B", "R", "E"):
        assert g[key].shape == (2, 2)
        # mirror symmetric about x = 0
        assert g[key][0, 0] == pytest.approx(-g[key][0, 1], abs=1e-12)
        assert g[key][1, 0] == pytest.approx(g[key][1, 1], abs=1e-12)
    assert g["B"][1, 0] < p0[1] < g["R"][1, 0]


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("alpha", [0.0, -0.1, math.pi, 4.0, float("nan"), float("inf")])
def test_bad_alpha_is_refused_everywhere(model, patient, sheet, alpha):
    with pytest.raises(ParameterError) as e1:
        model.statics(0.1, alpha, patient)
    with pytest.raises(ParameterError) as e2:
        model.solve_beta1(0.1, alpha, patient)
    with pytest.raises(ParameterError) as e3:
        model.inverse_kinematics([0.0, 0.13, 0.1, alpha], sheet, patient)
    assert e1.value.name == "alpha" and e2.value.name == "alpha"
    # a non-finite pose entry is caught by the pose's own check first
    assert e3.value.name == ("p.alpha" if math.isfinite(alpha) else "p")
    expected = "inside (0, pi)" if math.isfinite(alpha) else "finite"
    for e in (e1, e2, e3):
        assert e.value.reason in str(e.value)
        assert expected in e.value.reason


def test_bad_alpha_in_array_is_refused(model, patient):
    with pytest.raises(ParameterError) as exc:
        model.statics([0.0, 0.1], [1.0, 3.5], patient)
    assert exc.value.name == "alpha"


@pytest.mark.parametrize("phi", [float("nan"), float("inf")])
def test_bad_phi_is_refused(model, patient, phi):
    with pytest.raises(ParameterError) as exc:
        model.statics(phi, 1.0, patient)
    assert exc.value.name == "phi"
    assert "finite" in str(exc.value)


@pytest.mark.parametrize("mu_eff", [0.0, -0.2, float("nan")])
def test_bad_mu_eff_is_refused(model, patient, mu_eff):
    with pytest.raises(ParameterError) as exc:
        model.statics(0.1, 1.0, patient, mu_eff=mu_eff)
    assert exc.value.name == "mu_eff"
    assert "> 0" in str(exc.value)


def test_bad_pose_sheet_and_patient_vector(model, patient, sheet):
    with pytest.raises(ParameterError) as exc:
        model.inverse_kinematics([0.0, 0.13, 0.1], sheet, patient)
    assert exc.value.name == "p"
    with pytest.raises(ParameterError) as exc:
        model.inverse_kinematics([0.0, float("nan"), 0.1, 1.0], sheet, patient)
    assert exc.value.name == "p"
    with pytest.raises(ParameterError) as exc:
        model.inverse_kinematics([0.0, 0.13, 0.1, 1.0], [1.0, float("nan")], patient)
    assert exc.value.name == "sheet"
    with pytest.raises(ParameterError) as exc:
        model.statics(0.1, 1.0, np.ones(5))
    assert exc.value.name == "patient"
    assert "6-vector" in exc.value.reason
    with pytest.raises(ParameterError) as exc:
        model.sheet_for([0.0, 0.13, 0.1, 1.0], [0.0, 0.0, float("nan"), 0.0], patient)
    assert exc.value.name == "q"


def test_workspace_error_far_outside(model, patient, sheet):
    with pytest.raises(WorkspaceError) as exc:
        model.inverse_kinematics([1.3, 0.13, 0.0, math.radians(100)], sheet, patient)
    err = exc.value
    assert err.arm in (1, 2)
    assert err.discriminant < err.required
    assert err.exit_code == 3
    assert "cannot reach" in str(err) and err.hint


def test_workspace_margin_comes_from_limits(model, patient, sheet, bed):
    """A pose inside the default margin fails with a huge margin, and the required
    discriminant is l^2 - (l - margin)^2."""
    p = [0.0, 0.13, 0.0, math.radians(100)]
    model.inverse_kinematics(p, sheet, patient, limits=Limits())
    lim = Limits(workspace_margin=0.59)
    with pytest.raises(WorkspaceError) as exc:
        model.inverse_kinematics(p, sheet, patient, limits=lim)
    assert exc.value.required == pytest.approx(bed.arm1 ** 2 - (bed.arm1 - 0.59) ** 2)
    with pytest.raises(WorkspaceError):
        model.reference_sheet(p, patient, limits=lim)


def test_the_beta1_root_needs_no_more_bisection_than_it_takes(patient):
    """beta1_root: BETA_BISECTION_STEPS bisection steps, then Newton, give the root of 30
    bisection steps (the former count) to 1e-12 rad over the model's whole domain and for a
    small, the default and a large patient, each residual at machine precision."""
    import casadi as ca

    from planner.model import functions as fm
    from planner.model import statics as stat
    from planner.params import Patient

    assert fm.BETA_BISECTION_STEPS < 30
    phi, alpha, beta1 = ca.SX.sym("phi"), ca.SX.sym("alpha"), ca.SX.sym("beta1")
    pat = ca.SX.sym("pat", 6)
    F = stat.moment_residual(phi, alpha, beta1, pat)
    moment = ca.Function("moment", [phi, alpha, beta1, pat], [F])
    dmoment = ca.Function("dmoment", [phi, alpha, beta1, pat], [ca.jacobian(F, beta1)])
    ours = ca.Function("ours", [phi, alpha, pat], [fm.beta1_root(moment, dmoment, phi, alpha, pat)])
    steps = fm.BETA_BISECTION_STEPS
    try:
        fm.BETA_BISECTION_STEPS = 30
        ref = ca.Function("ref", [phi, alpha, pat], [fm.beta1_root(moment, dmoment, phi, alpha, pat)])
    finally:
        fm.BETA_BISECTION_STEPS = steps
    rng = np.random.default_rng(7)
    n = 20000
    P, A = rng.uniform(-1.55, 1.55, n), rng.uniform(0.05, 3.1, n)
    for who in (Patient(a=0.15, b=0.10, mass=55.0), patient, Patient(a=0.22, b=0.13, mass=110.0)):
        pv = np.tile(who.vector()[:, None], (1, n))
        b_ours = np.asarray(ours.map(n)(P, A, pv)).ravel()
        b_ref = np.asarray(ref.map(n)(P, A, pv)).ravel()
        assert np.all(np.isfinite(b_ours))
        assert np.max(np.abs(b_ours - b_ref)) < 1e-12
        assert np.max(np.abs(np.asarray(moment.map(n)(P, A, b_ours, pv)))) < 1e-14

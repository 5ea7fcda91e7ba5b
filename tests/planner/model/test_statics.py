"""Quasi-static equilibrium of the airborne body (planner.model.statics), checked
independently in NumPy: force and moment balance, tangency, the thesis's closed form
(2.23)-(2.36), the symmetric case, the wrap angle and the frictionless equilibria (2.46)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import brentq

from planner.model import statics as S
from planner.params import GRAVITY, Patient

PHI = st.floats(-1.4, 1.4)
ALPHA = st.floats(0.15, 3.0)


def rot(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def cross(u, v):
    return u[0] * v[1] - u[1] * v[0]


def wrap(x):
    return math.atan2(math.sin(x), math.cos(x))


def body_normal_angle(a, b, psi):
    """Body-frame angle of the outward normal at eccentric angle psi."""
    return math.atan2(a * math.sin(psi), b * math.cos(psi))


def check_balance(model, patient, phi, alpha):
    """Force, moment and tangency residuals of the model's equilibrium, in NumPy."""
    s = model.statics(phi, alpha, patient)
    a, b, m = patient.a, patient.b, patient.mass
    beta1, beta2 = float(s.beta1), float(s.beta2)
    T1, T2 = float(s.T1), float(s.T2)
    assert beta2 == pytest.approx(beta1 - alpha, abs=1e-14)
    assert T1 > 0 and T2 > 0
    C = np.array([0.37, -0.21])  # arbitrary centre: the balance does not depend on it
    R = rot(phi)
    G = C + R @ np.asarray(patient.com_offset)
    u = [np.array([math.cos(beta1), math.sin(beta1)]), np.array([math.cos(beta2), math.sin(beta2)])]
    psi = [float(s.psi1), float(s.psi2)]
    B = [C + R @ np.array([a * math.cos(p), b * math.sin(p)]) for p in psi]
    mg = m * GRAVITY
    force = T1 * u[0] + T2 * u[1] - np.array([0.0, mg])
    assert np.max(np.abs(force)) / mg < 1e-9
    moment = cross(B[0] - G, T1 * u[0]) + cross(B[1] - G, T2 * u[1])
    assert abs(moment) / (mg * a) < 1e-9
    for i in range(2):
        tangent = R @ np.array([-a * math.sin(psi[i]), b * math.cos(psi[i])])
        tangent /= np.linalg.norm(tangent)
        assert abs(cross(tangent, u[i])) < 1e-9
        # the segment leaves on the outside: its line is a supporting line of the body
        n = np.array([-u[i][1], u[i][0]]) if i == 0 else np.array([u[i][1], -u[i][0]])
        assert n @ (B[i] - C) > 0
    return s


@given(phi=PHI, alpha=ALPHA)
def test_force_and_moment_balance(model, patient, phi, alpha):
    check_balance(model, patient, phi, alpha)


@given(phi=PHI, alpha=ALPHA)
def test_force_and_moment_balance_with_com_offset(model, offset_patient, phi, alpha):
    check_balance(model, offset_patient, phi, alpha)


@given(phi=PHI, alpha=ALPHA)
def test_balance_for_the_table_cylinder(model, phi, alpha):
    check_balance(model, Patient(a=2.9, b=1.0, mass=1.0, mu=1.0), phi, alpha)


def test_com_offset_changes_the_equilibrium(model, patient, offset_patient):
    s0 = model.statics(0.3, 1.2, patient)
    s1 = model.statics(0.3, 1.2, offset_patient)
    assert abs(float(s1.beta1) - float(s0.beta1)) > 1e-3


@given(phi=PHI, alpha=ALPHA)
def test_tensions_formula(model, patient, phi, alpha):
    s = model.statics(phi, alpha, patient)
    mg = patient.mass * GRAVITY
    assert float(s.T1) == pytest.approx(mg * math.cos(float(s.beta2)) / math.sin(alpha), rel=1e-12)
    assert float(s.T2) == pytest.approx(-mg * math.cos(float(s.beta1)) / math.sin(alpha), rel=1e-12)
    assert float(s.log_ratio) == pytest.approx(math.log(float(s.T1) / float(s.T2)), abs=1e-12)
    margin = patient.mu * (math.pi - alpha) - abs(math.log(float(s.T1) / float(s.T2)))
    assert float(s.margin) == pytest.approx(margin, abs=1e-12)


# ------------------------------------------------------------------ closed form (2.23)-(2.36)
def _closed_form_ok(phi, alpha, a, b):
    k = a / b
    return (abs(phi) > 0.05 and abs(alpha - math.pi / 2) > 0.05
            and abs(abs(k / math.tan(phi)) - 1) > 0.05)


@given(phi=PHI, alpha=ALPHA, ab=st.sampled_from([(0.18, 0.11), (2.9, 1.0), (0.25, 0.12)]))
def test_closed_form_agrees_with_branch_free_form(model, phi, alpha, ab):
    a, b = ab
    assume(_closed_form_ok(phi, alpha, a, b))
    pat = Patient(a=a, b=b, mass=10.0, mu=0.3)
    beta1 = float(model.solve_beta1(phi, alpha, pat))
    s = model.statics(phi, alpha, pat)
    xp, yp, xm, ym = (float(v) for v in S.closed_form_candidates(phi, alpha, a, b))
    assume(all(math.isfinite(v) for v in (xp, yp, xm, ym)))
    matches = []
    for x, y in ((xp, yp), (xm, ym)):
        for psi1 in (math.atan(x), math.atan(x) + math.pi):
            for psi2 in (math.atan(y), math.atan(y) + math.pi):
                b1 = phi + body_normal_angle(a, b, psi1) - math.pi / 2
                b2 = phi + body_normal_angle(a, b, psi2) + math.pi / 2
                if abs(wrap(b1 - b2 - alpha)) > 1e-9:
                    continue  # not a pair of tangents at angle alpha
                if abs(wrap(b1 - beta1)) < 1e-7:
                    matches.append((x, y, psi1, psi2))
    assert matches, "no closed-form root reproduces the branch-free beta1"
    x, y, psi1, psi2 = matches[0]
    # the root is (tan psi1, tan psi2) of the model's contact points
    assert abs(wrap(psi1 - float(s.psi1))) < 1e-7
    assert abs(wrap(psi2 - float(s.psi2))) < 1e-7
    # (2.35) and (2.36): tan(beta_i) from the roots, compared as angles modulo pi
    t = math.tan(phi)
    tb1 = ((a / b) * x * t - 1) / (t + (a / b) * x)
    tb2 = ((a / b) * y * t - 1) / (t + (a / b) * y)
    assert abs(wrap(2 * (math.atan(tb1) - beta1))) / 2 < 1e-7
    assert abs(wrap(2 * (math.atan(tb2) - float(s.beta2)))) / 2 < 1e-7
    # (2.24) and (2.28) hold for the root
    K, M = (a / b) ** 2, (a / b) * math.tan(alpha)
    kc = (a / b) / math.tan(phi)
    L = 2 * kc / (1 - kc ** 2)
    assert (x - y) / (1 / K + x * y) == pytest.approx(M, rel=1e-7, abs=1e-9)
    assert (x + y) / (1 - x * y) == pytest.approx(L, rel=1e-7, abs=1e-9)


def test_closed_form_fixed_case(model):
    """A worked value: phi = 0.3, alpha = 1.2 on the nominal section."""
    a, b = 0.18, 0.11
    s = model.statics(0.3, 1.2, Patient())
    xp, yp, xm, ym = (float(v) for v in S.closed_form_candidates(0.3, 1.2, a, b))
    tan1, tan2 = math.tan(float(s.psi1)), math.tan(float(s.psi2))
    assert min(abs(xp - tan1) + abs(yp - tan2), abs(xm - tan1) + abs(ym - tan2)) < 1e-9


# ------------------------------------------------------------------ symmetric case
@pytest.mark.parametrize("alpha_deg", [10, 30, 60, 89, 91, 100, 120, 150, 175])
def test_symmetric_case_equal_tensions(model, patient, alpha_deg):
    alpha = math.radians(alpha_deg)
    s = model.statics(0.0, alpha, patient)
    assert float(s.T1) == pytest.approx(float(s.T2), rel=1e-12)
    assert float(s.beta1) == pytest.approx(math.pi / 2 + alpha / 2, abs=1e-12)
    assert float(s.T1) == pytest.approx(patient.mass * GRAVITY / (2 * math.cos(alpha / 2)),
                                        rel=1e-12)
    assert float(s.margin) == pytest.approx(patient.mu * (math.pi - alpha), abs=1e-12)
    # the contact points are mirror images: psi2 = -pi - psi1
    assert float(s.psi1) + float(s.psi2) == pytest.approx(-math.pi, abs=1e-12)


@given(phi=st.floats(0.01, 1.4), alpha=ALPHA)
def test_mirror_symmetry_in_phi(model, patient, phi, alpha):
    """Mirroring the world swaps the sides: T1(-phi) = T2(phi)."""
    s = model.statics(phi, alpha, patient)
    m = model.statics(-phi, alpha, patient)
    assert float(m.T1) == pytest.approx(float(s.T2), rel=1e-9)
    assert float(m.T2) == pytest.approx(float(s.T1), rel=1e-9)
    assert float(m.log_ratio) == pytest.approx(-float(s.log_ratio), abs=1e-9)


@given(phi=PHI, alpha=ALPHA)
def test_statics_does_not_depend_on_pi_rotation(model, patient, phi, alpha):
    """The ellipse is centrally symmetric: phi and phi + pi are the same body."""
    s = model.statics(phi, alpha, patient)
    r = model.statics(phi + math.pi, alpha, patient)
    assert float(r.beta1) == pytest.approx(float(s.beta1), abs=1e-9)


# ------------------------------------------------------------------ moment residual
@pytest.mark.parametrize("pat", [Patient(), Patient(a=2.9, b=1.0, mass=1.0, mu=1.0),
                                 Patient(a=1.0, b=1.0, mass=1.0, mu=1.0),
                                 Patient(com_offset=(0.03, -0.02))],
                         ids=["nominal", "aspect-2.9", "circle", "com-offset"])
def test_moment_residual_has_exactly_one_sign_change(model, pat):
    n = 600
    fn = model.moment.map(n)
    pv = np.tile(pat.vector()[:, None], (1, n))
    for phi in np.linspace(-math.pi, math.pi, 25):
        for alpha in np.linspace(0.05, 3.09, 17):
            beta = np.linspace(math.pi / 2, math.pi / 2 + alpha, n + 2)[1:-1]
            f = np.asarray(fn(np.full(n, phi), np.full(n, alpha), beta, pv)).ravel()
            assert f[0] < 0 < f[-1], (phi, alpha)
            signs = np.sign(f[f != 0])
            assert np.count_nonzero(signs[1:] != signs[:-1]) == 1, (phi, alpha)


@given(phi=PHI, alpha=ALPHA)
def test_moment_residual_zero_at_solved_beta1(model, patient, phi, alpha):
    beta1 = float(model.solve_beta1(phi, alpha, patient))
    assert math.pi / 2 < beta1 < math.pi / 2 + alpha
    assert abs(float(model.moment(phi, alpha, beta1, patient.vector()))) < 1e-13
    # T1 h1 = T2 h2 with h_i the support distances of the tangent lines (G at the centre)
    s = model.statics(phi, alpha, patient)
    h1 = float(S.support(patient.a, patient.b, beta1 + math.pi / 2 - phi))
    h2 = float(S.support(patient.a, patient.b, float(s.beta2) - math.pi / 2 - phi))
    assert float(s.T1) * h1 == pytest.approx(float(s.T2) * h2, rel=1e-9)


# ------------------------------------------------------------------ wrap angle, no-slip
@given(phi=PHI, alpha=ALPHA)
def test_wrap_angle_is_turning_of_tangent(model, patient, phi, alpha):
    """integral ds / r from B1 to B2 (through the bottom) equals pi - alpha."""
    a, b = patient.a, patient.b
    s = model.statics(phi, alpha, patient)
    psi1, psi2 = float(s.psi1), float(s.psi2)
    assert psi1 < psi2
    turning, _ = quad(lambda t: a * b / ((a * math.sin(t)) ** 2 + (b * math.cos(t)) ** 2),
                      psi1, psi2, epsabs=1e-13, epsrel=1e-13)
    assert turning == pytest.approx(math.pi - alpha, abs=1e-9)
    assert float(S.wrap_angle_of_contact(alpha)) == pytest.approx(math.pi - alpha)


@pytest.mark.parametrize("lr_sign", [+1, -1])
def test_no_slip_inequalities_and_margin(lr_sign):
    alpha, mu_eff = 1.3, 0.17
    for beta1 in np.linspace(math.pi / 2 + 0.01, math.pi / 2 + alpha - 0.01, 9):
        lr = float(S.log_tension_ratio(alpha, beta1))
        assert lr == pytest.approx(math.log(math.cos(beta1 - alpha) / -math.cos(beta1)), abs=1e-13)
        g = np.asarray(ca.DM(S.no_slip_inequalities(alpha, beta1, mu_eff))).ravel()
        wrapv = mu_eff * (math.pi - alpha)
        assert g == pytest.approx([lr - wrapv, -lr - wrapv], abs=1e-13)
        margin = float(S.no_slip_margin(alpha, beta1, mu_eff))
        assert margin == pytest.approx(-max(g), abs=1e-13)


# ------------------------------------------------------------------ frictionless (2.46)
@pytest.mark.parametrize("a,b", [(0.18, 0.11), (2.9, 1.0), (0.3, 0.05)])
def test_frictionless_inclinations_against_root_search(a, b):
    gap = lambda phi: float(S.vertical_tangent_gap(phi, a, b))  # noqa: E731
    assert gap(0.0) == pytest.approx(2 * a, rel=1e-14)
    assert gap(math.pi / 2) == pytest.approx(2 * b, rel=1e-14)
    for frac in (0.01, 0.2, 0.5, 0.8, 0.99):
        d = 2 * b + frac * (2 * a - 2 * b)
        got = S.frictionless_inclinations(d, a, b)
        assert len(got) == 2
        r1 = brentq(lambda p, d=d: gap(p) - d, 0.0, math.pi / 2, xtol=1e-15, rtol=1e-15)
        r2 = brentq(lambda p, d=d: gap(p) - d, math.pi / 2, math.pi, xtol=1e-15, rtol=1e-15)
        assert got[0] == pytest.approx(r1, abs=1e-9)
        assert got[1] == pytest.approx(r2, abs=1e-9)
        assert got[0] + got[1] == pytest.approx(math.pi, abs=1e-12)
        for phi in got:
            assert gap(phi) == pytest.approx(d, rel=1e-12)


@pytest.mark.parametrize("d_over", [0.0, 0.5, 1.0, 2.0, 2.0 * 0.18 / 0.11, 5.0])
def test_frictionless_inclinations_outside_range(d_over):
    a, b = 0.18, 0.11
    d = d_over * b  # 2b and 2a are the (excluded) ends
    if 2 * b < d < 2 * a:
        pytest.skip("inside the range")
    assert S.frictionless_inclinations(d, a, b) == ()


def test_the_friction_a_state_needs_leaves_it_no_margin():
    """friction_needed is the mu at which the two-sided margin of (2.44) is exactly zero,
    for either sign of the ratio, on floats and arrays alike."""
    import numpy as np

    from planner.model.statics import friction_needed, no_slip_margin_of

    alpha = np.array([0.4, 1.2, 2.0])
    lr = np.array([-0.3, 0.05, 0.2])
    mu = friction_needed(alpha, lr)
    assert np.allclose(mu, np.abs(lr) / (np.pi - alpha), rtol=0, atol=1e-15)
    assert np.allclose(no_slip_margin_of(alpha, lr, mu), 0.0, atol=1e-15)
    assert friction_needed(1.0, -0.5) == 0.5 / (np.pi - 1.0)

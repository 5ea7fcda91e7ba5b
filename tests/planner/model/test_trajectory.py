"""Quantities along a motion (planner.model.trajectory): the joint rates and accelerations
by the chain rule against finite differences of the inverse kinematics, the motor torques
against the statics' tensions, and the clearance and edge distances against geometry
worked by hand."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from planner.model import trajectory as tr
from planner.params import Bed, Patient

DEG = math.pi / 180
SEEDS = range(6)
SPREAD = np.array([0.03, 0.015, 12 * DEG, 15 * DEG])
"""Random poses lie within +- this of the reference pose p0 (alpha at most 100 deg)."""
RATES = np.array([0.03, 0.02, 0.1, 0.2])
ACCS = np.array([0.05, 0.05, 0.1, 0.3])


@pytest.fixture(scope="module")
def fns(bed):
    """The trajectory expressions as casadi Functions of (p, pdot, pacc, beta1, sheet, pat)."""
    p, pdot, pacc = ca.SX.sym("p", 4), ca.SX.sym("pdot", 4), ca.SX.sym("pacc", 4)
    b, sheet, pat = ca.SX.sym("b"), ca.SX.sym("sheet", 2), ca.SX.sym("pat", 6)
    q, qdot, geo = tr.joint_motion(p, pdot, b, sheet, pat, bed)
    tau, T = tr.motor_torques(p, b, geo, pat, bed)
    return {
        "motion": ca.Function("motion", [p, pdot, b, sheet, pat], [q, qdot]),
        "acc": ca.Function("acc", [p, pdot, pacc, b, pat],
                           [tr.joint_acceleration(p, pdot, pacc, b, pat, bed)]),
        "torques": ca.Function("torques", [p, b, pat], [tau, T]),
        "clearance": ca.Function("clearance", [p, pat], [tr.clearance(p, pat, bed)]),
        "edges": ca.Function("edges", [p, pat], [tr.edge_distances(p, pat, bed)]),
    }


def _state(p0, seed):
    rng = np.random.default_rng(seed)
    p = p0 + rng.uniform(-1, 1, 4) * SPREAD
    p[3] = min(p[3], p0[3])
    return p, rng.normal(size=4) * RATES, rng.normal(size=4) * ACCS


def _q_and_qdot(fns, model, p, pdot, sheet, patient):
    b1 = float(model.solve_beta1(p[2], p[3], patient))
    q, qdot = fns["motion"](p, pdot, b1, sheet, patient.vector())
    return np.asarray(q).ravel(), np.asarray(qdot).ravel()


# ------------------------------------------------------------------ rates and accelerations
@pytest.mark.parametrize("seed", SEEDS)
def test_joint_rates_are_the_derivative_of_the_inverse_kinematics(fns, model, patient, p0, sheet, seed):
    """qdot (arms by the chain rule through beta1(p), rollers by the velocity constraint)
    equals the central difference of q = IK(p, beta1(p), sheet) along p + t pdot."""
    p, pdot, _ = _state(p0, seed)
    q, qdot = _q_and_qdot(fns, model, p, pdot, sheet, patient)
    np.testing.assert_allclose(q, model.inverse_kinematics(p, sheet, patient), atol=1e-12)
    eps = 1e-5
    q_plus = model.inverse_kinematics(p + eps * pdot, sheet, patient)
    q_minus = model.inverse_kinematics(p - eps * pdot, sheet, patient)
    fd = (q_plus - q_minus) / (2 * eps)
    np.testing.assert_allclose(qdot, fd, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(qdot)) > 1e-3          # a real motion, not a trivial zero


@pytest.mark.parametrize("seed", SEEDS)
def test_joint_rates_do_not_depend_on_the_sheet_state(fns, model, patient, p0, sheet, seed):
    p, pdot, _ = _state(p0, seed)
    _, qdot = _q_and_qdot(fns, model, p, pdot, sheet, patient)
    _, other = _q_and_qdot(fns, model, p, pdot, sheet + np.array([0.05, -0.03]), patient)
    np.testing.assert_allclose(other, qdot, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_joint_acceleration_is_the_derivative_of_the_joint_rates(fns, model, patient, p0, sheet, seed):
    """qddot equals the central difference of qdot along the path p(t) = p + pdot t +
    pacc t^2 / 2, pdot(t) = pdot + pacc t (beta1 re-solved at each point)."""
    p, pdot, pacc = _state(p0, seed)
    b1 = float(model.solve_beta1(p[2], p[3], patient))
    qddot = np.asarray(fns["acc"](p, pdot, pacc, b1, patient.vector())).ravel()
    eps = 1e-4

    def qdot_at(t):
        return _q_and_qdot(fns, model, p + pdot * t + pacc * t ** 2 / 2, pdot + pacc * t,
                           sheet, patient)[1]

    fd = (qdot_at(eps) - qdot_at(-eps)) / (2 * eps)
    np.testing.assert_allclose(qddot, fd, rtol=1e-5, atol=1e-7)
    # at rest with no acceleration, nothing accelerates
    zero = np.asarray(fns["acc"](p, np.zeros(4), np.zeros(4), b1, patient.vector())).ravel()
    np.testing.assert_allclose(zero, 0.0, atol=1e-15)


def test_joint_acceleration_from_rest_is_the_jacobian_times_pacc(fns, model, patient, p0, sheet):
    """Starting from rest the velocity-product terms vanish: qddot = J pacc."""
    p, _, pacc = _state(p0, 1)
    b1 = float(model.solve_beta1(p[2], p[3], patient))
    qddot = np.asarray(fns["acc"](p, np.zeros(4), pacc, b1, patient.vector())).ravel()
    np.testing.assert_allclose(qddot, model.jacobian_q_p(p, sheet, patient) @ pacc,
                               rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------ torques
def test_motor_torques_against_the_tensions(fns, model, patient, bed, p0, sheet):
    """At the symmetric rest pose: the tensions are the statics', the rollers carry T r,
    and the sheet turns both arms towards the body (arm 1 clockwise, arm 2 anticlockwise)
    by ``(E - M) x (-T u)``, bounded by T times the reach of the arm and its roller."""
    b1 = float(model.solve_beta1(p0[2], p0[3], patient))
    tau, T = (np.asarray(v).ravel() for v in fns["torques"](p0, b1, patient.vector()))
    s = model.statics(p0[2], p0[3], patient)
    np.testing.assert_allclose(T, [float(s.T1), float(s.T2)], rtol=1e-12)
    assert T[0] == pytest.approx(T[1], rel=1e-9)
    np.testing.assert_allclose(tau[2:], T * [bed.roller1, bed.roller2], rtol=1e-12)
    assert tau[0] < 0 < tau[1]
    assert tau[0] == pytest.approx(-tau[1], rel=1e-9)
    E = model.geometry(p0, sheet, patient)["E"]
    u = np.array([math.cos(b1), math.sin(b1)])
    lever = E[:, 0] - np.array(bed.pivot1)
    assert tau[0] == pytest.approx(lever[0] * (-T[0] * u[1]) - lever[1] * (-T[0] * u[0]), rel=1e-9)
    for i in range(2):
        assert abs(tau[i]) <= T[i] * (bed.arm1 + bed.roller1)


def test_motor_torques_scale_with_the_weight_and_follow_the_tension_ratio(fns, model, p0):
    light, heavy = Patient(mass=50.0), Patient(mass=100.0)
    p = p0.copy()
    p[2] = 10 * DEG
    b1 = float(model.solve_beta1(p[2], p[3], light))
    tau_l, T_l = (np.asarray(v).ravel() for v in fns["torques"](p, b1, light.vector()))
    tau_h, T_h = (np.asarray(v).ravel() for v in fns["torques"](p, b1, heavy.vector()))
    np.testing.assert_allclose(tau_h, 2 * tau_l, rtol=1e-12)
    np.testing.assert_allclose(T_h, 2 * T_l, rtol=1e-12)
    s = model.statics(p[2], p[3], light)
    assert math.log(tau_l[2] / tau_l[3]) == pytest.approx(float(s.log_ratio), rel=1e-9)
    assert T_l[0] != pytest.approx(T_l[1], rel=1e-3)       # inclined: unequal tensions


# ------------------------------------------------------------------ clearance and edges
def test_clearance_and_edges_of_a_centred_flat_ellipse(fns, patient, bed):
    a, b, half = patient.a, patient.b, bed.width / 2
    p = np.array([0.0, 0.13, 0.0, 1.5])
    assert float(fns["clearance"](p, patient.vector())) == pytest.approx(0.13 - b, abs=1e-15)
    np.testing.assert_allclose(np.asarray(fns["edges"](p, patient.vector())).ravel(),
                               [half - a, half - a], atol=1e-15)
    # standing on edge (phi = 90 deg): the semi-axes swap roles
    p[2] = math.pi / 2
    assert float(fns["clearance"](p, patient.vector())) == pytest.approx(0.13 - a, abs=1e-15)
    np.testing.assert_allclose(np.asarray(fns["edges"](p, patient.vector())).ravel(),
                               [half - b, half - b], atol=1e-15)


@pytest.mark.parametrize("phi_deg", [0.0, 20.0, -35.0, 60.0])
def test_clearance_and_edges_of_a_shifted_inclined_ellipse(patient, phi_deg):
    """The lowest point and the horizontal half-width of an ellipse inclined by phi are
    ``sqrt(a^2 sin^2 + b^2 cos^2)`` and ``sqrt(a^2 cos^2 + b^2 sin^2)``; the mattress height
    and the bed width shift them."""
    bed = Bed(mattress_y=0.04, width=1.0)
    f_c = ca.Function("c", *_clearance_edges(bed))
    a, b, phi = patient.a, patient.b, phi_deg * DEG
    p = np.array([0.07, 0.3, phi, 1.5])
    low = math.sqrt((a * math.sin(phi)) ** 2 + (b * math.cos(phi)) ** 2)
    hw = math.sqrt((a * math.cos(phi)) ** 2 + (b * math.sin(phi)) ** 2)
    c, e = (np.asarray(v).ravel() for v in f_c(p, patient.vector()))
    assert c[0] == pytest.approx(0.3 - low - 0.04, abs=1e-14)
    np.testing.assert_allclose(e, [0.07 - hw + 0.5, 0.5 - 0.07 - hw], atol=1e-14)
    # the ellipse's extreme points, sampled, agree with the closed forms
    t = np.linspace(0, 2 * math.pi, 20001)
    x = 0.07 + a * np.cos(t) * math.cos(phi) - b * np.sin(t) * math.sin(phi)
    y = 0.3 + a * np.cos(t) * math.sin(phi) + b * np.sin(t) * math.cos(phi)
    assert c[0] == pytest.approx(y.min() - 0.04, abs=1e-6)
    assert e[0] == pytest.approx(x.min() + 0.5, abs=1e-6)
    assert e[1] == pytest.approx(0.5 - x.max(), abs=1e-6)


def _clearance_edges(bed):
    p, pat = ca.SX.sym("p", 4), ca.SX.sym("pat", 6)
    return [p, pat], [tr.clearance(p, pat, bed), tr.edge_distances(p, pat, bed)]

"""The stage constraints (planner.constraints): every limit of a motion as a named row
``g <= 0`` scaled as ``value / limit - 1``, evaluated with the real CasADi function
(:class:`~planner.constraints.StageConstraints`) at the nominal patient, bed and limits."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from planner import slip
from planner.constraints import (
    JOINT_ACC_NAMES,
    LIMIT_FIELDS,
    StageConstraints,
    joint_acceleration_rows,
    limits_vector,
)
from planner.model.kinematics import workspace_min_discriminant
from planner.params import Limits

DEG = math.pi / 180
ZERO = np.zeros(4)
PDOT = np.array([0.01, -0.005, 0.05, 0.02])
"""A moving state near the rest pose (every rate row away from its rest value -1)."""
PACC = np.array([0.02, 0.01, -0.04, 0.03])


@pytest.fixture(scope="module")
def stage(bed) -> StageConstraints:
    return StageConstraints(bed)


@pytest.fixture(scope="module")
def rows(stage, model, patient, limits, sheet):
    """``rows(p, pdot=0, pacc=0, lim=None, patient=...) -> ({name: value}, q, qdot, tau, T)``
    at the equilibrium beta1 of ``p``, with ``mu_eff = mu / FoS``."""

    def evaluate(p, pdot=ZERO, pacc=ZERO, lim=None, pat=patient, beta1=None):
        p = np.asarray(p, float)
        b1 = float(model.solve_beta1(p[2], p[3], pat)) if beta1 is None else beta1
        lim = limits_vector(limits) if lim is None else lim
        g, q, qdot, tau, T = (np.asarray(v).ravel() for v in stage.fn(
            p, pdot, pacc, b1, pat.vector(), pat.mu / limits.factor_of_safety, sheet, lim))
        assert g.size == len(stage.names)
        return dict(zip(stage.names, g.tolist())), q, qdot, tau, T

    return evaluate


def _lim(limits, **changes):
    """The limit vector of ``limits`` with some fields changed (no validation)."""
    vec = limits_vector(limits)
    for name, value in changes.items():
        vec[LIMIT_FIELDS.index(name)] = value
    return vec


# ------------------------------------------------------------------ names and layout
def test_every_row_has_a_unique_name(stage):
    assert len(stage.names) == len(set(stage.names)) == stage.size == 39
    assert stage.fn.size_out("g") == (stage.size, 1)


def test_limits_vector_is_the_limit_fields_then_the_tightening(limits):
    assert LIMIT_FIELDS == tuple(f.name for f in fields(Limits))
    assert LIMIT_FIELDS[0] == "factor_of_safety" and LIMIT_FIELDS[-1] == "workspace_margin"
    vec = limits_vector(limits)
    assert vec.shape == (len(LIMIT_FIELDS) + 1,)
    assert vec.tolist() == [getattr(limits, n) for n in LIMIT_FIELDS] + [0.0]
    custom = Limits(phi_rate=3 * DEG, clearance=0.02)
    vec = limits_vector(custom, slip_tightening=0.07)
    assert vec[LIMIT_FIELDS.index("phi_rate")] == 3 * DEG
    assert vec[LIMIT_FIELDS.index("clearance")] == 0.02
    assert vec[-1] == 0.07


# ------------------------------------------------------------------ the safe rest pose
def test_no_row_is_positive_at_the_rest_pose(rows, p0):
    g, *_ = rows(p0)
    bad = {n: v for n, v in g.items() if v > 1e-9}
    assert not bad
    # alpha = 100 deg is exactly alpha_max: that row is active, the others have slack
    assert g["alpha_max"] == pytest.approx(0.0, abs=1e-12)
    assert max(v for n, v in g.items() if n != "alpha_max") < -0.1


def test_rest_pose_rows_by_hand(rows, p0, patient, bed, limits, model, sheet):
    """The values of the geometric rows at the centred flat pose, worked by hand."""
    g, q, qdot, tau, T = rows(p0)
    np.testing.assert_allclose(q, model.inverse_kinematics(p0, sheet, patient), atol=1e-12)
    np.testing.assert_allclose(qdot, 0.0, atol=1e-15)
    # symmetric pose: equal tensions carrying the weight at 50 deg from the vertical
    weight = patient.mass * 9.81
    np.testing.assert_allclose(T, weight / (2 * math.cos(50 * DEG)), rtol=1e-9)
    assert g["no_slip_+"] == pytest.approx(-patient.mu / limits.factor_of_safety * (math.pi - p0[3]),
                                           rel=1e-9)
    assert g["no_slip_-"] == pytest.approx(g["no_slip_+"], abs=1e-12)
    assert g["tension_1"] == pytest.approx(1 - T[0] / (0.02 * weight), rel=1e-12)
    # y_c - b = 2 cm above the mattress, against a 1 cm limit
    assert g["clearance"] == pytest.approx(1 - (p0[1] - patient.b) / limits.clearance, abs=1e-12)
    edge = bed.width / 2 - patient.a
    assert g["edge_left"] == pytest.approx(1 - edge / limits.edge_margin, abs=1e-12)
    assert g["edge_right"] == pytest.approx(g["edge_left"], abs=1e-12)
    assert g["alpha_min"] == pytest.approx(1 - p0[3] / limits.alpha_min, abs=1e-12)
    assert g["theta_max_1"] == pytest.approx(q[0] / limits.theta_max - 1, abs=1e-12)
    assert g["theta_min_2"] == pytest.approx(1 - q[1] / limits.theta_min, abs=1e-12)
    assert g["roller_torque_1"] == pytest.approx(T[0] * bed.roller1 / limits.roller_torque - 1,
                                                 rel=1e-12)
    assert g["arm_torque_1+"] == pytest.approx(tau[0] / limits.arm_torque - 1, abs=1e-12)
    assert g["arm_torque_1-"] == pytest.approx(-tau[0] / limits.arm_torque - 1, abs=1e-12)
    assert tau[0] == pytest.approx(-tau[1], rel=1e-9)      # mirror image
    for name in ("theta_rate_1+", "gamma_rate_2-", "phi_rate+", "phi_acc-", "com_speed",
                 "com_acc"):
        assert g[name] == pytest.approx(-1.0, abs=1e-12)   # at rest


# ------------------------------------------------------------------ each row crosses its limit
def test_alpha_rows_cross_their_limits(rows, p0, limits):
    for alpha, name in ((limits.alpha_max + 5 * DEG, "alpha_max"),
                        (limits.alpha_min - 5 * DEG, "alpha_min")):
        p = p0.copy()
        p[3] = alpha
        g, *_ = rows(p)
        assert g[name] > 0
        expected = (alpha / limits.alpha_max - 1 if name == "alpha_max"
                    else 1 - alpha / limits.alpha_min)
        assert g[name] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("index, name, limit", [
    (2, "phi_rate", "phi_rate"), (2, "phi_acc", "phi_acc")])
def test_comfort_rows_cross_their_limits(rows, p0, limits, index, name, limit):
    value = 1.1 * getattr(limits, limit)
    for sign, tag in ((1, "+"), (-1, "-")):
        state = np.zeros(4)
        state[index] = sign * value
        g, *_ = rows(p0, pdot=state if name == "phi_rate" else ZERO,
                     pacc=state if name == "phi_acc" else ZERO)
        assert g[name + tag] == pytest.approx(0.1, abs=1e-12)
        other = "-" if tag == "+" else "+"
        assert g[name + other] == pytest.approx(-2.1, abs=1e-12)
        state[index] = 0.9 * sign * getattr(limits, limit)
        g, *_ = rows(p0, pdot=state if name == "phi_rate" else ZERO,
                     pacc=state if name == "phi_acc" else ZERO)
        assert g[name + tag] == pytest.approx(-0.1, abs=1e-12)


def test_com_speed_and_acceleration_are_norms(rows, p0, limits):
    # (0.03, 0.04) has the norm 0.05 = the limit: on the boundary
    g, *_ = rows(p0, pdot=np.array([0.03, 0.04, 0, 0]), pacc=np.array([-0.04, 0.03, 0, 0]))
    assert g["com_speed"] == pytest.approx(0.0, abs=1e-12)
    assert g["com_acc"] == pytest.approx(0.0, abs=1e-12)
    g, *_ = rows(p0, pdot=np.array([0.06, 0, 0, 0]), pacc=np.array([0, -0.1, 0, 0]))
    assert g["com_speed"] == pytest.approx((0.06 / limits.com_speed) ** 2 - 1, abs=1e-12)
    assert g["com_acc"] == pytest.approx((0.1 / limits.com_acc) ** 2 - 1, abs=1e-12)
    assert g["com_speed"] > 0 and g["com_acc"] > 0


def test_joint_rate_rows_follow_the_joint_rates(rows, p0, limits):
    """A fast tilt: the roller and arm rates (from the chain rule) cross their limits, and
    each rate row is ``+-qdot / limit - 1``."""
    g, _, qdot, _, _ = rows(p0, pdot=PDOT)
    for i, kind in enumerate(("theta", "theta", "gamma", "gamma")):
        lim = getattr(limits, f"{kind}_rate")
        side = 1 + i % 2
        assert g[f"{kind}_rate_{side}+"] == pytest.approx(qdot[i] / lim - 1, abs=1e-12)
        assert g[f"{kind}_rate_{side}-"] == pytest.approx(-qdot[i] / lim - 1, abs=1e-12)
    scale = 1.2 * limits.gamma_rate / abs(qdot[2])
    g, _, fast, _, _ = rows(p0, pdot=scale * PDOT)
    np.testing.assert_allclose(fast, scale * qdot, rtol=1e-9)       # rates are linear in pdot
    assert max(g["gamma_rate_1+"], g["gamma_rate_1-"]) == pytest.approx(0.2, abs=1e-9)


def test_joint_range_rows_cross_via_a_pose(rows, p0, limits, model, patient, sheet):
    """Opening the sheet to alpha = 140 deg swings arm 1 past theta_max and arm 2 below
    theta_min."""
    p = p0.copy()
    p[3] = 140 * DEG
    g, q, *_ = rows(p)
    q_ik = model.inverse_kinematics(p, sheet, patient)
    np.testing.assert_allclose(q, q_ik, atol=1e-12)
    assert q[0] > limits.theta_max and q[1] < limits.theta_min
    assert g["theta_max_1"] == pytest.approx(q_ik[0] / limits.theta_max - 1, abs=1e-12)
    assert g["theta_min_2"] == pytest.approx(1 - q_ik[1] / limits.theta_min, abs=1e-12)
    assert g["theta_max_1"] > 0 and g["theta_min_2"] > 0
    assert g["theta_min_1"] < 0 and g["theta_max_2"] < 0


def test_no_slip_rows_cross_at_the_slip_limit(rows, p0, patient, limits):
    """The no-slip rows change sign at the inclination :func:`planner.slip.phi_max` finds
    for this patient's aspect ratio, mu and factor of safety (at alpha = 100 deg); turning
    left (phi > 0) loads ``no_slip_-``, turning right ``no_slip_+``."""
    phi_max = float(slip.phi_max(patient.aspect, patient.mu, p0[3], fos=limits.factor_of_safety))
    assert 15 * DEG < phi_max < 20 * DEG
    for sign, loaded, other in ((1, "no_slip_-", "no_slip_+"), (-1, "no_slip_+", "no_slip_-")):
        p = p0.copy()
        p[2] = sign * phi_max
        g, *_ = rows(p)
        assert g[loaded] == pytest.approx(0.0, abs=1e-8)
        p[2] = sign * (phi_max + 1 * DEG)
        g, *_ = rows(p)
        assert g[loaded] > 0 and g[other] < 0
        p[2] = sign * (phi_max - 1 * DEG)
        g, *_ = rows(p)
        assert g[loaded] < 0 and g[other] < 0


def test_clearance_and_edge_rows_cross(rows, p0, patient, bed, limits):
    p = p0.copy()
    p[1] = patient.b + 0.5 * limits.clearance           # half the least gap
    g, *_ = rows(p)
    assert g["clearance"] == pytest.approx(0.5, abs=1e-9)
    p = p0.copy()
    p[0] = 0.25                                           # 2 cm from the right edge
    g, *_ = rows(p)
    assert g["edge_right"] == pytest.approx(1 - (bed.width / 2 - 0.25 - patient.a) / limits.edge_margin,
                                            abs=1e-9)
    assert g["edge_right"] > 0 and g["edge_left"] < 0
    p[0] = -0.25
    g, *_ = rows(p)
    assert g["edge_left"] > 0 and g["edge_right"] < 0


def test_tension_row_crosses_when_a_segment_goes_slack(rows, p0, patient):
    """``beta1`` given off its equilibrium: segment 2 vertical carries all the weight and
    segment 1 none (the sheet would push), so ``tension_1`` crosses and ``tension_2`` holds."""
    g, *_, T = rows(p0, beta1=math.pi / 2 + p0[3] - 1e-6)
    assert T[0] < 0.02 * patient.mass * 9.81
    assert g["tension_1"] > 0 and g["tension_2"] < 0


# ------------------------------------------------------------------ scaling by the limit
UPPER = {"alpha_max": ["alpha_max"], "theta_max": ["theta_max_1", "theta_max_2"],
         "theta_rate": ["theta_rate_1+", "theta_rate_1-", "theta_rate_2+", "theta_rate_2-"],
         "gamma_rate": ["gamma_rate_1+", "gamma_rate_1-", "gamma_rate_2+", "gamma_rate_2-"],
         "arm_torque": ["arm_torque_1+", "arm_torque_1-", "arm_torque_2+", "arm_torque_2-"],
         "roller_torque": ["roller_torque_1", "roller_torque_2"],
         "phi_rate": ["phi_rate+", "phi_rate-"], "phi_acc": ["phi_acc+", "phi_acc-"]}
"""Rows ``value / limit - 1`` of each limit field."""
LOWER = {"alpha_min": ["alpha_min"], "theta_min": ["theta_min_1", "theta_min_2"],
         "clearance": ["clearance"], "edge_margin": ["edge_left", "edge_right"]}
"""Rows ``1 - value / limit``."""
SQUARED = {"com_speed": ["com_speed"], "com_acc": ["com_acc"]}
"""Rows ``value^2 / limit^2 - 1``."""


@pytest.mark.parametrize("field", sorted({**UPPER, **LOWER, **SQUARED}))
def test_rows_scale_with_their_limit(rows, p0, limits, field):
    """Changing one limit by a factor k moves exactly its rows, as their scaling predicts;
    every other row keeps its value."""
    k = 1.25
    base, *_ = rows(p0, PDOT, PACC)
    changed, *_ = rows(p0, PDOT, PACC, lim=_lim(limits, **{field: k * getattr(limits, field)}))
    own = UPPER.get(field) or LOWER.get(field) or SQUARED[field]
    for name in own:
        if field in UPPER:
            expected = (base[name] + 1) / k - 1
        elif field in LOWER:
            expected = 1 - (1 - base[name]) / k
        else:
            expected = (base[name] + 1) / k ** 2 - 1
        assert changed[name] == pytest.approx(expected, rel=1e-9, abs=1e-12), name
    for name in set(base) - set(own):
        assert changed[name] == pytest.approx(base[name], rel=1e-12, abs=1e-12), name


def test_workspace_rows_scale_with_the_least_discriminant(rows, p0, limits, bed):
    base, *_ = rows(p0)
    changed, *_ = rows(p0, lim=_lim(limits, workspace_margin=0.05))
    for i, arm in enumerate((bed.arm1, bed.arm2)):
        name = f"workspace_{i + 1}"
        disc = (1 - base[name]) * workspace_min_discriminant(arm, limits.workspace_margin)
        assert changed[name] == pytest.approx(1 - disc / workspace_min_discriminant(arm, 0.05),
                                              rel=1e-9)
        assert changed[name] > base[name]


def test_slip_tightening_raises_the_no_slip_rows_by_itself(rows, p0, limits):
    p = p0.copy()
    p[2] = 10 * DEG
    base, *_ = rows(p)
    tight, *_ = rows(p, lim=limits_vector(limits, slip_tightening=0.05))
    for name in ("no_slip_+", "no_slip_-"):
        assert tight[name] == pytest.approx(base[name] + 0.05, abs=1e-12)
    for name in set(base) - {"no_slip_+", "no_slip_-"}:
        assert tight[name] == base[name]


def test_factor_of_safety_enters_through_mu_eff_not_the_limit_vector(rows, p0, limits):
    """The vector's FoS entry is not read by the stage rows (``mu_eff = mu / FoS`` is
    its own argument); the rows' other limits are unaffected by it."""
    base, *_ = rows(p0, PDOT, PACC)
    changed, *_ = rows(p0, PDOT, PACC, lim=_lim(limits, factor_of_safety=3.0))
    assert changed == base


# ------------------------------------------------------------------ joint accelerations
def test_joint_acceleration_rows_by_hand(limits):
    qa = np.array([0.1, -0.1, 2.0, -1.0])
    qb = np.array([0.2, -0.3, 3.0, -4.0])
    h = 0.1
    # accelerations (1, -2, 10, -30) rad/s^2 against 40 deg/s^2 (arms), 360 deg/s^2 (rollers)
    ta, ga = math.radians(40.0), math.radians(360.0)
    expected = [1 / ta - 1, -1 / ta - 1, -2 / ta - 1, 2 / ta - 1,
                10 / ga - 1, -10 / ga - 1, -30 / ga - 1, 30 / ga - 1]
    got = np.asarray(joint_acceleration_rows(qa, qb, h, limits_vector(limits))).ravel()
    assert got.shape == (len(JOINT_ACC_NAMES),) == (8,)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert JOINT_ACC_NAMES == ("theta_acc_1+", "theta_acc_1-", "theta_acc_2+", "theta_acc_2-",
                               "gamma_acc_1+", "gamma_acc_1-", "gamma_acc_2+", "gamma_acc_2-")
    positive = {n for n, v in zip(JOINT_ACC_NAMES, got) if v > 0}
    assert positive == {"theta_acc_1+", "theta_acc_2-", "gamma_acc_1+", "gamma_acc_2-"}


def test_joint_acceleration_rows_scale_with_their_limit(limits):
    qa, qb, h = np.zeros(4), np.array([0.05, 0.05, 0.5, 0.5]), 0.1
    base = np.asarray(joint_acceleration_rows(qa, qb, h, limits_vector(limits))).ravel()
    lim = _lim(limits, theta_acc=2 * limits.theta_acc)
    got = np.asarray(joint_acceleration_rows(qa, qb, h, lim)).ravel()
    np.testing.assert_allclose(got[:4], (base[:4] + 1) / 2 - 1, rtol=1e-12)
    np.testing.assert_array_equal(got[4:], base[4:])
    # a rate held constant is no acceleration: every row at -1
    same = np.asarray(joint_acceleration_rows(qb, qb, h, limits_vector(limits))).ravel()
    np.testing.assert_array_equal(same, -1.0)

"""The forward model's sheet, as a plant may have it: stretching under tension (a
compliance ``c = 1 / EA``) and kinetic friction below static, against hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import ParameterError
from planner.params import Limits, Patient
from planner.tasks import hang_height

EA = 20000.0
"""The virtual bed's default axial stiffness [N]."""


def _state(model, patient, phi_deg=20.0, alpha_deg=100.0):
    p = np.array([0.0, hang_height(patient, model.bed, Limits(), math.radians(phi_deg)),
                  math.radians(phi_deg), math.radians(alpha_deg)])
    beta1 = float(model.solve_beta1(p[2], p[3], patient))
    sheet = model.reference_sheet(p, patient, Limits())
    return p, beta1, sheet


def test_stretch_lengthens_each_free_segment_by_t_l_over_ea(model, forward, patient, bed):
    """Only the rollers move, each by T_i L_i / (EA r_i): the free segment of length L_i
    under tension T_i is T_i / EA longer than its material (hand-worked from the statics
    tensions and the free lengths of the inverse kinematics)."""
    p, beta1, sheet = _state(model, patient, phi_deg=0.0)
    q0 = model.inverse_kinematics(p, sheet, patient)
    _, _, L = model.ik(p, beta1, sheet, patient.vector())
    L = np.asarray(L).ravel()
    st = model.statics(p[2], p[3], patient)
    T = np.array([float(st.T1), float(st.T2)])
    qs = forward.joints(p, beta1, sheet, patient, 1.0 / EA)
    expect = q0 + np.array([0.0, 0.0, T[0] * L[0] / EA / bed.roller1,
                            -T[1] * L[1] / EA / bed.roller2])
    assert np.allclose(qs, expect, rtol=0, atol=1e-12)
    assert 0.005 < float(np.max(T)) / EA < 0.05      # "a few per cent" at this tension


def test_stretched_joints_hang_the_body_where_they_were_computed(model, forward, patient):
    p, beta1, sheet = _state(model, patient, phi_deg=25.0)
    qs = forward.joints(p, beta1, sheet, patient, 1.0 / EA)
    res = forward.solve(qs, sheet, patient, p, beta1, compliance=1.0 / EA)
    assert not res.slipped and np.allclose(res.p, p, atol=1e-10)
    # the same joints on an inextensible sheet hang the body higher (shorter sheet)
    res0 = forward.solve(qs, sheet, patient, p, beta1)
    assert res0.p[1] > p[1] + 1e-3


def test_zero_compliance_is_the_inextensible_model(model, forward, patient):
    p, beta1, sheet = _state(model, patient, phi_deg=15.0)
    q = model.inverse_kinematics(p, sheet, patient) + np.array([0.01, -0.01, 0.05, 0.02])
    a = forward.solve(q, sheet, patient, p, beta1)
    b = forward.solve(q, sheet, patient, p, beta1, compliance=0.0, mu_kinetic_factor=1.0)
    assert np.array_equal(a.p, b.p) and a.beta1 == b.beta1


def _patient_with_margin(model, fraction, phi_deg=20.0, alpha_deg=100.0):
    """A patient whose friction holds ``fraction`` of the tension ratio of the state:
    ``mu (pi - alpha) = fraction |ln(T1/T2)|``."""
    base = Patient()
    st = model.statics(math.radians(phi_deg), math.radians(alpha_deg), base)
    mu = fraction * abs(float(st.log_ratio)) / (math.pi - math.radians(alpha_deg))
    return base.replace(mu=mu)


def _slipping_result(model, forward, fraction, k, was_slipping=False):
    pat = _patient_with_margin(model, fraction)
    p, beta1, sheet = _state(model, pat)
    q = model.inverse_kinematics(p, sheet, pat)
    return pat, forward.solve(q, sheet, pat, p, beta1, mu_kinetic_factor=k,
                              was_slipping=was_slipping)


@pytest.mark.parametrize("k", [1.0, 0.8, 0.6])
def test_a_sliding_sheet_stops_where_kinetic_friction_holds(model, forward, k):
    """Static friction 10 % short of the state's demand: the sheet slides until the capstan
    relation holds with the kinetic friction, |ln(T1/T2)| = k mu (pi - alpha)."""
    pat, res = _slipping_result(model, forward, 0.9, k)
    assert res.slipped and abs(res.slip) > 0
    st = model.statics(res.p[2], res.p[3], pat, beta1=res.beta1)
    assert abs(float(st.log_ratio)) == pytest.approx(k * pat.mu * (math.pi - res.p[3]), abs=1e-9)


def test_kinetic_friction_lets_the_sheet_slide_further(model, forward):
    slips = [abs(_slipping_result(model, forward, 0.9, k)[1].slip) for k in (1.0, 0.8)]
    assert slips[1] > slips[0] > 0


def test_a_sliding_sheet_needs_kinetic_friction_to_stick_again(model, forward):
    """Static friction 10 % above the demand, kinetic 80 % of static (12 % below it): at
    rest the sheet holds; sliding, it goes on sliding."""
    _, at_rest = _slipping_result(model, forward, 1.1, 0.8, was_slipping=False)
    pat, sliding = _slipping_result(model, forward, 1.1, 0.8, was_slipping=True)
    assert not at_rest.slipped and at_rest.slip == 0.0
    assert sliding.slipped and abs(sliding.slip) > 0


@pytest.mark.parametrize("kw", [dict(mu_kinetic_factor=0.0), dict(mu_kinetic_factor=1.2),
                                dict(compliance=-1e-5), dict(compliance=float("nan"))])
def test_bad_plant_parameters_are_refused(model, forward, patient, kw):
    p, beta1, sheet = _state(model, patient, phi_deg=0.0)
    q = model.inverse_kinematics(p, sheet, patient)
    with pytest.raises(ParameterError):
        forward.solve(q, sheet, patient, p, beta1, **kw)

"""The tension ratio from the roller torques (runtime.torque_ratio): hand-worked cases, the
friction removed in the right sense, the uncertainty propagated (checked by Monte Carlo
against the sensor model of the virtual bed), and the cases it refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import ParameterError
from planner.params import Bed
from runtime.sim.motors import RollerTorqueSensor
from runtime.torque_ratio import (
    FRICTION_SPEED,
    DriveModel,
    drive_friction,
    torque_log_ratio,
)

EXACT = DriveModel(coulomb_nm=0.0, viscous_nms=0.0, gain_error=0.0, noise_nm=0.0)


def test_hand_worked_ratio_equal_radii():
    r = torque_log_ratio([12.0, 6.0], [0.0, 0.0], drive=EXACT)
    assert r.log_ratio == pytest.approx(math.log(2.0))
    assert r.tensions == pytest.approx((12.0 / 0.03, 6.0 / 0.03))
    assert r.sigma == 0.0 and r.uncertainty == 0.0


def test_unequal_radii_do_not_cancel():
    bed = Bed(roller1=0.04, roller2=0.02)
    r = torque_log_ratio([8.0, 2.0], None, bed=bed, drive=EXACT)
    assert r.log_ratio == pytest.approx(math.log((8 / 0.04) / (2 / 0.02)))


def test_friction_is_removed_in_the_winding_sense():
    d = DriveModel(coulomb_nm=0.3, viscous_nms=0.05, gain_error=0.0, noise_nm=0.0,
                   friction_rel_sigma=0.0)
    w = np.array([1.0, 1.0])            # roller 1 winds, roller 2 unwinds (gamma2 > 0)
    f = drive_friction(w, 0.3, 0.05)
    assert f[0] == pytest.approx(0.3 * math.tanh(1 / FRICTION_SPEED) + 0.05)
    assert f[1] == pytest.approx(-f[0])
    r = torque_log_ratio(np.array([10.0, 5.0]) + f, w, drive=d)
    assert r.log_ratio == pytest.approx(math.log(2.0))


def test_refuses_slack_or_missing():
    assert torque_log_ratio(None) is None
    assert torque_log_ratio([10.0, 0.5], [0, 0]) is None          # below 3 sigma
    assert torque_log_ratio([10.0, -2.0], [0, 0]) is None
    assert torque_log_ratio([float("nan"), 2.0]) is None
    with pytest.raises(ParameterError):
        DriveModel(gain_error=1.0)
    with pytest.raises(ParameterError):
        DriveModel(noise_nm=-1)


def test_uncertainty_grows_at_rest_and_without_speed():
    moving = torque_log_ratio([15.0, 10.0], [0.5, -0.5])
    rest = torque_log_ratio([15.0, 10.0], [0.0, 0.0])
    unknown = torque_log_ratio([15.0, 10.0], None)
    assert moving.uncertainty < rest.uncertainty
    assert rest.uncertainty == pytest.approx(unknown.uncertainty)
    e = 0.1
    assert moving.uncertainty > math.log(1.1 / 0.9)               # the gain bound is in it
    f = drive_friction([0.5, -0.5], 0.3, 0.05)       # both drives move against friction
    assert f == pytest.approx([0.325, 0.325], abs=1e-6)
    load = np.array([15.0, 10.0]) - f
    var = 0.5 ** 2 + (0.3 * f) ** 2
    assert moving.sigma == pytest.approx(math.sqrt(np.sum(var / load ** 2) + 2 * e * e / 3),
                                         rel=1e-9)


@pytest.mark.parametrize("w", [(0.4, -0.3), (0.0, 0.0), (-0.2, 0.6)])
def test_monte_carlo_against_the_sensor_model(w):
    """Over many drives (gains drawn in +-10 %) and readings, ``sigma`` is the spread of
    the estimate, and ``uncertainty`` covers at least 95 % for every single drive."""
    tau_true = np.array([17.0, 9.0])
    truth = math.log(17.0 / 9.0)
    rng = np.random.default_rng(1)
    errs, worst = [], 1.0
    for _ in range(200):
        sensor = RollerTorqueSensor(rng, 0.1, 0.5, 0.3, 0.05)
        inside = 0
        for _ in range(50):
            r = torque_log_ratio(sensor.measure(tau_true, w), w)
            errs.append(r.log_ratio - truth)
            inside += r.agrees(truth)
        worst = min(worst, inside / 50)
    errs = np.array(errs)
    assert abs(errs.mean()) < 0.02
    assert np.std(errs) == pytest.approx(r.sigma, rel=0.15)
    assert worst >= 0.9              # per drive (50 readings each: sampling slack)

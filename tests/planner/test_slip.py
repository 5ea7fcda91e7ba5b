"""The no-slip limits (planner.slip): phi_max, alpha_max and the Table 2.1 comparison."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import slip
from planner.errors import ParameterError
from planner.params import Patient

CYL = Patient(a=2.9, b=1.0, mass=1.0, mu=1.0)
TABLE_ALPHAS_DEG = [40, 45, 50, 55, 60, 65, 70, 80, 85]


@pytest.mark.parametrize("fos", [1.0, 1.5, 2.0])
def test_margin_changes_sign_at_phi_max(model, fos):
    alpha = math.radians(40)
    phi_star = float(slip.phi_max(2.9, 0.2, alpha, fos=fos))
    assert 0 < phi_star < math.radians(89.5)
    mu_eff = 0.2 / fos
    before = float(model.statics(phi_star - 1e-6, alpha, CYL, mu_eff=mu_eff).margin)
    after = float(model.statics(phi_star + 1e-6, alpha, CYL, mu_eff=mu_eff).margin)
    assert before > 0 > after
    # and it is the first sign change: positive everywhere before it
    grid = np.linspace(0.0, phi_star - 1e-6, 200)
    assert np.all(model.statics(grid, alpha, CYL, mu_eff=mu_eff).margin > 0)


def test_phi_max_value_and_fos_order():
    a = math.radians(40)
    p1, p15, p2 = (float(slip.phi_max(2.9, 0.2, a, fos=f)) for f in (1.0, 1.5, 2.0))
    assert math.degrees(p1) == pytest.approx(45.1585, abs=1e-3)
    assert p1 > p15 > p2
    # the factor of safety only divides mu
    assert p15 == pytest.approx(float(slip.phi_max(2.9, 0.2 / 1.5, a)), abs=1e-12)


def test_phi_max_decreases_with_alpha_over_the_table():
    alphas = np.radians(TABLE_ALPHAS_DEG)
    phis = slip.phi_max(2.9, 0.2, alphas)
    assert phis.shape == (9,)
    assert np.all(np.isfinite(phis))
    assert np.all(np.diff(phis) < 0)
    # vectorised = one by one
    for a, p in zip(alphas[[0, 4, 8]], phis[[0, 4, 8]]):
        assert float(slip.phi_max(2.9, 0.2, a)) == pytest.approx(p, abs=1e-12)


def test_phi_max_increases_with_mu():
    a = math.radians(60)
    vals = [float(slip.phi_max(2.9, mu, a)) for mu in (0.1, 0.2, 0.3)]
    assert vals[0] < vals[1] < vals[2]


def test_phi_max_nan_when_no_slip():
    """A circle never slips (equal tensions at every phi)."""
    assert math.isnan(float(slip.phi_max(1.0, 0.2, math.radians(60))))


def test_alpha_max_inverts_phi_max():
    alphas = np.radians([40, 60, 85])
    phis = slip.phi_max(2.9, 0.2, alphas)
    am = slip.alpha_max(2.9, [0.2], phis)
    assert am.shape == (1, 3)
    assert am[0] == pytest.approx(alphas, abs=1e-7)


def test_alpha_max_margin_sign_and_shape(model):
    mus = [0.1, 0.3]
    phis = np.radians([25.0, 40.0, 60.0])
    am = slip.alpha_max(2.9, mus, phis)
    assert am.shape == (2, 3)
    for i, mu in enumerate(mus):
        for j, phi in enumerate(phis):
            a = am[i, j]
            assert float(model.statics(phi, a - 1e-6, CYL, mu_eff=mu).margin) >= 0
            assert float(model.statics(phi, a + 1e-6, CYL, mu_eff=mu).margin) < 0
    # more friction allows a larger alpha; a larger inclination a smaller one
    assert np.all(am[1] > am[0])
    assert np.all(np.diff(am, axis=1) < 0)


def test_alpha_max_at_zero_inclination_is_180():
    am = slip.alpha_max(2.9, [0.1, 0.9], [0.0])
    assert np.degrees(am[:, 0]) == pytest.approx([180.0, 180.0], abs=1e-6)


def test_alpha_max_fos_is_mu_over_fos():
    phis = np.radians([20.0, 45.0])
    assert slip.alpha_max(2.9, [0.3], phis, fos=1.5) == pytest.approx(
        slip.alpha_max(2.9, [0.2], phis), abs=1e-10)


@pytest.mark.parametrize("kwargs,name", [
    (dict(aspect=0.5, mu=0.2), "aspect"), (dict(aspect=float("nan"), mu=0.2), "aspect"),
    (dict(aspect=2.9, mu=-1.0), "mu"), (dict(aspect=2.9, mu=0.0), "mu"),
    (dict(aspect=2.9, mu=float("nan")), "mu"), (dict(aspect=2.9, mu=0.2, fos=0.5), "fos"),
    (dict(aspect=2.9, mu=0.2, fos=float("nan")), "fos"),
])
def test_bad_slip_arguments(kwargs, name):
    with pytest.raises(ParameterError) as exc:
        slip.phi_max(alpha=1.0, **kwargs)
    assert exc.value.name == name
    aspect, mu, fos = kwargs["aspect"], kwargs["mu"], kwargs.get("fos", 1.0)
    with pytest.raises(ParameterError) as exc:
        slip.alpha_max(aspect, [mu], [0.3], fos=fos)
    assert exc.value.name == name


def test_phi_max_bad_alpha():
    with pytest.raises(ParameterError) as exc:
        slip.phi_max(2.9, 0.2, 3.5)
    assert exc.value.name == "alpha"


def test_load_table():
    rows = slip.load_table()
    assert [r.alpha_deg for r in rows] == TABLE_ALPHAS_DEG
    assert [r.measured_phi_max_deg for r in rows] == [53, 50, 43, 40, 39, 37, 36, 32, 30]


@pytest.fixture(scope="module")
def comparison(table_comparison):
    return table_comparison


def test_compare_table(comparison):
    rows = comparison["rows"]
    assert len(rows) == 9
    model = np.degrees(slip.phi_max(2.9, 0.2, np.radians(TABLE_ALPHAS_DEG)))
    for r, m in zip(rows, model):
        assert r["model_phi_max_deg"] == pytest.approx(m, abs=1e-3)
        assert r["error_deg"] == pytest.approx(r["model_phi_max_deg"] - r["measured_phi_max_deg"],
                                               abs=2e-3)
    rms = math.sqrt(np.mean([r["error_deg"] ** 2 for r in rows]))
    assert comparison["rms_deg_at_measured_mu"] == pytest.approx(rms, abs=1e-2)
    assert comparison["measured_mu"] == 0.2 and comparison["aspect"] == 2.9
    assert 0.05 <= comparison["fitted_mu"] <= 1.0
    assert comparison["rms_deg_at_fitted_mu"] <= comparison["rms_deg_at_measured_mu"]
    assert "calibration" in comparison["note"]


def test_fitted_mu_is_a_local_minimum(comparison):
    mu = comparison["fitted_mu"]
    measured = np.array([r["measured_phi_max_deg"] for r in comparison["rows"]])
    alphas = np.radians(TABLE_ALPHAS_DEG)

    def rms(m):
        return math.sqrt(np.mean((np.degrees(slip.phi_max(2.9, m, alphas)) - measured) ** 2))

    assert rms(mu) == pytest.approx(comparison["rms_deg_at_fitted_mu"], abs=2e-3)
    assert rms(mu) <= rms(mu * 0.95) + 1e-9
    assert rms(mu) <= rms(mu * 1.05) + 1e-9

"""The thesis's sequential strategy (planner.strategies.thesis): 3.2's alpha-then-tilt scheme
stepped by the controller of (3.17)-(3.18), smoothed, checked and saved like an optimal
plan, on a 30-degree left turn of the default patient under the default limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import planfile
from planner.checker import check_document
from planner.params import Limits, Patient
from planner.planning import PlanInfeasible
from planner.saturation import SATURATION
from planner.smoothing import CONTROL_RATE_HZ
from planner.strategies.thesis import HOLD_MARGIN, PHASE_CODES, TimeLaw, hold_alpha, phases, step_bounds
from planner.tasks import Task

TURN = Task("turn", "left", math.radians(30.0))


@pytest.fixture(scope="module")
def thesis(planner):
    return planner.plan(TURN, Patient(), Limits(), strategy="thesis")


@pytest.fixture(scope="module")
def optimal(turn_plan):
    """The optimal strategy's plan of the same turn (tests/conftest.py plans it once)."""
    return turn_plan


def test_plan_is_valid(thesis):
    s = thesis.summary
    assert s["valid"] is True, thesis.doc["check"]["violations"]
    assert thesis.doc["check"]["violations"] == []
    assert s["strategy"] == "thesis" and thesis.doc["strategy"] == "thesis"
    assert thesis.nlp is None and thesis.attempts == 1
    assert s["min_margin_with_fos"] >= 0.0
    assert s["iterations"] == s["steps"] == len(thesis.doc["knots"]["t"]) - 1
    assert s["phases"] == ["alpha", "tilt"]
    assert 0.0 < s["jacobian_drift_rad"] < 0.5


def test_slower_than_the_optimal_strategy(thesis, optimal):
    assert optimal.summary["valid"] is True
    assert thesis.summary["duration_s"] > optimal.summary["duration_s"]


def test_alpha_held_during_the_tilt(thesis, planner):
    k = thesis.doc["knots"]
    tilt = np.nonzero(k["phase"] == PHASE_CODES["tilt"])[0]
    assert tilt.size > 5
    held = k["p"][np.concatenate([[tilt[0] - 1], tilt]), 3]  # from the tilt's start on
    alpha_hold = math.radians(thesis.summary["alpha_hold_deg"])
    assert np.max(np.abs(held - alpha_hold)) <= 1e-9
    # ... and before it alpha alone moved, at constant x_c, y_c, phi (3.2)
    first = k["p"][:tilt[0]]
    assert np.all(np.diff(first[:, 3]) < 0)
    assert np.max(np.abs(first[:, :3] - k["p"][0, :3])) == 0.0
    # the held alpha keeps the no-slip margin with FoS at every phi of the tilt ...
    pl = planner
    phis = np.linspace(0.0, TURN.angle, 61)
    patient, limits = Patient(), Limits()
    mu_eff = patient.mu / limits.factor_of_safety
    margin = pl.model.statics(phis, np.full_like(phis, alpha_hold), patient, mu_eff=mu_eff).margin
    assert np.min(margin) >= HOLD_MARGIN - 1e-6
    # ... and it is the largest such alpha
    wider = pl.model.statics(phis, np.full_like(phis, alpha_hold + 1e-3), patient, mu_eff=mu_eff)
    assert np.min(wider.margin) < HOLD_MARGIN


def test_every_step_obeys_the_saturation(thesis):
    dp = np.abs(np.diff(thesis.doc["knots"]["p"], axis=0))
    assert np.all(dp <= SATURATION * (1 + 1e-9))  # 1 mm on x_c, y_c; 0.05 rad on phi, alpha
    assert np.max(dp[:, 0:2]) <= 1e-3 + 1e-12
    assert np.max(dp[:, 2:4]) <= 0.05 + 1e-12
    # the controller's step is saturated (3.17): most steps use a full component
    assert np.mean(np.max(dp / SATURATION, axis=1) > 0.999) > 0.8


def test_jacobian_steps_are_the_thesis_update(thesis, planner):
    """q_{k+1} = q_k + J(p_k) dp_k (3.18); the exact IK q sits within the reported drift."""
    k = thesis.doc["knots"]
    sheet = np.asarray(thesis.doc["sheet"])
    for i in (0, 10, 20, len(k["t"]) - 2):
        J = planner.model.jacobian_q_p(k["p"][i], sheet, Patient())
        step = J @ (k["p"][i + 1] - k["p"][i])
        assert np.allclose(k["q_jacobian"][i + 1] - k["q_jacobian"][i], step, atol=1e-12)
    drift = np.max(np.abs(k["q_jacobian"] - k["q"]))
    assert drift == pytest.approx(thesis.summary["jacobian_drift_rad"])


def test_steps_are_timed_within_the_limits(thesis):
    k = thesis.doc["knots"]
    h = np.diff(k["t"])
    bound = step_bounds(np.diff(k["p"], axis=0), np.diff(k["q"], axis=0), Limits(), CONTROL_RATE_HZ)
    assert np.all(h >= bound * (1 - 1e-9))
    assert np.min(h) >= 1.0 / CONTROL_RATE_HZ
    # at rest at the start, at the phase change and at the end
    change = int(np.nonzero(k["phase"] == PHASE_CODES["tilt"])[0][0]) - 1
    for i in (0, change, len(h)):
        assert np.max(np.abs(k["qdot"][i])) < 1e-9 and np.max(np.abs(k["pdot"][i])) < 1e-9


def test_reaches_the_goal(thesis):
    goal = math.radians(30.0)
    k = thesis.doc["knots"]
    assert k["p"][-1, 2] == pytest.approx(goal, abs=1e-6)
    assert thesis.summary["final_p"][2] == pytest.approx(goal, abs=1e-6)
    assert thesis.doc["samples"]["p_replayed"][-1, 2] == pytest.approx(goal, abs=1e-6)
    assert thesis.doc["samples"]["t"][-1] == pytest.approx(thesis.summary["duration_s"])


def test_saves_and_loads(thesis, tmp_path):
    out = planfile.save(thesis.doc, tmp_path / "thesis.json")
    doc = planfile.load(out)
    assert doc["strategy"] == "thesis"
    assert doc["summary"]["valid"] is True
    assert doc["summary"]["duration_s"] == pytest.approx(thesis.summary["duration_s"])
    for key in ("t", "p", "q", "qdot"):
        assert np.allclose(doc["knots"][key], thesis.doc["knots"][key])
    assert np.allclose(doc["samples"]["q"], thesis.doc["samples"]["q"])
    assert check_document(doc).valid


def test_phase_order_for_supine(planner):
    """Supine: alpha to the held value, tilt back at held alpha, then open alpha (3.2)."""
    patient, limits = Patient(), Limits()
    spec = planner.context.spec(Task("supine", "left", math.radians(30.0)), patient, limits)
    hold, failing = hold_alpha(planner.model, patient, limits, spec.p_start[2], 0.0)
    assert failing is None
    names = [ph.name for ph in phases(spec, hold)]
    assert names[-2:] == ["tilt", "alpha_final"]
    tilt, final = phases(spec, hold)[-2:]
    assert tilt.p_a[3] == tilt.p_b[3] == hold and tilt.p_b[2] == 0.0
    assert final.p_b[3] == pytest.approx(limits.alpha_max)


def test_no_alpha_holds_raises(planner):
    """An off-centre centre of mass slips at every alpha a few degrees into a left turn."""
    with pytest.raises(PlanInfeasible) as info:
        planner.plan(TURN, Patient(com_offset=(0.03, -0.02)), Limits(), strategy="thesis")
    assert "thesis strategy" in str(info.value)
    assert info.value.binding in (["no_slip_-"], ["no_slip_+"])


@pytest.mark.parametrize("vmax", [0.3, 10.0])  # cruising, and a move too short to cruise
def test_time_law_is_a_limited_rest_to_rest_move(vmax):
    """ruckig's rest-to-rest S-curve: at rest at both ends, within the limits, time_at
    inverts s(t), and slowed(r) runs the same move r times slower."""
    law = TimeLaw.rest_to_rest(1.0, vmax, 0.5, 2.0)
    t = np.linspace(0.0, law.duration, 401)
    s, v, a = law.state(t)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    assert abs(v[0]) + abs(v[-1]) + abs(a[0]) + abs(a[-1]) < 1e-12
    assert np.max(np.abs(v)) <= vmax * (1 + 1e-9) and np.max(np.abs(a)) <= 0.5 * (1 + 1e-9)
    assert max(abs(j) for j in law.jerks) <= 2.0 * (1 + 1e-9)
    assert sum(law.durations) == pytest.approx(law.duration)
    inner = t[20:-20]
    assert np.allclose(law.time_at(law.state(inner)[0]), inner, atol=1e-6)
    slow = law.slowed(2.0)
    assert slow.duration == pytest.approx(2.0 * law.duration)
    s2, v2, a2 = slow.state(2.0 * t)
    assert np.allclose(s2, s, atol=1e-12) and np.allclose(v2, v / 2, atol=1e-12)
    assert np.allclose(a2, a / 4, atol=1e-12)

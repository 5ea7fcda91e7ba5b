"""The chained ruckig profile (planner.smoothing): a joint riding its speed limit does not
stretch the motion (ruckig's blocked durations under the knot-jerk cap)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import planner.smoothing as smoothing
from planner.constraints import JointBox
from planner.params import Limits, Patient
from planner.tasks import Task

DATA = Path(__file__).parent / "data" / "speed_limit_knots.json"


def knots():
    d = json.loads(DATA.read_text())
    return tuple(np.asarray(d[k], float) for k in ("t", "q", "qdot", "qddot"))


def test_a_joint_at_its_speed_limit_keeps_the_motion_as_long_as_planned():
    """The knots of a re-plan (100 knots) whose roller 2 rides its speed limit: before, 14
    segments came out 67 times their interval and the 3.65 s motion 37.5 s long (the plan
    was then refused); each segment is now within 1 % of its interval, the whole within
    0.1 %, and inside every joint limit."""
    t, q, qd, qa = knots()
    box = JointBox(Limits())
    assert np.max(np.abs(qd[:, 3]) / box.vmax[3]) == pytest.approx(1.0, abs=1e-6)
    prof = smoothing.smooth(t, q, qd, qa, Limits())
    ratio = np.diff(prof.t_knots) / np.diff(t)
    assert ratio.max() <= 1.0 + smoothing.STRETCH_TOLERANCE
    assert prof.duration == pytest.approx(t[-1], rel=1e-3)
    ts, qs, qds, qas = prof.sample(1000.0)
    assert np.all(np.abs(qds) <= box.vmax * (1 + 1e-9))
    assert np.all(np.abs(qas) <= box.amax * (1 + 1e-9))
    assert np.allclose(qs[-1], q[-1], atol=1e-9)


def test_without_the_second_calculation_those_knots_stretch(monkeypatch):
    """The same knots with the retry off (the former behaviour): the stretch the retry
    answers is real, so the test above can fail."""
    monkeypatch.setattr(smoothing, "STRETCH_TOLERANCE", float("inf"))
    t, q, qd, qa = knots()
    prof = smoothing.smooth(t, q, qd, qa, Limits())
    assert prof.duration > 5.0 * t[-1]


def test_a_knot_at_the_speed_limit_while_decelerating_is_smoothed():
    """Found by a hostile test (a 10-knot largest-turn search, exit 70): a knot whose rate
    is above the speed limit (clipped to 0.999 of it) while it decelerates made ruckig raise
    "DoF 1 will inevitably have reached a velocity 0.349245 ... exceed its maximum velocity
    limit 0.349066". The knot's acceleration is now limited so that the motion through it
    stays within the limit (planner.smoothing.reachable_acceleration), and an input ruckig
    refuses outright would be a SmoothingError (exit 3), never an internal error."""
    from planner.params import Limits
    from planner.smoothing import smooth

    lim = Limits()
    vmax = lim.theta_rate
    t = np.array([0.0, 1.0, 2.0])
    q = np.zeros((3, 4))
    q[:, 1] = [0.0, 0.5 * vmax, 0.95 * vmax]
    qd = np.zeros((3, 4))
    qd[1, 1] = 1.038 * vmax               # as in the search: above the limit
    qa = np.zeros((3, 4))
    qa[1, 1] = -0.0409
    prof = smooth(t, q, qd, qa, lim)      # raised RuckigError before
    _, _, v, _ = prof.sample(100.0)
    assert np.max(np.abs(v[:, 1])) <= vmax * (1 + 1e-9)
    # the bound itself: |qd| + qa^2 / (2 jmax) <= vmax
    from planner.smoothing import reachable_acceleration

    j = np.array([1.58])
    capped = reachable_acceleration(np.array([0.999 * vmax]), np.array([-0.0409]),
                                    np.array([0.999 * vmax]), j)
    assert capped[0] == 0.0
    free = reachable_acceleration(np.array([0.5 * vmax]), np.array([-0.0409]),
                                  np.array([0.999 * vmax]), j)
    assert free[0] == -0.0409            # far from the limit: unchanged


def test_a_profile_ruckig_cannot_smooth_leaves_the_other_or_an_infeasible_request(
        planner, monkeypatch):
    """A SmoothingError of the refined profile is not the end of the plan: the profile
    through the knots alone is tried; when neither can be smoothed the request is
    PlanInfeasible (exit 3) naming "smoothing", never an internal error."""
    import planner.strategies.optimal as optimal
    from planner.feasibility import PlanInfeasible
    from planner.smoothing import SmoothingError
    from planner.tasks import Task

    real = optimal.smooth
    calls = []

    def first_fails(t, *args, **kwargs):
        calls.append(len(t))
        if len(calls) == 1:
            raise SmoothingError(3, "injected")
        return real(t, *args, **kwargs)

    monkeypatch.setattr(optimal, "smooth", first_fails)
    plan = planner.plan(Task.turn("left", 30))
    assert plan.summary["valid"] and len(calls) == 2 and calls[0] > calls[1]  # refined first

    def always_fails(*args, **kwargs):
        raise SmoothingError(0, "injected")

    monkeypatch.setattr(optimal, "smooth", always_fails)
    with pytest.raises(PlanInfeasible) as exc:
        planner.plan(Task.supine("left", 30))
    assert "smoothing" in exc.value.binding and exc.value.exit_code == 3


def test_knot_stretch_equation():
    """knot_stretch: max(1, r_v, sqrt(r_a), cbrt(r_j)) (1 + eps) with the knots' ratios to
    the joints' limits (the jerk between knots with ruckig's headroom); 1 within them; and
    the knots played that much slower are within them. The limits are those a plan is made
    with: the joints' accelerations less the executor's share (CORRECTION_ACC_SHARE)."""
    from planner.constraints import CORRECTION_ACC_SHARE, JointBox
    from planner.smoothing import JERK_HEADROOM, STRETCH_MARGIN, knot_stretch

    lim = Limits()
    box = JointBox.for_plans(lim)
    assert np.allclose(box.amax, (1 - CORRECTION_ACC_SHARE) * JointBox(lim).amax)
    assert np.array_equal(box.vmax, JointBox(lim).vmax)
    t0 = np.array([0.0, 0.5, 1.0])
    qa0 = np.zeros((3, 4))
    qa0[1, 0] = 0.95 * JointBox(lim).amax[0]    # within the limit, not within the plan's share
    assert knot_stretch(t0, np.zeros((3, 4)), qa0, lim) == pytest.approx(
        math.sqrt(0.95 / (1 - CORRECTION_ACC_SHARE)) * (1 + STRETCH_MARGIN))
    t = np.array([0.0, 0.5, 1.0])
    qd = np.zeros((3, 4))
    qa = np.zeros((3, 4))
    assert knot_stretch(t, qd, qa, lim) == 1.0
    qd[1, 0] = 0.9 * box.vmax[0]
    qa[1, 2] = 0.9 * box.amax[2]
    assert knot_stretch(t, qd, qa, lim) == 1.0               # within: unchanged
    qa[1, 2] = 4.0 * box.amax[2]                             # acceleration 4 times the limit
    assert knot_stretch(t, qd, qa, lim) == pytest.approx(2.0 * (1 + STRETCH_MARGIN))
    qa[1, 2] = 0.0
    t = np.array([0.0, 0.001, 0.002])                        # 1 ms apart: the jerk binds
    qa[1, 1] = 27.0 * 0.001 * box.jmax[1] / JERK_HEADROOM    # jerk 27 times what ruckig gets
    assert qa[1, 1] < box.amax[1]
    assert knot_stretch(t, qd, qa, lim) == pytest.approx(3.0 * (1 + STRETCH_MARGIN))
    qa[1, 1] = 0.0
    qd[1, 3] = 1.5 * box.vmax[3]
    assert knot_stretch(t, qd, qa, lim) == pytest.approx(1.5 * (1 + STRETCH_MARGIN))
    qa[1, 1] = 27.0 * 0.001 * box.jmax[1] / JERK_HEADROOM
    s = knot_stretch(t, qd, qa, lim)
    assert knot_stretch(s * t, qd / s, qa / s ** 2, lim) == 1.0   # slower: within


@pytest.mark.parametrize("tight", [{"theta_acc": math.radians(2.0)},
                                   {"gamma_acc": math.radians(20.0)},
                                   {"joint_jerk": math.radians(50.0)}])
def test_a_turn_under_tight_joint_limits_plans_valid_at_once(planner, tight):
    """Joint limits far below the defaults (1/20 of the arms' acceleration, 1/18 of the
    rollers', 1/40 of the jerk): the NLP bounds none of the joints' jerk nor their
    acceleration at a knot, ruckig could not keep to the knots' times and every attempt
    failed on deviation_from_plan; the refusal took 70-240 s of CPU. The knots played
    slower (knot_stretch): VALID in one NLP solve, slower than the default turn."""
    limits = Limits(**tight)
    plan = planner.plan(Task.turn("left", 30), Patient(), limits)
    assert plan.valid and plan.attempts == 1
    default = planner.plan(Task.turn("left", 30), Patient(), Limits())
    assert plan.duration_s > 1.5 * default.duration_s
    assert plan.summary["final_phi_deg"] == pytest.approx(30.0, abs=0.1)


def test_knot_stretch_factors_name_the_limit():
    from planner.constraints import JointBox
    from planner.smoothing import knot_stretch_factors

    lim = Limits()
    box = JointBox.for_plans(lim)          # the limits a plan is made with
    t = np.array([0.0, 0.5, 1.0])
    qd, qa = np.zeros((3, 4)), np.zeros((3, 4))
    qd[1, 3] = 6.0 * box.vmax[3]
    qa[1, 0] = 4.0 * box.amax[0]
    f = knot_stretch_factors(t, qd, qa, lim)
    assert f["gamma_rate"] == pytest.approx(6.0) and f["theta_rate"] == 0.0
    assert f["theta_acc"] == pytest.approx(2.0) and f["gamma_acc"] == 0.0
    assert max(f, key=lambda n: f[n]) == "gamma_rate"


def test_a_joint_far_too_slow_for_the_knots_is_refused_at_once_naming_it(planner):
    """Found by a hostile sweep: at a twentieth of gamma_rate (9 deg/s) the knots' rates
    near a singular pose asked for the turn tens of times slower, the profiles were
    1300-5200 s long, each replay of 130 000-520 000 samples took minutes and the 30-degree
    turn was refused after 136 s of CPU (the 80-degree one still after 10 minutes). Beyond
    MAX_KNOT_STRETCH (or a profile MAX_PROFILE_STRETCH times the NLP's) the smoothing fails
    at once, naming the joint limit."""
    from planner.feasibility import PlanInfeasible
    from planner.strategies.optimal import plan_optimal

    limits = Limits(gamma_rate=math.radians(9.0))
    with pytest.raises(PlanInfeasible) as exc:
        plan_optimal(planner.context, Task.turn("left", 30), Patient(), limits, search=False)
    assert exc.value.binding == ["smoothing", "gamma_rate"]

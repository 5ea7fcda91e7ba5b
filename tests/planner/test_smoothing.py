"""The chained ruckig profile (planner.smoothing): a joint riding its speed limit does not
stretch the motion (ruckig's blocked durations under the knot-jerk cap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import planner.smoothing as smoothing
from planner.constraints import JointBox
from planner.params import Limits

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

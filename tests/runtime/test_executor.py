"""The executor on the virtual bed: the closed loop (mode ``qp``) meets the accuracy of the
main job on the demo scenario and under a persistent shift of the patient, where the plan
fed forward (``open``) does not; the thesis's loop (``thesis``) is accurate but ignores the
joint limits. One execution per scenario and mode, shared by the module."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.constraints import JointBox
from planner.planfile import plan_objects
from runtime.executor import SETTLE_S
from runtime.sim.scenario import Disturbance, Scenario
from runtime.virtual_run import execute_on_virtual_bed

SHIFT = Scenario(disturbances=(Disturbance("com_shift", t_start=2.0, shift_m=0.01),))
"""A patient who moves 1 cm (world-horizontal) at t = 2 s and stays there."""


@pytest.fixture(scope="module")
def demo_qp(demo_qp_run):
    """The demo run in QP mode (tests/runtime/conftest.py: once per session)."""
    return demo_qp_run


@pytest.fixture(scope="module")
def demo_open(plan_doc):
    return execute_on_virtual_bed(plan_doc, Scenario.demo(), "open")


@pytest.fixture(scope="module")
def demo_thesis(plan_doc):
    return execute_on_virtual_bed(plan_doc, Scenario.demo(), "thesis")


@pytest.fixture(scope="module")
def shift_qp(plan_doc):
    return execute_on_virtual_bed(plan_doc, SHIFT, "qp")


@pytest.fixture(scope="module")
def shift_open(plan_doc):
    return execute_on_virtual_bed(plan_doc, SHIFT, "open")


@pytest.mark.slow
def test_demo_scenario_meets_the_spec_in_qp_mode(demo_qp):
    s = demo_qp.summary
    assert s["mode"] == "qp"
    assert s["halted"] is False and s["halt_reason"] is None
    assert s["final_error_mm"] < 5.0
    assert s["final_error_deg"] < 1.0
    assert s["max_slip_mm"] < 0.5
    assert s["limit_violations"] == 0


@pytest.mark.slow
def test_demo_run_covers_plan_and_settling(demo_qp, plan_doc):
    log, s = demo_qp.log, demo_qp.summary
    dt = 0.01
    n_expected = int(round(plan_doc["samples"]["t"][-1] / dt)) + int(round(SETTLE_S / dt))
    assert s["ticks"] == len(log) == n_expected
    t = np.array([r["t"] for r in log])
    assert t[0] == pytest.approx(dt)
    assert np.allclose(np.diff(t), dt, atol=1e-9)
    assert all(r["state"] == "tracking" for r in log)
    # the reference is held at the plan's end during the settling
    assert np.allclose(log[-1]["p_ref"], plan_doc["samples"]["p"][-1], atol=1e-12)
    # the summary's final error is the true pose's distance from the goal
    err = np.asarray(log[-1]["p_true"]) - np.asarray(plan_doc["samples"]["p"][-1])
    assert s["final_error_mm"] == pytest.approx(1e3 * math.hypot(err[0], err[1]), rel=1e-9)
    assert s["final_error_deg"] == pytest.approx(math.degrees(abs(err[2])), rel=1e-9)


@pytest.mark.slow
def test_demo_commands_within_limits(demo_qp, plan_doc):
    """What the summary counts, recomputed from the logged commands."""
    limits = plan_objects(plan_doc)[2]
    vmax, amax = JointBox(limits).vmax, JointBox(limits).amax
    q = np.array([r["q_cmd"] for r in demo_qp.log])
    assert np.all(q[:, :2] >= limits.theta_min - 1e-6)
    assert np.all(q[:, :2] <= limits.theta_max + 1e-6)
    v = np.diff(q, axis=0) / 0.01
    assert np.all(np.abs(v) <= vmax * (1 + 1e-6) + 1e-6)
    a = np.diff(v, axis=0) / 0.01
    assert np.all(np.abs(a) <= amax * (1 + 1e-6) + 1e-6)


@pytest.mark.slow
def test_failed_qps_are_logged_as_faults(demo_qp):
    """A failed tick QP is answered by the hold and shows in the tick's faults; the summary
    counts them."""
    failed = [r for r in demo_qp.log if any(f.startswith("qp ") for f in r["faults"])]
    assert demo_qp.summary["qp_failures"] == len(failed)
    for r in failed:
        assert r["qp"] not in ("solved", "-")
    assert sum(r["qp"] == "solved" for r in demo_qp.log) > 0.9 * len(demo_qp.log)


@pytest.mark.slow
def test_open_loop_is_clearly_worse_on_the_demo(demo_qp, demo_open):
    qp, op = demo_qp.summary, demo_open.summary
    assert op["mode"] == "open" and qp["halted"] is False
    # the open loop cannot take up the sheet's stretch: measured, it drifts until the
    # supervisor's pose check stops it (16 mm, 2.7 deg from the plan; 10.3 mm / 14 deg at the
    # end) against 0.17 mm / 0.01 deg with the QP; on an inextensible sheet 10.4 mm / 1.55 deg
    assert op["halted"] is False or "tracking error" in op["halt_reason"]
    assert op["final_error_mm"] > 3.0 * qp["final_error_mm"]
    assert op["final_error_deg"] > 3.0 * qp["final_error_deg"]
    assert op["final_error_mm"] > 5.0 or op["final_error_deg"] > 1.0   # misses the spec
    # open loop never corrects: the correction stays at its bumpless-start value
    c = np.array([r["correction"] for r in demo_open.log])
    assert np.all(c == c[0])
    assert all(r["qp"] == "-" for r in demo_open.log)


@pytest.mark.slow
def test_thesis_loop_is_accurate_but_breaks_the_joint_limits(demo_qp, demo_thesis):
    """The inverse-Jacobian loop corrects as well, without limits: what the QP adds."""
    th = demo_thesis.summary
    assert th["final_error_mm"] < 5.0 and th["final_error_deg"] < 1.0
    assert th["limit_violations"] > 0            # measured: 394 ticks
    assert demo_qp.summary["limit_violations"] == 0


@pytest.mark.slow
def test_persistent_shift_is_brought_back(shift_qp):
    s = shift_qp.summary
    assert s["halted"] is False
    assert s["final_error_mm"] < 5.0
    assert s["final_error_deg"] < 1.0
    assert s["limit_violations"] == 0
    # the shift happened: the loop had to correct something
    c = np.array([r["correction"] for r in shift_qp.log])
    assert np.max(np.abs(c - c[0])) > 1e-3


@pytest.mark.slow
def test_persistent_shift_open_loop_is_worse(shift_qp, shift_open):
    qp, op = shift_qp.summary, shift_open.summary
    # measured: 16 mm / 2.9 deg open loop, < 0.001 mm with the QP
    assert op["final_error_mm"] > 5.0 and op["final_error_deg"] > 1.0
    assert op["final_error_mm"] > 3.0 * qp["final_error_mm"]
    assert op["final_error_deg"] > 3.0 * qp["final_error_deg"]


def test_unknown_mode_is_a_parameter_error(plan_doc, make_run):
    from planner.errors import ParameterError

    with pytest.raises(ParameterError, match="mode"):
        make_run(mode="closed")


@pytest.mark.slow
@pytest.mark.parametrize("kw, name", [
    (dict(supervisor={"max_pose_error_m": 0.001}), "supervisor"),   # was an AttributeError
    (dict(replan_on_slip="no"), "replan_on_slip"),                 # was taken for True
    (dict(weight_check=None), "weight_check"),
    (dict(progress=3), "progress"), (dict(tick_hook=3), "tick_hook"),   # TypeErrors inside
    (dict(log_path=3), "log_path"),
])
def test_the_virtual_run_refuses_arguments_of_the_wrong_kind(plan_doc, kw, name):
    """Found by a hostile test of the API: each was a bare error from deep inside the run,
    or a wrong meaning. Each is a ParameterError naming the argument, before anything runs."""
    from planner.errors import ParameterError
    from runtime.virtual_run import execute_on_virtual_bed

    with pytest.raises(ParameterError, match=name):
        execute_on_virtual_bed(plan_doc, **kw)


def test_summary_reports_controller_and_plant_time_apart(demo_qp):
    """The controller's tick (measurement, QP, supervisor, command) and the virtual bed's
    plant time (inside ``wait_until``) are reported apart; ``tick_*`` stay the controller's."""
    s = demo_qp.summary
    assert s["controller_tick_p50_ms"] == s["tick_p50_ms"] > 0
    assert s["controller_tick_p99_ms"] == s["tick_p99_ms"] >= s["controller_tick_p50_ms"]
    assert s["plant_time_per_tick_ms"] > 0
    # the run's wall time covers both (and the start-up)
    per_tick_wall_ms = 1e3 * 0.01 / s["realtime_factor"]
    assert s["plant_time_per_tick_ms"] < per_tick_wall_ms


def test_summary_without_a_simulated_plant_has_no_plant_time(make_run):
    """A device without ``plant_time_s`` (a real bed) gets no plant figure."""
    ex, _ = make_run()
    log = [{"t": 0.01, "p_meas": [0.0, 0.0, 0.0, 1.0]}]
    s = ex._summary(log, [1e-4], 0, None, 1.0)
    assert "plant_time_per_tick_ms" not in s
    assert s["controller_tick_p99_ms"] == pytest.approx(0.1)


@pytest.fixture(scope="module")
def slow_arms_turn(planner):
    """An 80-degree left turn whose arms accelerate at 2 deg/s^2 (a twentieth of the
    default): it plans VALID, using most of that acceleration."""
    from planner.params import Limits
    from planner.tasks import Task

    res = planner.plan(Task("turn", "left", math.radians(80.0)),
                       limits=Limits(theta_acc=math.radians(2.0)))
    assert res.summary["valid"]
    return res.doc


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["nominal", "demo"])
def test_a_plan_of_slow_arms_is_tracked_to_its_end(slow_arms_turn, scenario):
    """Before the correction was braked with the acceleration the plan leaves free
    (:func:`runtime.qp.brake_factor`), its rate built up at the joint box's limit and
    could not be stopped in time: the arms' command swung at +-2 deg/s^2, the motors fell
    behind and the run stopped mid-turn ("following error on joint 1: 3.0 deg" on the
    nominal bed; "tracking error 2 mm, 6.1 deg" under the demo's push)."""
    box = JointBox(plan_objects(slow_arms_turn)[2])
    q = np.asarray(slow_arms_turn["samples"]["qddot"])
    assert np.max(np.abs(q[:, :2])) > 0.8 * box.amax[0]       # the plan leans on the limit
    sc = Scenario() if scenario == "nominal" else Scenario.demo()
    s = execute_on_virtual_bed(slow_arms_turn, sc, "qp").summary
    assert s["halted"] is False, s["halt_reason"]
    assert s["final_error_mm"] < 1.0 and s["final_error_deg"] < 0.1
    assert s["limit_violations"] == 0
    # a QP at its iteration cap is answered by the hold: a few such ticks, not a failure
    assert s["qp_failures"] <= 0.02 * s["ticks"]

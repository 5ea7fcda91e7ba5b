"""The planner's pipeline: every task plans and checks valid, infeasible requests say why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import ParameterError
from planner.params import Limits, Patient
from planner.planning import PlanInfeasible
from planner.tasks import Task

DEG = math.pi / 180


def test_turn_plan_is_valid_and_reaches_the_goal(turn_plan, limits):
    s = turn_plan.summary
    assert s["valid"] is True
    assert s["final_phi_deg"] == pytest.approx(30.0, abs=1e-6)
    assert s["min_margin_with_fos"] >= 0.0
    assert s["min_margin"] > s["min_margin_with_fos"]
    # comfort limits hold on the smoothed plan
    assert s["peak_phi_rate_deg_s"] <= math.degrees(limits.phi_rate) * (1 + 1e-3)
    assert s["peak_phi_acc_deg_s2"] <= math.degrees(limits.phi_acc) * (1 + 1e-3)
    assert s["peak_phi_jerk_deg_s3"] <= math.degrees(limits.phi_jerk) * (1 + 1e-3)
    assert s["limits"]["phi_rate_deg_s"] == pytest.approx(6.0)
    # starts and ends at rest, just clear of the mattress
    samples = turn_plan.doc["samples"]
    np.testing.assert_allclose(samples["qdot"][0], 0, atol=1e-9)
    np.testing.assert_allclose(samples["qdot"][-1], 0, atol=1e-9)
    assert turn_plan.report.min_clearance_m >= limits.clearance * (1 - 1e-3)
    assert turn_plan.report.max_slip_m == 0.0


def test_turn_duration_is_plausible(turn_plan, limits):
    """30 degrees at 6 deg/s cannot take less than 5 s; the optimum is well under 10 s."""
    assert 5.0 < turn_plan.summary["duration_s"] < 10.0


def test_samples_are_at_the_control_rate(turn_plan):
    t = turn_plan.doc["samples"]["t"]
    assert np.allclose(np.diff(t)[:-1], 0.01)
    assert t[-1] == pytest.approx(turn_plan.summary["duration_s"])


@pytest.mark.parametrize("task", [
    Task("supine", "left", 30 * DEG),
    Task("recenter", x_start=0.12),
    Task("transfer", dx=0.15),
    Task("recenter+turn", "right", 30 * DEG, x_start=0.1),
    Task("turn", "right", 30 * DEG),
], ids=["supine", "recenter", "transfer", "recenter+turn", "turn-right"])
def test_every_task_plans_and_checks_valid(planner, task):
    result = planner.plan(task)
    s = result.summary
    assert s["valid"] is True, result.report.violations
    final = np.array(s["final_p"])
    if task.kind in ("recenter", "recenter+turn"):
        assert final[0] == pytest.approx(0.0, abs=1e-6)
    if task.kind == "transfer":
        assert final[0] == pytest.approx(task.x_start + task.dx, abs=1e-6)
        assert np.max(np.abs(result.doc["samples"]["p"][:, 2])) <= 2 * DEG + 1e-6
        assert np.min(result.doc["samples"]["p"][:, 3]) >= 90 * DEG - 1e-6
        assert s["max_shift_m"] == pytest.approx(0.24, abs=1e-3)
    if task.kind == "supine":
        assert final[2] == pytest.approx(0.0, abs=1e-6)
    if task.kind in ("turn", "recenter+turn"):
        assert final[2] == pytest.approx(task.sign * task.angle, abs=1e-6)


def test_heavier_wider_patient_turns_30_degrees_valid(planner):
    """A 120 kg patient with a wider chest (a = 0.22 m, b = 0.13 m) still turns 30 degrees:
    the plan is valid with a non-negative no-slip margin under the factor of safety, and
    its tensions carry the heavier weight."""
    heavy = Patient(a=0.22, b=0.13, mass=120.0)
    result = planner.plan(Task("turn", "left", 30 * DEG), heavy)
    s = result.summary
    assert s["valid"] is True, result.report.violations
    assert result.report.violations == []
    assert s["min_margin_with_fos"] >= 0.0
    assert s["final_phi_deg"] == pytest.approx(30.0, abs=1e-6)
    # tensions scale with the weight: more than half of this patient's weight on a side
    assert s["max_tension_n"] > 120 * 9.81 / 2


@pytest.mark.slow
def test_turn_beyond_friction_reports_largest_angle():
    """On a slippery sheet a 45-degree turn is infeasible; the error names the no-slip
    limit and the largest angle, which the whole pipeline confirmed (40 intervals here to
    keep the search quick)."""
    from planner.planning import Planner

    planner = Planner(n_intervals=40)
    slippery = Patient(mu=0.1)
    with pytest.raises(PlanInfeasible) as info:
        planner.plan(Task("turn", "left", 45 * DEG), slippery)
    exc = info.value
    assert any(n.startswith("no_slip") for n in exc.binding)
    assert exc.largest_angle is not None
    assert 30 * DEG < exc.largest_angle < 45 * DEG
    assert "largest turn" in exc.one_line()
    # and the largest angle itself plans (the search confirmed it with the whole pipeline)
    result = planner.plan(Task("turn", "left", exc.largest_angle), slippery)
    assert result.summary["valid"] is True


def test_transfer_beyond_the_edge_is_infeasible(planner):
    with pytest.raises(PlanInfeasible) as info:
        planner.plan(Task("transfer", dx=0.3))
    assert "edge_right" in info.value.binding
    # shown towards the centre (found by a hostile test: the largest shift 0.2399... was
    # shown as "+0.240", and --dx 0.24 was refused naming it); the shift named plans
    assert "allows: +0.239 m" in info.value.message
    assert planner.plan(Task("transfer", dx=0.239)).summary["valid"] is True


def test_planner_reuses_its_nlp(planner, turn_plan):
    nlp = planner.nlp
    planner.plan(Task("turn", "left", 20 * DEG), Patient(a=0.2, b=0.12, mass=85))
    assert planner.nlp is nlp


def test_bad_strategy_is_refused(planner):
    with pytest.raises(ParameterError):
        planner.plan(Task(), strategy="fastest")


@pytest.mark.parametrize("rate_hz", [0, -100.0, float("nan"), "100", True, 10.0, 1e6])
def test_a_sampling_rate_the_bed_cannot_execute_is_refused_before_planning(planner, rate_hz):
    """Found by a hostile test of the API: 0 crashed the interpreter (a segmentation fault),
    a negative or NaN rate or a string was a bare error from the smoothing, 10 Hz a plan
    summed up VALID that its document's check and the executor refused (its samples 0.1 s
    apart), 1e6 Hz ran for minutes. Each is a ParameterError naming the rate."""
    with pytest.raises(ParameterError, match="rate_hz"):
        planner.plan(Task("turn", "left", math.radians(30.0)), rate_hz=rate_hz)


def test_an_implausible_bed_is_refused_as_its_file_would_be():
    """Found by a hostile test of the API: arms of 60 m (centimetres typed as metres)
    planned a VALID turn; a bed file with them is refused, and so is the Bed now."""
    from planner.params import Bed
    from planner.planning import Planner

    with pytest.raises(ParameterError, match="bed.arm1.*centimetres given as metres"):
        Planner(bed=Bed(arm1=60.0, arm2=60.0))
    with pytest.raises(ParameterError, match="must be a Bed"):
        Planner(bed={"arm1": 0.6})      # type: ignore[arg-type]


def test_bad_tasks_are_refused():
    with pytest.raises(ParameterError, match="task.kind"):
        Task("somersault")
    with pytest.raises(ParameterError, match="task.angle"):
        Task("turn", angle=100 * DEG)
    with pytest.raises(ParameterError, match="task.side"):
        Task("turn", side="up")
    with pytest.raises(ParameterError, match="task.dx"):
        Task("transfer", dx=0.0)
    with pytest.raises(ParameterError, match="task.angle"):
        Task("turn", angle=float("nan"))
    # found by a hostile test of the API: True planned a 57.3-degree turn, a tuple as the
    # start was an AttributeError from deep inside, np.int64(30) degrees "not a number"
    with pytest.raises(ParameterError, match="task.angle"):
        Task("turn", angle=True)
    with pytest.raises(ParameterError, match="task.start"):
        Task("turn", start=(0.0, 0.125, 0.0, 1.745))     # type: ignore[arg-type]
    assert Task.turn(angle_deg=np.int64(30)).angle == pytest.approx(math.radians(30.0))
    assert type(Task("turn", angle=np.float64(0.5)).angle) is float


def test_tightened_limits_slow_the_plan(planner, turn_plan):
    slow = Limits().replace(phi_rate=3 * DEG)
    result = planner.plan(Task("turn", "left", 30 * DEG), limits=slow)
    assert result.summary["valid"] is True
    assert result.summary["peak_phi_rate_deg_s"] <= 3.0 * (1 + 1e-3)
    assert result.summary["duration_s"] > turn_plan.summary["duration_s"] + 3.0

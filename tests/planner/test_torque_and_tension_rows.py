"""Hazard H18 (docs/safety.md): sheet tension and motor torques stay within their limits.

The NLP imposes the rows ``tension_i`` (each tension at least 2 % of the weight),
``arm_torque_i+/-`` and ``roller_torque_i`` (the motor torques from the tensions,
:func:`planner.constraints.stage_constraints`) at every knot, and the checker evaluates them
again at every replayed sample. Here: a heavy patient's plan keeps every one of them at
every sample, with the rollers loaded well into their range (so the rows are really
tested), and a roller torque limit below what the patient's weight needs at rest is refused
as infeasible, naming the roller torque, by the API and by ``cradle plan`` (exit 3)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from planner.checker import ROW_TOLERANCE
from planner.constraints import MIN_TENSION_FRACTION, limits_vector
from planner.feasibility import PlanInfeasible
from planner.params import Limits, Patient
from planner.tasks import Task
from runtime.cli import main

LARGE = Patient(a=0.22, b=0.13, mass=110.0)
G = 9.81


@pytest.fixture(scope="module")
def large_turn(planner):
    return planner.plan(Task.turn("left", 30.0), LARGE, Limits())


def _rows_at_replay(planner, plan, patient: Patient, limits: Limits):
    """The stage rows, torques [N m] and tensions [N] at every replayed sample of ``plan``."""
    rep = plan.report
    p = rep.p_replayed
    n = len(p)
    pv = patient.vector()
    model = planner.context.model
    beta = np.asarray(model.solve_beta1(p[:, 2], p[:, 3], pv), float).ravel()
    sheet = np.asarray(plan.doc["sheet"], float)
    lim = limits_vector(limits)
    out = planner.context.stage.fn.map(n)(
        p.T, np.zeros((4, n)), np.zeros((4, n)), beta, np.tile(pv[:, None], (1, n)),
        np.full(n, patient.mu / limits.factor_of_safety), np.tile(sheet[:, None], (1, n)),
        np.tile(lim[:, None], (1, n)))
    rows = np.asarray(out[0]).T
    return rows, np.asarray(out[3]).T, np.asarray(out[4]).T


def test_a_heavy_patients_turn_keeps_tension_and_torques_within_limits(planner, large_turn):
    plan = large_turn
    assert plan.valid, plan.summary
    limits = Limits()
    rows, tau, tension = _rows_at_replay(planner, plan, LARGE, limits)
    names = planner.context.stage.names
    checked = [j for j, n in enumerate(names) if n.startswith(("tension_", "arm_torque_",
                                                                 "roller_torque_"))]
    assert len(checked) == 8
    assert np.max(rows[:, checked]) <= ROW_TOLERANCE
    # the rows are the physics: tau of the rollers is within the limit, the tensions above
    # 2 % of the weight, and the rollers carry a good part of their range (not a vacuous test)
    assert np.max(np.abs(tau[:, 2:])) <= limits.roller_torque * (1 + ROW_TOLERANCE)
    assert np.max(np.abs(tau[:, 2:])) > 0.5 * limits.roller_torque
    assert np.max(np.abs(tau[:, :2])) <= limits.arm_torque * (1 + ROW_TOLERANCE)
    assert np.min(tension) >= MIN_TENSION_FRACTION * LARGE.mass * G * (1 - ROW_TOLERANCE)
    # the check's own report agrees: no torque or tension violation, the tension it reports
    assert not [v for v in plan.report.violations if "torque" in v["limit"]
                or v["limit"].startswith("tension")]
    assert plan.report.max_tension_n == pytest.approx(float(np.max(tension)), rel=1e-6)


def test_a_roller_torque_limit_below_the_patients_needs_is_infeasible(planner, large_turn):
    _, tau, _ = _rows_at_replay(planner, large_turn, LARGE, Limits())
    need = float(np.max(np.abs(tau[:, 2:])))
    weak = dataclasses.replace(Limits(), roller_torque=0.7 * need)
    with pytest.raises(PlanInfeasible) as exc:
        planner.plan(Task.turn("left", 30.0), LARGE, weak)
    assert any(b.startswith("roller_torque") for b in exc.value.binding), exc.value.binding
    assert exc.value.exit_code == 3


def test_cradle_plan_refuses_motors_too_weak_for_the_patient(tmp_path, capsys):
    patient = tmp_path / "large.toml"
    patient.write_text("a = 0.22\nb = 0.13\nmass = 110.0\nmu = 0.2\n")
    limits = tmp_path / "weak.toml"
    limits.write_text("roller_torque = 15.0\n")
    out = tmp_path / "turn.json"
    code = main(["plan", "turn", "--angle-deg", "30", "--patient", str(patient),
                 "--limits", str(limits), "-o", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 3
    err = json.loads(captured.err.strip().splitlines()[-1])
    assert err["exit_code"] == 3 and "roller_torque" in err["error"]
    assert not out.exists()

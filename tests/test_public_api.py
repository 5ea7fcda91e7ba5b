"""The public API: the five lines of a notebook work as written, and the typed results
own their files."""

from __future__ import annotations

import math

import numpy as np
import pytest

import planner
import runtime
from planner.errors import DataError, ParameterError


@pytest.mark.slow
def test_five_lines(tmp_path):
    """The notebook's five lines, exactly (a fresh planner: the NLP is built here)."""
    from planner import Patient, Planner, Task
    from runtime import Scenario, execute_on_virtual_bed
    plan = Planner().plan(Task.turn("left", angle_deg=30), Patient())
    run = execute_on_virtual_bed(plan, Scenario.demo())
    print(plan.summary["duration_s"], run.summary["final_error_mm"])

    assert isinstance(plan, planner.Plan) and plan.valid
    assert plan.summary["duration_s"] == pytest.approx(plan.duration_s) and plan.duration_s > 5
    assert run.summary["final_error_mm"] < 1.0
    assert run.summary["limit_violations"] == 0 and not run.summary["halted"]
    saved = run.save(tmp_path / "run.json")
    again = runtime.ExecutionResult.load(saved)
    assert again.summary["ticks"] == run.summary["ticks"] and len(again.log) == len(run.log)


def test_plan_owns_its_file(tmp_path, turn_plan):
    plan = turn_plan
    path = plan.save(tmp_path / "p.json")
    loaded = planner.Plan.load(path)
    assert loaded.valid and loaded.task == planner.Task.turn("left", angle_deg=30)
    assert loaded.patient == planner.Patient() and loaded.limits == planner.Limits()
    assert np.allclose(loaded.samples["q"], np.asarray(plan.samples["q"]))
    report = loaded.check()
    assert report.valid and report.min_margin_with_fos >= 0


def test_task_constructors_take_degrees():
    assert planner.Task.turn("right", angle_deg=45).angle == pytest.approx(math.radians(45))
    assert planner.Task.supine("left", 30).kind == "supine"
    assert planner.Task.transfer(0.1).dx == 0.1
    assert planner.Task.recenter_turn("left", 20, 0.1).kind == "recenter+turn"
    with pytest.raises(ParameterError, match="angle_deg"):
        planner.Task.turn("left", angle_deg="30")
    with pytest.raises(ParameterError, match="angle"):
        planner.Task.turn("left", angle_deg=95)


def test_unknown_names_are_attribute_errors():
    with pytest.raises(AttributeError):
        planner.NoSuchThing  # noqa: B018
    with pytest.raises(AttributeError):
        runtime.NoSuchThing  # noqa: B018


def test_a_run_file_that_is_not_a_run_is_refused(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text('{"kind": "something else"}')
    with pytest.raises(DataError, match="not a saved cradle run"):
        runtime.ExecutionResult.load(bad)

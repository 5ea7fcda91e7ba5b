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


def test_wrong_types_and_implausible_values_are_the_projects_errors(planner, turn_plan):
    """Found by a hostile test of the API: a dict for the patient, the arguments swapped, a
    file name for the plan or a dict for the scenario were AttributeErrors or TypeErrors from
    deep inside; a friction of 20 (a percentage) planned a VALID turn that cradle execute
    refused; a turn of ``math.radians(30)`` degrees planned 0.52 degrees."""
    from planner import Patient, Planner, Task
    from runtime import Scenario, execute_on_virtual_bed

    task = Task.turn("left", angle_deg=30)
    for args, words in [((task, {"a": 0.18}), "patient"), (("turn", Patient()), "task"),
                        ((task, Patient(), {"theta_rate": 0.1}), "limits")]:
        with pytest.raises(ParameterError, match=words):
            planner.plan(*args)
    with pytest.raises(ParameterError, match="a percentage given as a fraction"):
        planner.plan(task, Patient(mu=20.0))
    with pytest.raises(ParameterError, match="radians given as degrees"):
        Task.turn("left", angle_deg=math.radians(30))
    for kwargs in ({"bed": "sim"}, {"n_intervals": 30.0}, {"n_intervals": 1}):
        with pytest.raises(ParameterError):
            Planner(**kwargs)
    for plan, scenario, patient in [("turn.json", None, None), (None, None, None),
                                    ({"samples": {}}, None, None),
                                    (turn_plan, {"mu_factor": 0.9}, None),
                                    (turn_plan, Scenario, None),
                                    (turn_plan, None, {"a": 0.18})]:
        with pytest.raises(ParameterError):
            execute_on_virtual_bed(plan, scenario, patient=patient)


def test_a_scenario_event_after_the_run_is_said(turn_plan, caplog):
    """Found by a hostile test: a push timed in milliseconds (t_start = 2000) never came and
    the run "completed, slip 0" without a word; a pulse of no duration is refused."""
    from runtime import Scenario, execute_on_virtual_bed
    from runtime.sim.scenario import Disturbance

    with pytest.raises(ParameterError, match="lasts more than 0 s"):
        Disturbance("moment_pulse", t_start=1.0, duration=0.0, moment_nm=8.0)
    late = Scenario(disturbances=(Disturbance("moment_pulse", t_start=2000.0, duration=500.0,
                                              moment_nm=8.0),), tracker_freeze_at_s=900.0)
    assert late.events_after(10.0) == ["a moment_pulse at t = 2000 s",
                                       "the tracker's freeze at t = 900 s"]
    assert Scenario.demo().events_after(10.0) == []
    with caplog.at_level("WARNING", logger="runtime.virtual_run"):
        run = execute_on_virtual_bed(turn_plan, late)
    assert not run.summary["halted"]
    assert "a moment_pulse at t = 2000 s, the tracker's freeze at t = 900 s begin after the " \
           "run's end" in caplog.text and "milliseconds" in caplog.text

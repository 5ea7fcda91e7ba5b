"""Where the patient's weight lies, measured from the sheet's tensions at rest, and the plan
refused before anything moves when it keeps too little of its factor of safety with it."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
from cradle_in_process import run_cradle

from planner.params import MIN_EXECUTION_FOS, Limits, Patient
from planner.tasks import Task
from runtime.sim.scenario import Scenario
from runtime.virtual_run import execute_on_virtual_bed
from runtime.weight_check import (
    WeightOffThePlan,
    lateral_weight_offset,
    plan_factor_of_safety,
)


def test_the_offset_is_where_the_models_ratio_meets_the_measured_one():
    """The secant method on the model's ln(T1/T2) as a function of the offset: exact on a
    line, close on a curve; nothing where the measurement or the model is not finite or the
    model does not depend on the offset."""
    assert lateral_weight_offset(lambda dx: -5.7 * dx, -0.114) == pytest.approx(0.02, abs=1e-12)
    curve = lambda dx: -5.7 * dx + 20.0 * dx ** 2   # noqa: E731
    dx = lateral_weight_offset(curve, curve(0.015))
    assert dx == pytest.approx(0.015, abs=1e-9)
    assert lateral_weight_offset(lambda dx: -5.7 * dx, math.nan) is None
    assert lateral_weight_offset(lambda dx: math.nan, -0.1) is None
    assert lateral_weight_offset(lambda dx: 0.3, -0.1) is None


def test_the_plan_keeps_its_factor_of_safety_for_the_patient_it_was_made_for(model, plan_doc):
    """Evaluated with the entered patient, the default turn's samples need mu / FoS at most
    (its no-slip rows): the factor of safety is the plan's, 1.5, to within the smoothing."""
    patient = Patient(**{k: v for k, v in plan_doc["patient"].items()
                         if k in ("a", "b", "mass", "mu")},
                      com_offset=tuple(plan_doc["patient"]["com_offset"]))
    fos = plan_factor_of_safety(model, plan_doc["samples"]["p"], patient)
    assert fos == pytest.approx(plan_doc["limits"]["factor_of_safety"], abs=0.03)
    heavier_right = dataclasses.replace(patient, com_offset=(0.02, 0.0))
    assert plan_factor_of_safety(model, plan_doc["samples"]["p"], heavier_right) < 1.0


@pytest.mark.slow
def test_a_centred_patient_is_measured_centred_and_keeps_the_plans_factor(plan_doc):
    """The demo's patient (10 % larger, the friction 0.9 of the planned, tracker noise and
    latency, a push later in the turn): the weight measured within 1 mm of the centre, the
    factor of safety the plan's, and the run as before."""
    msgs: list[str] = []
    run = execute_on_virtual_bed(plan_doc, Scenario.demo(), progress=msgs.append)
    s = run.summary
    assert abs(s["weight_offset_cm"]) < 0.1
    assert s["weight_fos"] == pytest.approx(1.5, abs=0.05)
    assert s["outcome"] == "completed" and s["max_slip_mm"] == 0.0
    assert any("the patient's weight lies" in m and "factor of safety of 1.5" in m for m in msgs)


@pytest.mark.slow
@pytest.mark.parametrize("size", [0.9, 1.0, 1.1])
def test_a_weight_off_towards_the_turn_is_refused_before_anything_moves(plan_doc, tmp_path,
                                                                         size):
    """The centre of mass 2 cm towards the bed's right under a left turn (with the plan's
    FoS 1.5 such patients slid 37-58 mm on the virtual bed): refused before the first tick
    (no log written), the offset measured within 15 % (the size entered, not the true one,
    sets the scale), the factor of safety it leaves named, and what to enter."""
    sc = dataclasses.replace(Scenario.demo(), disturbances=(), mu_factor=1.0, a_factor=size,
                             b_factor=size, com_offset=(0.02, 0.0))
    log = tmp_path / "run.jsonl"
    with pytest.raises(WeightOffThePlan) as info:
        execute_on_virtual_bed(plan_doc, sc, log_path=log)
    exc = info.value
    assert exc.offset_m == pytest.approx(0.02, rel=0.15)
    assert exc.fos < MIN_EXECUTION_FOS and exc.exit_code == 4
    assert not log.exists()
    text = exc.one_line()
    assert "towards the bed's right" in text and f"factor of safety of {exc.fos:.2f}" in text
    assert f"com_offset_cm = [{100 * exc.offset_m:.1f}, 0.0]" in text


@pytest.mark.slow
def test_a_weight_off_away_from_the_turn_is_measured_and_run(plan_doc):
    """The same offset towards the other side helps a left turn: measured (-2 cm, within
    15 %: the demo's patient is 10 % larger than entered), the factor of safety above the
    plan's, run to its end without slip."""
    sc = dataclasses.replace(Scenario.demo(), disturbances=(), mu_factor=1.0,
                             com_offset=(-0.02, 0.0))
    s = execute_on_virtual_bed(plan_doc, sc).summary
    assert s["weight_offset_cm"] == pytest.approx(-2.0, rel=0.15)
    assert s["weight_fos"] > 1.5 and s["outcome"] == "completed" and s["max_slip_mm"] == 0.0


@pytest.mark.slow
def test_a_plan_made_with_the_measured_offset_runs_without_slip(planner):
    """The remedy the refusal names: the patient's centre of mass entered (2 cm), a plan
    made for it, executed on that patient (its y' offset, which the tensions at rest do not
    see, 1.1 cm off as well): the weight where the plan puts it, the turn completed, no
    slip (with the plan for a centred patient this one slid 43.7 mm, re-planned or not)."""
    patient = Patient(com_offset=(0.02, 0.0))
    plan = planner.plan(Task("turn", "left", math.radians(30.0)), patient, Limits())
    assert plan.summary["valid"]
    sc = dataclasses.replace(Scenario.demo(), disturbances=(), mu_factor=1.0,
                             com_offset=(0.02, -0.011))
    s = execute_on_virtual_bed(plan.doc, sc).summary
    assert abs(s["weight_offset_cm"]) < 0.5 and s["weight_fos"] > MIN_EXECUTION_FOS
    assert s["outcome"] == "completed" and s["max_slip_mm"] == 0.0


@pytest.mark.slow
def test_cradle_execute_refuses_it_with_exit_4_and_one_line(turn_plan_file, tmp_path):
    """``cradle execute`` on a virtual patient with the weight 2 cm off: exit 4, one line
    (JSON with --json, carrying the offset, the factor of safety and what to enter)."""
    sc = tmp_path / "offset.toml"
    sc.write_text("[patient]\ncom_offset = [0.02, 0.0]\n")
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc), "--json"])
    assert code == 4 and out == "" and err.count("\n") == 1, err
    d = json.loads(err)
    assert d["exit_code"] == 4 and "weight lies" in d["error"] and "com_offset_cm" in d["error"]
    assert d["weight_offset_cm"] == pytest.approx(2.0, rel=0.15)
    assert d["predicted_fos"] < MIN_EXECUTION_FOS
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc)])
    last = err.strip("\n").split("\n")[-1]     # (after the progress lines)
    assert code == 4 and out == "" and "Traceback" not in err
    assert last.startswith("cradle execute: error: plan refused before anything moved: the "
                           "patient's weight lies")


@pytest.mark.slow
def test_from_a_turned_start_nothing_is_measured_and_the_plan_runs(planner):
    """A return to supine from a 60-degree turn, the weight 1 cm off in x' and y' (with the
    offset read as x' alone this patient, whose true factor of safety was 2.1, was refused):
    not measured (the summary says null), the run as without the check."""
    plan = planner.plan(Task.supine("right", 60.0), Patient(), Limits())
    sc = dataclasses.replace(Scenario.demo(), disturbances=(), mu_factor=1.0, a_factor=0.9,
                             b_factor=0.9, com_offset=(0.01, -0.01))
    msgs: list[str] = []
    s = execute_on_virtual_bed(plan.doc, sc, progress=msgs.append).summary
    assert s["weight_offset_cm"] is None and s["weight_fos"] is None
    assert any("was not measured: the start is turned 60 deg" in m for m in msgs)
    assert s["outcome"] == "completed" and s["max_slip_mm"] == 0.0


def test_an_offset_no_body_has_is_named_a_measurement_to_check():
    """Measured 8 cm off: the refusal does not ask for that centre of mass to be entered but
    for the tracker's mount and the encoders to be checked; 2 cm: what to enter."""
    far = WeightOffThePlan(0.08, 0.4, (8.0, 0.0))
    assert "not a body's" in far.hint and "com_offset_cm" not in far.hint
    near = WeightOffThePlan(-0.02, 0.9, (-2.0, 0.0))
    assert "towards the bed's left" in near.message
    assert "com_offset_cm = [-2.0, 0.0]" in near.hint


# ------------------------------------------------------------------ how much the patient weighs

def test_the_mass_is_the_entered_times_the_measured_over_the_geometrys_tensions(plan_doc):
    """Roller torques made by hand from the geometry's own tensions at the plan's start,
    ``tau_i = r_i k T_i``: the measured mass is ``k`` times the entered (the drives'
    friction at rest, of unknown sign, is not removed); refused beyond 1.5 times either
    way, exit 4, naming both masses; nothing measured without torques or with a slack side."""
    import numpy as np

    from planner.planfile import plan_objects
    from runtime.weight_check import (
        MASS_RATIO_LIMIT,
        MassOffThePlan,
        check_mass,
        measured_mass,
    )

    patient, bed, _ = plan_objects(plan_doc)
    p0 = np.asarray(plan_doc["samples"]["p"][0], float)
    q0 = np.asarray(plan_doc["samples"]["q"][0], float)
    from runtime.slip_observer import cached_observation

    T = np.asarray(cached_observation(bed)(p0[:3], q0, patient.vector())[4], float).ravel()
    assert np.all(T > 100.0)       # both sides carry the body
    r = np.array([bed.roller1, bed.roller2])
    for k in (0.7, 1.0, 1.45):
        assert measured_mass(bed, p0, q0, patient, r * k * T) == pytest.approx(k * patient.mass,
                                                                                rel=1e-9)
        assert check_mass(bed, p0, q0, patient, r * k * T) == pytest.approx(k * patient.mass)
    for k in (1.6, 0.6):
        with pytest.raises(MassOffThePlan) as info:
            check_mass(bed, p0, q0, patient, r * k * T)
        e = info.value
        assert e.exit_code == 4 and e.measured_kg == pytest.approx(k * patient.mass)
        assert f"about {k * patient.mass:.0f} kg" in e.message and "75 kg" in e.message
        assert "pounds" in e.hint and e.details()["entered_kg"] == patient.mass
    assert MASS_RATIO_LIMIT == 1.5
    assert check_mass(bed, p0, q0, patient, None) is None
    assert check_mass(bed, p0, q0, patient, r * np.array([T[0], 0.0])) is None   # slack side


@pytest.mark.parametrize("mass_factor", [0.8, 1.3])
def test_a_patient_within_a_third_of_the_entered_weight_is_weighed_and_run(plan_doc,
                                                                          mass_factor):
    """The virtual bed's roller torques (gain error +-10 %, noise, drive friction): a
    patient 20 % lighter or 30 % heavier than entered is weighed within 12 % of the truth,
    three seeds each, and runs."""
    for seed in range(3):
        sc = dataclasses.replace(Scenario.demo(), mass_factor=mass_factor, seed=seed,
                                 disturbances=())
        s = execute_on_virtual_bed(plan_doc, sc).summary
        truth = 75.0 * mass_factor
        assert s["mass_measured_kg"] == pytest.approx(truth, rel=0.12), seed
        assert s["outcome"] == "completed", (seed, s["halt_reason"])


def test_another_patients_profile_is_refused_before_anything_moves(turn_plan_file, tmp_path):
    """``cradle execute`` on a virtual patient twice the entered weight (a 75 kg profile
    left configured for a 150 kg patient): exit 4, one line naming the weight measured."""
    sc = tmp_path / "heavy.toml"
    sc.write_text("[patient]\nmass_factor = 2.0\n")
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc), "--json"])
    assert code == 4 and out == "" and err.count("\n") == 1, err
    d = json.loads(err)
    assert d["measured_kg"] == pytest.approx(150.0, rel=0.12) and d["entered_kg"] == 75.0
    assert "weigh the patient at about" in d["error"]

"""Plans from where the patient is: cradle plan --from-plan (chaining exactly) and
--from-log (after a controlled stop)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from planner import planfile
from planner.planning import Planner
from planner.tasks import StartState, Task, task_spec
from runtime.cli import main
from runtime.recorder import read_log
from runtime.virtual_run import execute_on_virtual_bed

KNOTS = "40"


@pytest.fixture(scope="module")
def turn_plan(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("chain")
    out = tmp / "turn.json"
    assert main(["plan", "turn", "--angle-deg", "30", "--knots", KNOTS, "-o", str(out),
                 "--json"]) == 0
    return tmp, out


def test_supine_from_plan_starts_exactly_at_the_turns_end(turn_plan, capsys):
    tmp, turn = turn_plan
    back = tmp / "back.json"
    assert main(["plan", "supine", "--from-plan", str(turn), "--knots", KNOTS, "-o", str(back),
                 "--json"]) == 0
    a, b = planfile.load(turn), planfile.load(back)
    assert np.max(np.abs(b["samples"]["p"][0] - a["samples"]["p"][-1])) < 1e-9
    assert np.max(np.abs(b["samples"]["q"][0] - a["samples"]["q"][-1])) < 1e-9  # windings too
    assert np.max(np.abs(b["knots"]["p"][0] - a["samples"]["p"][-1])) < 1e-9
    # not the old safe-alpha start (56.5 deg): the turn's end alpha
    assert math.degrees(b["samples"]["p"][0][3]) == pytest.approx(
        math.degrees(a["samples"]["p"][-1][3]), abs=1e-9)
    assert b["summary"]["valid"] and b["task"]["start"]["source"].startswith("end of")
    assert abs(b["samples"]["p"][-1][2]) < 1e-6          # back to level
    assert main(["check", str(back)]) == 0                 # the replay agrees
    capsys.readouterr()


def test_the_largest_turn_from_a_plans_end_is_searched_from_there(tmp_path, capsys):
    """Found by a hostile test: a turn --from-plan a transfer's end (the patient 0.239 m off
    centre) was refused naming a largest turn 0.99 times the request, which was refused in
    turn, and so on (the search's candidates dropped the start: it was rest-checked and
    confirmed from supine at the bed's centre). Now it names the largest turn from where
    the patient is, which plans VALID from there (and agrees with --from-x)."""
    import json

    moved = tmp_path / "moved.json"
    assert main(["plan", "transfer", "--dx", "0.239", "-o", str(moved), "--json"]) == 0
    capsys.readouterr()
    code = main(["plan", "turn", "--from-plan", str(moved), "--side", "right", "--angle-deg",
                 "80", "-o", str(tmp_path / "far.json"), "--json"])
    err = json.loads(capsys.readouterr().err.strip().splitlines()[-1])
    assert code == 3 and err["exit_code"] == 3
    largest = err["largest_angle_deg"]
    assert 50.0 < largest < 70.0, err["error"]       # 58.4 measured; before: 79.4
    code = main(["plan", "turn", "--from-plan", str(moved), "--side", "right", "--angle-deg",
                 str(largest), "-o", str(tmp_path / "largest.json"), "--json"])
    assert code == 0
    doc = planfile.load(tmp_path / "largest.json")
    assert doc["summary"]["valid"] and abs(doc["samples"]["p"][0][0] - 0.239) < 1e-3
    capsys.readouterr()


def test_old_task_documents_still_read():
    d = Task.turn("left", 30).to_dict()
    assert "start" not in d and Task.from_dict(d) == Task.turn("left", 30)
    s = Task("supine", start=StartState((0.0, 0.14, 0.5, 1.0), (1.9, 1.9), "x"))
    assert Task.from_dict(s.to_dict()) == s


def test_start_override_in_the_spec(patient, bed, limits):
    start = StartState((0.01, 0.15, 0.3, 1.2), (1.9, 1.95))
    spec = task_spec(Task("supine", "left", 0.3, start=start), patient, bed, limits)
    assert spec.p_start.tolist() == list(start.p) and spec.sheet.tolist() == [1.9, 1.95]
    assert spec.p_goal[0] == 0.01 and spec.p_goal[2] == 0.0
    plain = task_spec(Task("supine", "left", 0.3), patient, bed, limits)
    assert plain.sheet is None


def test_from_plan_refuses_a_level_start_for_supine(tmp_path, capsys):
    rec = tmp_path / "rec.json"
    assert main(["plan", "recenter", "--from-x", "0.05", "--knots", KNOTS, "-o", str(rec),
                 "--json"]) == 0
    capsys.readouterr()
    assert main(["plan", "supine", "--from-plan", str(rec), "-o", str(tmp_path / "s.json")]) == 2
    assert "already lies level" in capsys.readouterr().err


def test_from_plan_refuses_a_plan_that_failed_its_check(turn_plan, tmp_path, capsys):
    """A plan whose check failed (INVALID, saved for inspection) ends where the bed does not
    go as planned: chaining from it is refused, exit 2, naming it and what to do; nothing
    written. The same plan VALID chains (the first test)."""
    _, turn = turn_plan
    doc = planfile.load(turn)
    doc["summary"]["valid"] = False
    doc["check"]["valid"] = False
    bad = planfile.save(doc, tmp_path / "invalid.json")
    capsys.readouterr()
    out = tmp_path / "s.json"
    assert main(["plan", "supine", "--from-plan", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "invalid.json" in err and "is INVALID" in err and "--from-bed" in err
    assert not out.exists()


def test_from_plan_refuses_a_turned_start_for_a_recenter(turn_plan, tmp_path, capsys):
    """A recenter from a turn's end was refused as "the start pose is infeasible; binding
    limits: alpha_min", of a start that is the end of a VALID plan (a hostile test). It names
    the reason and what to plan first: exit 2, nothing written."""
    _, turn = turn_plan
    capsys.readouterr()
    out = tmp_path / "r.json"
    assert main(["plan", "recenter", "--from-plan", str(turn), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "lies turned (phi = 30.0 deg)" in err and "plan supine --from-plan first" in err
    assert not out.exists()


def test_from_plan_refuses_an_angle_for_supine(turn_plan, tmp_path, capsys):
    """A supine from a plan returns from where that plan ends: an --angle-deg given as well
    was silently ignored (found by a hostile test); it is refused."""
    _, turn = turn_plan
    capsys.readouterr()
    out = tmp_path / "s.json"
    assert main(["plan", "supine", "--from-plan", str(turn), "--angle-deg", "45",
                 "-o", str(out)]) == 2
    assert "--angle-deg" in capsys.readouterr().err and not out.exists()


def test_from_plan_refuses_a_side_for_supine(turn_plan, tmp_path, capsys):
    """... and so is a --side (found by a hostile test: the side of the tilt the plan ends
    at is the one a supine returns from, whatever was given)."""
    _, turn = turn_plan
    capsys.readouterr()
    out = tmp_path / "s.json"
    assert main(["plan", "supine", "--from-plan", str(turn), "--side", "right",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--side" in err and "leave it out" in err and not out.exists()


def test_supine_from_the_log_of_a_stopped_turn(turn_plan, capsys):
    tmp, turn = turn_plan
    log = tmp / "stopped.jsonl"

    def stop(ex, t):
        if t > 3.0:
            ex.supervisor.request_stop("test: operator stop")

    run = execute_on_virtual_bed(planfile.load(turn), log_path=log, tick_hook=stop)
    assert run.summary["halted"]
    last = read_log(log)[-1]
    phi_stop = last["p_meas"][2]
    assert 0.05 < phi_stop < math.radians(29)            # stopped part-way up
    back = tmp / "recover.json"
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "-o", str(back),
                 "--json"]) == 0
    b = planfile.load(back)
    assert np.max(np.abs(b["samples"]["q"][0] - np.asarray(last["q_meas"]))) < 1e-9
    assert np.max(np.abs(b["samples"]["p"][0][:3] - np.asarray(last["p_meas"][:3]))) < 1e-3
    assert b["summary"]["valid"]
    res = execute_on_virtual_bed(b)                       # and the recovery runs
    assert not res.summary["halted"]
    capsys.readouterr()


def test_a_log_cut_mid_motion_is_refused(turn_plan, capsys):
    """Found by a hostile test: the first second of a turn's log (the host crashed, the file
    cut) planned a VALID supine from its last reading, the rollers turning at 44 deg/s
    there; where the bed then stopped is not in the log. Refused, naming the joint and its
    speed, judged on what the bed was told: the plan's reference while tracking, the
    command in a stop (cut 50 ms into an operator's stop). The whole log of a run on the
    demo scenario still plans: at its end the tick QP's corrections against the tracker's
    noise move the rollers by a few deg/s (measured on the joints, it was refused)."""
    from runtime.sim.scenario import Scenario

    tmp, turn = turn_plan
    log = tmp / "whole.jsonl"
    execute_on_virtual_bed(planfile.load(turn), Scenario.demo(), log_path=log)
    lines = log.read_text().splitlines(keepends=True)
    cut = tmp / "cut.jsonl"
    cut.write_text("".join(lines[:100]))

    def stop(ex, t):
        if t > 3.0 and ex.supervisor.stop_requested is None:
            ex.supervisor.request_stop("test: operator stop")

    stopped = tmp / "stopped_whole.jsonl"
    execute_on_virtual_bed(planfile.load(turn), log_path=stopped, tick_hook=stop)
    records = stopped.read_text().splitlines(keepends=True)
    first_stop = next(i for i, line in enumerate(records) if json.loads(line)["state"] == "stopping")
    mid_stop = tmp / "mid_stop.jsonl"
    mid_stop.write_text("".join(records[:first_stop + 5]))
    capsys.readouterr()
    for path, told in ((cut, "the plan's reference"), (mid_stop, "the command")):
        assert main(["plan", "supine", "--from-log", str(path), "-o", str(tmp / "c.json")]) == 2
        err = capsys.readouterr().err
        assert "the run ends with the bed moving" in err and told in err, err
        assert err.count("\n") == 1 and not (tmp / "c.json").exists()
    for path in (log, stopped):
        assert main(["plan", "supine", "--from-log", str(path), "--knots", KNOTS,
                     "-o", str(tmp / "w.json")]) == 0, capsys.readouterr().err
    capsys.readouterr()


def test_planner_api_chains(turn_plan, patient, limits):
    from planner.tasks import start_of_plan_end

    doc = planfile.load(turn_plan[1])
    planner = Planner(n_intervals=int(KNOTS))
    start = start_of_plan_end(doc, planner.model)
    res = planner.plan(Task("supine", "left", abs(start.p[2]), start=start), patient, limits,
                       strategy="thesis")
    assert np.max(np.abs(res.doc["samples"]["q"][0] - doc["samples"]["q"][-1])) < 1e-9


def test_from_log_refuses_a_run_that_ended_without_fresh_joints(turn_plan, capsys):
    """After a controller fault the serial bed repeats its last good encoder reading
    (runtime.serial_bed.SerialBed.read_encoders); the log then showed those joints as the
    run's end, and plan --from-log planned from them although the bed had moved on (found by
    a hostile test: 10 degrees on a roller). The same repetition on the virtual bed, from
    t = 3 s: the log marks the joints not fresh, and --from-log refuses the run."""
    tmp, turn = turn_plan
    log = tmp / "encoders_frozen.jsonl"

    def freeze(ex, t):
        if t > 3.0 and not hasattr(ex, "_frozen"):
            last = ex.device.read_encoders()
            ex._frozen = True
            ex.device.read_encoders = lambda: last      # what a faulted controller leaves

    run = execute_on_virtual_bed(planfile.load(turn), log_path=log, tick_hook=freeze)
    assert run.summary["halted"] and "encoders stale" in run.summary["halt_reason"]
    recs = read_log(log)
    assert all(r["q_meas_fresh"] for r in recs if r["t"] < 3.0)
    assert recs[-1]["q_meas_fresh"] is False and recs[-1]["p_meas_fresh"] is True
    capsys.readouterr()
    out = tmp / "from_frozen.json"
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "-o", str(out)]) == 2
    assert "without measured joints" in capsys.readouterr().err and not out.exists()


@pytest.fixture(scope="module")
def stopped_low_friction_run(tmp_path_factory):
    """A turn of the low-friction example patient (id W3-B2-0417, mu 0.15), stopped at 3 s,
    logged."""
    from pathlib import Path

    tmp = tmp_path_factory.mktemp("from_log_patient")
    profile = Path(__file__).parents[2] / "examples" / "patient-low-friction.toml"
    plan = tmp / "turn.json"
    assert main(["plan", "turn", "--angle-deg", "20", "--knots", KNOTS, "--patient",
                 str(profile), "-o", str(plan), "--json"]) == 0
    log = tmp / "run.jsonl"

    def stop(ex, t):
        if t > 3.0:
            ex.supervisor.request_stop("test: operator stop")

    from planner.patient_profile import load_patient

    patient, _ = load_patient(profile)
    execute_on_virtual_bed(planfile.load(plan), patient=patient, log_path=log, tick_hook=stop)
    return tmp, profile, log


def test_from_log_plans_for_the_runs_patient_only(stopped_low_friction_run, capsys):
    """Found by a hostile test: plan --from-log planned for the default patient (mu 0.2, no
    id) from the run of a patient with mu 0.15, and for another patient's profile from it,
    VALID, exit 0. Now the run's patient must be the one planned for, and its id is carried
    into the plan."""
    from pathlib import Path

    tmp, profile, log = stopped_low_friction_run
    capsys.readouterr()
    out = tmp / "back.json"
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "-o", str(out)]) == 2
    assert "another patient" in capsys.readouterr().err and not out.exists()
    other = Path(__file__).parents[2] / "examples" / "patient-small.toml"
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "--patient",
                 str(other), "-o", str(out)]) == 2
    assert "another patient" in capsys.readouterr().err and not out.exists()
    renamed = tmp / "same-measurements-other-id.toml"
    renamed.write_text(profile.read_text().replace("W3-B2-0417", "W1-B1-9999"))
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "--patient",
                 str(renamed), "-o", str(out)]) == 2
    assert "recorded for patient 'W3-B2-0417', not 'W1-B1-9999'" in capsys.readouterr().err
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "--patient",
                 str(profile), "-o", str(out), "--json"]) == 0
    doc = planfile.load(out)
    assert doc["patient_id"] == "W3-B2-0417" and doc["patient"]["mu"] == 0.15
    capsys.readouterr()


def test_from_plan_plans_for_the_plans_patient_id_only(stopped_low_friction_run, capsys):
    """Found by a hostile test: --from-plan took another patient's profile with the same
    measurements (another id), VALID, and chained that patient's return onto this one's
    turn; --from-log refused it. Now --from-plan refuses it the same way."""
    tmp, profile, _ = stopped_low_friction_run
    plan = tmp / "turn.json"
    renamed = tmp / "same-measurements-id-for-the-plan.toml"
    renamed.write_text(profile.read_text().replace("W3-B2-0417", "W1-B1-9999"))
    out = tmp / "back_other.json"
    capsys.readouterr()
    assert main(["plan", "supine", "--from-plan", str(plan), "--knots", KNOTS, "--patient",
                 str(renamed), "-o", str(out)]) == 2
    assert "made for patient 'W3-B2-0417', not 'W1-B1-9999'" in capsys.readouterr().err
    assert not out.exists()


def _last_edited(log, tmp, name, edit):
    """``log`` with ``edit(record)`` applied to its last record, as ``name``."""
    import json

    lines = log.read_text().splitlines()
    rec = json.loads(lines[-1])
    edit(rec)
    lines[-1] = json.dumps(rec)
    out = tmp / name
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize("name, edit, words", [
    ("flags_deleted", lambda r: (r.pop("q_meas_fresh"), r.pop("p_meas_fresh")),
     "without measured joints and pose"),
    ("flag_zero", lambda r: r.update(q_meas_fresh=0), "q_meas_fresh = 0 must be true or false"),
    ("time_string", lambda r: r.update(t="late"), "t = late must be a number"),
    ("joints_booleans", lambda r: r.update(q_meas=[True, False, True, True]),
     "q_meas = [true, false, true, true] must be a list of 4 numbers"),
    ("joints_impossible", lambda r: r.update(q_meas=[1e6, 0.0, 0.0, 0.0]),
     "are no configuration of this bed"),
])
def test_from_log_refuses_an_edited_end_naming_it(stopped_low_friction_run, capsys, name, edit,
                                                  words):
    """Found by a hostile test: with the freshness flags deleted (or 0) a stale end planned
    VALID; a string as the last time was an internal error (exit 70), joints that are no
    configuration of the bed were exit 1 naming neither the file nor the joints. Each is
    now a one-line refusal, exit 2, nothing written."""
    tmp, profile, log = stopped_low_friction_run
    edited = _last_edited(log, tmp, f"{name}.jsonl", edit)
    out = tmp / f"from_{name}.json"
    capsys.readouterr()
    code = main(["plan", "supine", "--from-log", str(edited), "--knots", KNOTS, "--patient",
                 str(profile), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_from_log_refuses_two_runs_concatenated(stopped_low_friction_run, tmp_path, capsys):
    """Found by a hostile test: a log of this patient's run followed by another run planned
    from the second run's last joints, VALID. The log is read as an execution's, tick by
    tick: the second run's header is refused."""
    tmp, profile, log = stopped_low_friction_run
    both = tmp_path / "both.jsonl"
    both.write_text(log.read_text() + log.read_text())
    capsys.readouterr()
    code = main(["plan", "supine", "--from-log", str(both), "--knots", KNOTS, "--patient",
                 str(profile), "-o", str(tmp_path / "x.json")])
    assert code == 2 and "starts another run" in capsys.readouterr().err


def test_a_start_at_the_knots_no_slip_margin_plans_at_fewer_knots(turn_plan, capsys):
    """Found by a hostile test: a turn ends as close to its no-slip bound as its knots'
    margin (no_slip_margin, larger at fewer knots) lets it, and the supine back from its
    end at fewer knots was "infeasible; none violated at the solver's last point" (every
    count from 10 to 29 for a turn of 30 knots). The start a task gives is judged at rest
    with the factor of safety, its no-slip rows are not the knots' margin: VALID."""
    tmp, turn = turn_plan                  # made at 40 knots
    back = tmp / "back_at_20.json"
    code = main(["plan", "supine", "--from-plan", str(turn), "--knots", "20", "-o", str(back),
                 "--json"])
    assert code == 0, capsys.readouterr().err
    b = planfile.load(back)
    assert b["summary"]["valid"] and abs(b["samples"]["p"][-1][2]) < 1e-6
    assert np.max(np.abs(b["samples"]["q"][0] - planfile.load(turn)["samples"]["q"][-1])) < 1e-9
    assert main(["check", str(back)]) == 0
    capsys.readouterr()


def test_a_turn_to_where_the_patient_already_lies_is_refused(turn_plan, capsys):
    """Found by a hostile test: a turn --from-plan a 30-degree turn's end to 30 degrees was
    a VALID plan of half a second in which nothing moved. Refused, exit 2; to the other
    side it plans."""
    tmp, turn = turn_plan
    out = tmp / "nowhere.json"
    capsys.readouterr()
    assert main(["plan", "turn", "--from-plan", str(turn), "--knots", KNOTS, "-o",
                 str(out)]) == 2
    assert "already lies at 30.0 deg" in capsys.readouterr().err and not out.exists()


def test_a_transfer_below_a_millimetre_is_refused():
    """Found by a hostile test: --dx 1e-9 planned a VALID transfer "+0 mm" (nothing moved)
    while --dx 0 was refused."""
    from planner.errors import ParameterError

    for dx in (0.0, 1e-9, -5e-4):
        with pytest.raises(ParameterError, match="at least 1 mm"):
            Task("transfer", dx=dx)
    assert Task("transfer", dx=-1e-3).dx == -1e-3


def test_from_log_after_a_slip_plans_with_the_calibrated_friction_only(tmp_path, capsys):
    """Found by two hostile tests: after a run stopped by a detected slip (mu estimated
    0.100 against the configured 0.2), --from-log planned the way back with mu 0.2, VALID,
    without a word (executed, the sheet slid again, 24.5 mm), and refused the patient's
    profile calibrated from that very log as "another patient". Now the friction may only
    be lowered, and a friction above what the log's slip bounds it to is refused."""
    from pathlib import Path

    from runtime.calibrate_mu import friction_interval
    from runtime.sim.scenario import Scenario

    profile = Path(__file__).parents[2] / "examples" / "patient-adult.toml"
    plan = tmp_path / "turn.json"
    assert main(["plan", "turn", "--knots", KNOTS, "--patient", str(profile), "-o", str(plan),
                 "--json"]) == 0
    log = tmp_path / "slip.jsonl"
    from planner.patient_profile import load_patient

    patient, _ = load_patient(profile)
    run = execute_on_virtual_bed(planfile.load(plan), dataclasses.replace(
        Scenario.demo(), mu_factor=0.5), patient=patient, log_path=log, replan_on_slip=False)
    assert run.summary["slip_detected"] is True
    high = friction_interval([(log, read_log(log, ticks=True))]).mu_high
    assert 0.09 < high < 0.12
    capsys.readouterr()
    out = tmp_path / "back.json"
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "--patient",
                 str(profile), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "records a slip of this patient" in err and f"at most {high:.3f}" in err
    assert "mu = 0.2 would repeat it" in err and not out.exists()
    calibrated = tmp_path / "calibrated.toml"
    calibrated.write_text(profile.read_text().replace("mu = 0.2 ", f"mu = {math.floor(1e3 * high) / 1e3} ")
                          .replace('mu_source = "table"', 'mu_source = "calibrated"'))
    assert load_patient(calibrated)[0].mu == pytest.approx(high, abs=1e-3)
    assert main(["plan", "supine", "--from-log", str(log), "--knots", KNOTS, "--patient",
                 str(calibrated), "-o", str(out), "--json"]) == 0
    doc = planfile.load(out)
    assert doc["patient_id"] == "W3-B2-0417"
    assert doc["patient"]["mu"] == pytest.approx(high, abs=1e-3)

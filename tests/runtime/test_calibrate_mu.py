"""``cradle calibrate-mu``: the friction of a patient from the bed's own run logs."""

from __future__ import annotations

import dataclasses
import json

import pytest

from runtime.cli import main
from runtime.sim.scenario import Scenario
from runtime.virtual_run import execute_on_virtual_bed


@pytest.fixture(scope="module")
def logs(plan_doc, tmp_path_factory):
    """Two runs of the default turn for one patient whose true friction is 35 % of the
    planned 0.2 (0.07): one stopped at once by the operator (held states only), one that
    slides (an onset)."""
    d = tmp_path_factory.mktemp("runs")
    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.35)
    held = d / "held.jsonl"

    def stop_early(ex, t):
        if t >= 1.5:
            ex.supervisor.request_stop("operator stop (test)")

    from planner.model.functions import BedModel
    from planner.planfile import plan_objects
    from runtime.executor import Executor
    from runtime.sim.virtual_bed import VirtualBed

    patient, bed, limits = plan_objects(plan_doc)
    model = BedModel(bed)
    dev = VirtualBed(model, patient, limits, sc, plan_doc["samples"]["p"][0])
    Executor(plan_doc, dev, model=model, log_path=held, tick_hook=stop_early).run()
    slid = d / "slid.jsonl"
    run = execute_on_virtual_bed(plan_doc, sc, log_path=slid)
    assert run.summary["slip_detected"]
    return held, slid


def _json(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_the_interval_holds_the_true_friction(logs, capsys):
    code, out, err = _json(["calibrate-mu", str(logs[0]), str(logs[1]), "--json"], capsys)
    assert code == 0, err
    r = json.loads(out)
    mu_true = 0.2 * 0.35
    assert r["runs"] == 2 and len(r["onsets"]) == 1
    assert r["mu_low"] <= mu_true * 1.02 and r["mu_high"] >= mu_true * 0.98
    assert r["mu_estimate"] == pytest.approx(mu_true, rel=0.10)


def test_the_interval_allows_for_the_measurement(plan_doc, tmp_path, capsys):
    """Found by a hostile test: a held state read at twice the demo's tracker noise needed
    0.1207 of friction for a true 0.12, and the interval said ``mu >= 0.121`` (the truth
    outside it, on the unsafe side). The interval is widened by the measurement's
    tolerance each way; the truth is inside."""
    import math

    from runtime.calibrate_mu import MEASUREMENT_TOLERANCE

    sc = Scenario(mu_factor=0.6, tracker_noise_pos_m=0.001,
                  tracker_noise_phi=math.radians(0.2))
    log = tmp_path / "noisy.jsonl"
    execute_on_virtual_bed(plan_doc, sc, log_path=log)
    code, out, err = _json(["calibrate-mu", str(log), "--json"], capsys)
    assert code == 0, err
    r = json.loads(out)
    mu_true = plan_doc["patient"]["mu"] * 0.6
    needed = max(rec["friction_needed"] for rec in map(json.loads, log.read_text().splitlines())
                 if rec.get("friction_needed") is not None and not rec.get("slip_detected"))
    assert needed > mu_true                  # the measurement above the truth, as found
    assert r["tolerance"] == MEASUREMENT_TOLERANCE
    assert r["mu_low"] <= mu_true <= (r["mu_high"] if r["mu_high"] is not None else math.inf)


@pytest.mark.slow
def test_held_states_alone_give_a_lower_bound(logs, capsys):
    code, out, _ = _json(["calibrate-mu", str(logs[0]), "--json"], capsys)
    r = json.loads(out)
    assert code == 0 and r["mu_high"] is None and r["mu_estimate"] is None
    assert 0.0 < r["mu_low"] < 0.07


@pytest.mark.slow
def test_logs_of_different_patients_are_refused(logs, tmp_path, capsys):
    lines = logs[0].read_text().splitlines()
    first = json.loads(lines[0])
    first["run"]["patient_fingerprint"] = "0" * 64
    other = tmp_path / "other.jsonl"
    other.write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    code, out, err = _json(["calibrate-mu", str(logs[1]), str(other)], capsys)
    assert code == 2 and out == "" and "different patients" in err and len(err.splitlines()) == 1


def _with_id(log, tmp_path, name, patient_id):
    lines = log.read_text().splitlines()
    first = json.loads(lines[0])
    first["run"]["patient_id"] = patient_id
    out = tmp_path / name
    out.write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    return out


@pytest.mark.slow
def test_logs_of_patients_with_different_ids_are_refused(logs, tmp_path, capsys):
    """The same measurements and friction, but two patients by their ids: before, pooled as
    "this patient" (found by a hostile test). One patient's runs name it in the result."""
    a = _with_id(logs[0], tmp_path, "a.jsonl", "W3-B2-0417")
    b = _with_id(logs[1], tmp_path, "b.jsonl", "W1-B1-9999")
    code, out, err = _json(["calibrate-mu", str(a), str(b)], capsys)
    assert code == 2 and "different patients by their ids" in err and "W1-B1-9999" in err
    anonymous = _with_id(logs[1], tmp_path, "c.jsonl", None)
    code, out, err = _json(["calibrate-mu", str(a), str(anonymous)], capsys)
    assert code == 2 and "no id" in err
    same = _with_id(logs[1], tmp_path, "d.jsonl", "W3-B2-0417")
    code, out, err = _json(["calibrate-mu", str(a), str(same), "--json"], capsys)
    assert code == 0 and json.loads(out)["patient_id"] == "W3-B2-0417"
    code, out, err = _json(["calibrate-mu", str(a), str(same)], capsys)
    assert code == 0 and out.startswith("friction of patient W3-B2-0417 from 2 run(s)")


def test_a_file_that_is_not_a_run_log_is_refused(tmp_path, capsys):
    f = tmp_path / "x.jsonl"
    f.write_text('{"a": 1}\n')
    code, out, err = _json(["calibrate-mu", str(f)], capsys)
    assert code == 2 and "not a run log" in err


def _edited(log, tmp_path, name, edit):
    """``log`` with ``edit(record)`` applied to every record, written to ``name``."""
    records = [json.loads(line) for line in log.read_text().splitlines()]
    for r in records:
        edit(r)
    out = tmp_path / name
    out.write_text("\n".join(json.dumps(r) for r in records) + "\n")
    return out


@pytest.mark.slow
def test_a_log_whose_detection_flags_were_edited_is_refused(logs, tmp_path, capsys):
    """Found by a hostile test: with ``slip_detected`` removed from a slipping run's records,
    the run counted as one held without slip: its onset was lost (no ``mu_high``, no
    estimate) and the states just before the detection counted as held. Such a log is
    refused (exit 2), naming the line; so is one whose flags were all set false, or set
    back to false after the detection."""
    records = [json.loads(line) for line in logs[1].read_text().splitlines()]
    onset = next(i for i, r in enumerate(records) if r["slip_detected"])
    code, out, err = _json(["calibrate-mu", str(logs[1]), "--json"], capsys)
    assert code == 0 and len(json.loads(out)["onsets"]) == 1
    removed = _edited(logs[1], tmp_path, "removed.jsonl", lambda r: r.pop("slip_detected"))
    code, out, err = _json(["calibrate-mu", str(removed)], capsys)
    assert code == 2 and out == "" and len(err.splitlines()) == 1
    assert "line 1: friction_needed without its slip_detected flag" in err
    cleared = _edited(logs[1], tmp_path, "cleared.jsonl",
                      lambda r: r.update(slip_detected=False))
    code, out, err = _json(["calibrate-mu", str(cleared)], capsys)
    assert code == 2 and "slip_detected is false" in err and "holds for a re-plan" in err
    lines = logs[1].read_text().splitlines()
    back = json.loads(lines[onset + 1])
    back["slip_detected"] = False
    lines[onset + 1] = json.dumps(back)
    taken_back = tmp_path / "taken_back.jsonl"
    taken_back.write_text("\n".join(lines) + "\n")
    code, out, err = _json(["calibrate-mu", str(taken_back)], capsys)
    assert code == 2 and f"line {onset + 2}: slip_detected is false after a detection" in err


@pytest.mark.slow
def test_a_log_whose_measurements_cannot_give_the_friction_is_refused(logs, tmp_path, capsys):
    """Found by a hostile test: a slipping run with friction_needed null up to the detection
    was reported as "no slip in these runs", a log of null friction_needed alone "no lower
    bound ... runs too short or too gentle"; each exit 0. Each is now refused, exit 2,
    naming why. A detection at states that needed almost no friction gave the estimate
    without a word: it is given (the safe side to know of), with a warning."""
    records = [json.loads(line) for line in logs[1].read_text().splitlines()]
    onset = next(i for i, r in enumerate(records) if r["slip_detected"])

    def upto_onset(r):       # null up to the detection and at it
        if r["t"] <= records[onset]["t"]:
            r["friction_needed"] = None

    cases = {"lost.jsonl": (upto_onset, "a slip detected, but no state up to it"),
             "none.jsonl": (lambda r: r.update(friction_needed=None),
                            "has no measured friction_needed")}
    for name, (edit, words) in cases.items():
        code, out, err = _json(["calibrate-mu", str(_edited(logs[1], tmp_path, name, edit))],
                               capsys)
        assert code == 2 and out == "" and words in err, (name, err)
    assert f"line {onset + 1}" in _json(["calibrate-mu", str(tmp_path / "lost.jsonl")],
                                        capsys)[2]
    slight = _edited(logs[1], tmp_path, "slight.jsonl", lambda r: r.update(friction_needed=0.01))
    code, out, err = _json(["calibrate-mu", str(slight), "--json"], capsys)
    assert code == 0 and json.loads(out)["mu_estimate"] == pytest.approx(0.01)
    assert "needed at most mu = 0.010, below any plausible patient's" in err
    # the text of a run held throughout: no upper bound, said once
    code, out, _ = _json(["calibrate-mu", str(logs[0])], capsys)
    assert code == 0 and "no upper bound (no slip in these runs)" in out and "mu <=" not in out


@pytest.mark.slow
def test_an_onset_the_model_did_not_explain_is_no_estimate(logs, tmp_path, capsys):
    """A run whose slip the executor found unexplained by the model's tensions (a push, a
    shifted weight: ``slip_explained`` false from the detection on) says nothing of the
    sheet: its onset is neither an estimate nor an upper bound, and is named in a warning;
    its held states still bound mu from below. A value that is neither true nor false is a
    corrupted log (exit 2)."""
    records = [json.loads(line) for line in logs[1].read_text().splitlines()]
    assert all(r["slip_explained"] is (True if r["slip_detected"] else None) for r in records)
    code, out, err = _json(["calibrate-mu", str(logs[1]), "--json"], capsys)
    counted = json.loads(out)
    assert code == 0 and len(counted["onsets"]) == 1

    def unexplained(r):
        if r["slip_detected"]:
            r["slip_explained"] = False

    pushed = _edited(logs[1], tmp_path, "pushed.jsonl", unexplained)
    code, out, err = _json(["calibrate-mu", str(pushed), "--json"], capsys)
    r = json.loads(out)
    assert code == 0 and r["onsets"] == [] and r["mu_high"] is None and r["mu_estimate"] is None
    assert r["mu_low"] == pytest.approx(counted["mu_low"])
    assert "did not explain" in err and "not counted as a friction estimate" in err
    assert r["unexplained_onsets"] == [{"log": str(pushed), "t_s": records[next(
        i for i, x in enumerate(records) if x["slip_detected"])]["t"]}]
    code, out, err = _json(["calibrate-mu", str(pushed)], capsys)
    assert code == 0 and "no upper bound (the slip in these runs not explained by the model" in out
    garbled = _edited(logs[1], tmp_path, "garbled.jsonl",
                      lambda r: r.update(slip_explained="yes") if r["slip_detected"] else None)
    code, out, err = _json(["calibrate-mu", str(garbled)], capsys)
    assert code == 2 and out == "" and "slip_explained is 'yes', not true or false" in err

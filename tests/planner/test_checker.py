"""The plan checker replays the joints through the forward model and catches bad plans."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner import planfile
from planner.checker import check_document
from planner.cli import main


def test_check_of_a_valid_plan(turn_plan_file, planner):
    doc = planfile.load(turn_plan_file)
    rep = check_document(doc, planner.model, planner.forward, planner.stage)
    assert rep.valid
    assert rep.max_deviation_m < 1e-4
    assert rep.min_margin_with_fos >= 0
    assert rep.violations == []
    assert main(["check", str(turn_plan_file)]) == 0


@pytest.mark.parametrize("share_used", [0.85, 0.95])
def test_a_plan_leaves_the_executor_its_share_of_each_joints_acceleration(
        turn_plan_file, planner, share_used):
    """The same samples judged with an arm acceleration limit they use 85 % or 95 % of: a
    plan may use ``1 - CORRECTION_ACC_SHARE`` of it (the rest is the tick's, to brake its
    correction with: runtime.qp.brake_factor), so 95 % is refused, naming the row."""
    from planner.checker import check_samples
    from planner.constraints import CORRECTION_ACC_SHARE
    from planner.planfile import plan_objects

    doc = planfile.load(turn_plan_file)
    patient, _, limits = plan_objects(doc)
    smp = {k: np.asarray(v, float) for k, v in doc["samples"].items() if k in
           ("t", "p", "q", "qdot", "qddot")}
    peak = float(np.max(np.abs(smp["qddot"][:, :2])))
    tight = limits.replace(theta_acc=peak / share_used)
    rep = check_samples(planner.model, patient, tight, np.asarray(doc["sheet"], float),
                        smp["t"], smp["q"], smp["qdot"], smp["qddot"], smp["p"],
                        planner.forward, planner.stage)
    arms = [v for v in rep.violations if v["limit"].startswith("theta_acc")]
    if share_used < 1 - CORRECTION_ACC_SHARE:
        assert arms == [] and rep.valid
    else:
        assert arms and not rep.valid
        assert max(v["excess"] for v in arms) == pytest.approx(
            share_used / (1 - CORRECTION_ACC_SHARE) - 1, rel=1e-6)


def _altered(turn_plan_file, tmp_path, factor):
    """A plan whose roller samples were changed (and the hash recomputed, so it loads):
    roller 1 pays out sheet while roller 2 hauls it in, a growing excess over the turn."""
    doc = json.loads(turn_plan_file.read_text())
    q = np.array(doc["samples"]["q"])
    ramp = np.linspace(0.0, 1.0, len(q))
    q[:, 2] -= factor * ramp
    q[:, 3] -= factor * ramp
    doc["samples"]["q"] = q.tolist()
    doc["sha256"] = planfile.content_hash(doc)
    out = tmp_path / f"altered_{factor}.json"
    out.write_text(json.dumps(doc))
    return out


def test_check_catches_samples_altered_to_slip(turn_plan_file, planner, tmp_path, capsys):
    path = _altered(turn_plan_file, tmp_path, 3.0)
    rep = check_document(planfile.load(path), planner.model, planner.forward, planner.stage)
    assert not rep.valid
    names = {v["limit"] for v in rep.violations}
    assert "slip" in names or names & {"no_slip_+", "no_slip_-"}
    assert rep.max_slip_m > 0 or rep.min_margin < 0
    capsys.readouterr()
    assert main(["check", str(path), "--json"]) == 4
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] is False and out["violations"]


def test_check_json_has_the_documented_fields(turn_plan_file, capsys):
    assert main(["check", str(turn_plan_file), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("valid", "min_margin", "min_margin_with_fos", "max_deviation_mm",
                "max_deviation_deg", "min_clearance_mm", "max_slip_mm", "violations"):
        assert key in out
    assert out["min_clearance_mm"] >= 10.0 - 0.01
    assert math.isfinite(out["max_tension_n"])


def _sample_by_sample(monkeypatch):
    """check_samples with its batched replay turned off: the reference replay."""
    from planner import checker

    monkeypatch.setattr(checker, "replay_stuck", lambda *args, **kwargs: None)


def test_the_batched_replay_gives_the_sample_by_sample_report(plan_doc, planner, monkeypatch):
    """Where nothing slips, the replay of all samples at once (replay_stuck) is used and finds
    the same poses as the replay sample by sample (to 1e-10 m and rad) and the same report
    (every figure to 1e-9, the same verdict and rows)."""
    from planner.checker import replay_stuck
    from planner.planfile import plan_objects

    patient = plan_objects(plan_doc)[0]
    s = plan_doc["samples"]
    assert replay_stuck(planner.model, planner.forward, s["q"], np.asarray(plan_doc["sheet"]),
                        patient.vector(), s["p"]) is not None
    fast = check_document(plan_doc, planner.model, planner.forward, planner.stage)
    _sample_by_sample(monkeypatch)
    ref = check_document(plan_doc, planner.model, planner.forward, planner.stage)
    np.testing.assert_allclose(fast.p_replayed, ref.p_replayed, rtol=0, atol=1e-10)
    a, b = fast.to_dict(), ref.to_dict()
    assert a.pop("violations") == b.pop("violations") == []
    for key in a:
        assert a[key] == pytest.approx(b[key], abs=1e-9), key


def test_a_slipping_plan_is_replayed_sample_by_sample(plan_doc, planner, monkeypatch):
    """With a third of the planned friction the plan slips: the batched replay declines
    (a sample's margin is negative) and the report is the sample-by-sample replay's."""
    import dataclasses

    from planner.checker import replay_stuck
    from planner.planfile import plan_objects

    slippery = dataclasses.replace(plan_objects(plan_doc)[0], mu=plan_doc["patient"]["mu"] / 3)
    s = plan_doc["samples"]
    assert replay_stuck(planner.model, planner.forward, s["q"], np.asarray(plan_doc["sheet"]),
                        slippery.vector(), s["p"]) is None
    doc = dict(plan_doc, patient=slippery.to_dict())
    rep = check_document(doc, planner.model, planner.forward, planner.stage)
    _sample_by_sample(monkeypatch)
    ref = check_document(doc, planner.model, planner.forward, planner.stage)
    assert not rep.valid and rep.max_slip_m > 0
    assert json.dumps(rep.to_dict(), default=float) == json.dumps(ref.to_dict(), default=float)


def test_a_plan_whose_joints_run_faster_than_its_rates_say_is_invalid(turn_plan_file, tmp_path,
                                                                      planner):
    """Found by a hostile test: the time axis compressed ten times and the stored rates and
    accelerations zeroed, the checksum recomputed. The rows judged the stored (zero) rates,
    and the plan, whose arms really ran at 2 rad/s against a limit of 0.35, was VALID and
    started on the virtual bed. The samples must now be one motion."""
    from planner.checker import SAMPLE_CONSISTENCY_SLACK, sample_inconsistency
    from planner.constraints import JointBox
    from planner.planfile import plan_objects

    doc = json.loads(turn_plan_file.read_text())
    s = doc["samples"]
    box = JointBox(plan_objects(doc)[2])
    jmax = box.jmax
    ratio, _ = sample_inconsistency(s["t"], s["q"], s["qdot"], s["qddot"], jmax)
    assert 0.0 < ratio <= 1.0            # the planner's own profile: one motion
    n = len(s["t"])
    s["t"] = [0.1 * t for t in s["t"]]
    s["qdot"] = s["qddot"] = [[0.0] * 4] * n
    doc["sha256"] = planfile.content_hash(doc)
    out = tmp_path / "fast.json"
    out.write_text(json.dumps(doc))
    rep = check_document(planfile.load(out), planner.model, planner.forward, planner.stage)
    assert not rep.valid
    (v,) = [v for v in rep.violations if v["limit"] == "sample_consistency"]
    assert v["excess"] > 1e3
    assert main(["check", str(out)]) == 4
    # rates kept but one of them off by a tenth of its limit: caught too
    doc = json.loads(turn_plan_file.read_text())
    qd = np.array(doc["samples"]["qdot"])
    qd[len(qd) // 2, 2] += 0.1 * box.vmax[2]
    doc["samples"]["qdot"] = qd.tolist()
    ratio, _ = sample_inconsistency(doc["samples"]["t"], doc["samples"]["q"], qd,
                                    doc["samples"]["qddot"], jmax)
    assert ratio > SAMPLE_CONSISTENCY_SLACK


def test_the_thesis_strategys_samples_are_one_motion(planner):
    """The bound of :func:`planner.checker.sample_inconsistency` is met by a profile at its
    jerk limit throughout (the thesis's strategy, bang-bang jerk): ratio at most 1."""
    from planner.checker import sample_inconsistency
    from planner.constraints import JointBox
    from planner.tasks import Task

    plan = planner.plan(Task.turn("left", 30), strategy="thesis")
    s = plan.doc["samples"]
    ratio, _ = sample_inconsistency(s["t"], s["q"], s["qdot"], s["qddot"],
                                    JointBox(plan.limits).jmax)
    assert 0.5 < ratio <= 1.0 + 1e-6
    assert plan.summary["valid"]


def _rehashed(turn_plan_file, tmp_path, name, edit):
    doc = json.loads(turn_plan_file.read_text())
    edit(doc)
    doc["sha256"] = planfile.content_hash(doc)
    out = tmp_path / f"{name}.json"
    out.write_text(json.dumps(doc))
    return out


def _samples_cut(doc, n):
    m = len(doc["samples"]["t"])
    for k, v in doc["samples"].items():
        if isinstance(v, list) and len(v) == m:
            doc["samples"][k] = v[:n]
        elif isinstance(v, list) and v and all(isinstance(r, list) and len(r) == m for r in v):
            doc["samples"][k] = [r[:n] for r in v]


def _samples_thinned(doc, step):
    """Keep every ``step``-th sample, and the last."""
    m = len(doc["samples"]["t"])
    keep = sorted(set(range(0, m, step)) | {m - 1})
    for k, v in doc["samples"].items():
        if isinstance(v, list) and len(v) == m:
            doc["samples"][k] = [v[i] for i in keep]
        elif isinstance(v, list) and v and all(isinstance(r, list) and len(r) == m for r in v):
            doc["samples"][k] = [[r[i] for i in keep] for r in v]


@pytest.mark.parametrize("name, edit, limit", [
    ("right", lambda d: d["task"].update(side="right"), "task_goal"),
    ("sixty", lambda d: d["task"].update(angle=math.radians(60.0), angle_deg=60.0), "task_goal"),
    ("two_samples", lambda d: _samples_cut(d, 2), "task_goal"),
    ("late", lambda d: d["samples"].update(t=[t + 1e6 for t in d["samples"]["t"]]), "time_origin"),
    ("supine", lambda d: d["task"].update(kind="supine"), "task_start"),
    ("last_late", lambda d: d["samples"]["t"].__setitem__(-1, 1e9), "sample_spacing"),
    # a second hostile test: thinned to its first and last samples (6.7 s apart), or to
    # every 60th, re-signed: VALID, and execute ran it 6.7 s unchecked between the samples
    ("first_and_last", lambda d: _samples_thinned(d, 10 ** 6), "sample_spacing"),
    ("every_60th", lambda d: _samples_thinned(d, 60), "sample_spacing"),
])
def test_a_plan_whose_motion_is_not_its_task_is_invalid(turn_plan_file, tmp_path, planner, name,
                                                        edit, limit):
    """Found by a hostile test: with the checksum recomputed, a plan whose task says a right
    turn, or 60 degrees, or supine, while its motion turns 30 degrees left, one that stops
    after two samples, one that starts at t = 1e6 s and one whose last sample is at t = 1e9 s
    (it ran for 200 000 ticks on the virtual bed) were all VALID."""
    out = _rehashed(turn_plan_file, tmp_path, name, edit)
    rep = check_document(planfile.load(out), planner.model, planner.forward, planner.stage)
    assert not rep.valid
    assert limit in {v["limit"] for v in rep.violations}
    assert main(["check", str(out)]) == 4

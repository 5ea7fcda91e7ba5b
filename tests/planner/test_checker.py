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

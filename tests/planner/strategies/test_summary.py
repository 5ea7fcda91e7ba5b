"""The optimal strategy's summary figures (``cradle plan --json``): attempts, the NLP build
time, iterations and solve time as totals over the attempts with their per-attempt lists,
and the time scale."""

from __future__ import annotations

import json

import pytest

from planner.tasks import Task
from runtime.cli import main

FIELDS = {"attempts", "build_time_s", "iterations", "solve_time_s", "iterations_per_attempt",
          "solve_time_s_per_attempt", "time_scale"}


def assert_consistent(s: dict, attempts: int | None = None):
    assert FIELDS <= set(s)
    assert isinstance(s["attempts"], int) and s["attempts"] >= 1
    if attempts is not None:
        assert s["attempts"] == attempts
    assert len(s["iterations_per_attempt"]) == len(s["solve_time_s_per_attempt"]) == s["attempts"]
    assert all(isinstance(n, int) and n > 0 for n in s["iterations_per_attempt"])
    assert all(dt > 0 for dt in s["solve_time_s_per_attempt"])
    assert s["iterations"] == sum(s["iterations_per_attempt"])
    assert s["solve_time_s"] == pytest.approx(sum(s["solve_time_s_per_attempt"]), rel=1e-12)
    assert s["build_time_s"] >= 0.0
    assert s["time_scale"] >= 1.0
    assert json.loads(json.dumps(s)) == s


def test_summary_totals_match_the_attempts(turn_plan):
    s = turn_plan.summary
    assert_consistent(s, turn_plan.attempts)
    assert turn_plan.timings["nlp_s"] == pytest.approx(s["solve_time_s"], rel=1e-12)


def test_build_time_is_zero_once_the_nlp_is_built(planner, turn_plan):
    assert planner.context.nlp_built
    s = planner.plan(Task.turn("right", 20)).summary
    assert_consistent(s)
    assert s["build_time_s"] == 0.0


@pytest.mark.slow   # builds a second NLP (~9 s)
def test_plan_json_reports_the_build_of_a_new_nlp(tmp_path, capsys):
    """``cradle plan --json`` builds its own NLP: the build time is that NLP's."""
    try:
        code = main(["plan", "turn", "--angle-deg", "15", "-o", str(tmp_path / "p.json"),
                     "--json"])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr().out
    assert code == 0
    s = json.loads(out)
    assert_consistent(s, 1)
    assert s["build_time_s"] > 0.0
    assert s["valid"] is True

"""Hostile run logs and ``--log`` paths: ``cradle replay`` and ``cradle calibrate-mu`` refuse
a corrupted, concatenated or repeated log in one line (exit 2, naming the field and the
line), and ``cradle execute --log`` never writes over the plan, another file, a device or a
pipe, nor loses a previous run's log. One run of the default turn on the virtual bed is
shared by the module (~1 s), one more keeps its predecessor's log."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cradle_in_process import run_cradle as _run  # (exit code, stdout, stderr)

from planner.errors import DataError
from runtime.recorder import FlightRecorder

LINE = 101
"""The line of the run log the tests damage (1-based), mid-turn."""


def _refused(result, *words):
    """``result`` of :func:`_run` is exit 2 with one line on stderr naming ``words``."""
    code, out, err = result
    assert code == 2, (code, err)
    assert out == "" and "Traceback" not in err
    assert len(err.strip("\n").split("\n")) == 1, err
    for w in words:
        assert w in err, (w, err)


@pytest.fixture(scope="module")
def run_log(turn_plan_file, tmp_path_factory):
    """The log of one run of the default turn (``cradle execute --log``), read-only."""
    log = tmp_path_factory.mktemp("hostile") / "run.jsonl"
    code, _, err = _run(["execute", str(turn_plan_file), "--json", "--log", str(log)])
    assert code == 0, err
    return log


def _lines(log: Path) -> list[str]:
    return log.read_text().splitlines()


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def _damaged(run_log, tmp_path, field, value, index=None) -> Path:
    """The run log with ``field`` (its element ``index``) of line :data:`LINE` set to
    ``value``."""
    lines = _lines(run_log)
    rec = json.loads(lines[LINE - 1])
    if index is None:
        rec[field] = value
    else:
        rec[field][index] = value
    lines[LINE - 1] = json.dumps(rec)
    return _write(tmp_path / "damaged.jsonl", lines)


@pytest.mark.slow
@pytest.mark.parametrize("field, value, index", [
    pytest.param("p_ref", None, 0, id="p_ref-null-element"),
    pytest.param("p_meas", None, 1, id="p_meas-null-element"),
    pytest.param("p_true", None, None, id="p_true-null"),
    pytest.param("correction", True, 2, id="correction-bool-element"),
    pytest.param("t", True, None, id="t-bool"),
    pytest.param("margin_est", "0.3", None, id="margin-string"),
    pytest.param("slip_detected", "no", None, id="slip_detected-string"),
    pytest.param("friction_needed", True, None, id="friction_needed-bool"),
])
def test_replay_names_a_wrong_type_in_a_tick(run_log, tmp_path, field, value, index):
    log = _damaged(run_log, tmp_path, field, value, index)
    png = tmp_path / "x.png"
    _refused(_run(["replay", str(log), "-o", str(png)]), field, f"line {LINE}")
    assert not png.exists()


@pytest.mark.slow
@pytest.mark.parametrize("field, value, index", [
    pytest.param("margin_est", 1e308, None, id="margin-1e308"),
    pytest.param("margin_true", -1e308, None, id="true-margin-minus-1e308"),
    pytest.param("p_meas", 1e300, 0, id="pose-1e300"),
    pytest.param("t", 1e300, None, id="t-1e300"),
])
def test_replay_refuses_a_number_beyond_what_the_recorder_writes(run_log, tmp_path, field,
                                                                 value, index):
    """Found by a hostile test: margins of +-1e308 ended replay as an internal error (exit
    70, in matplotlib); times of 1e300 s were printed as the run's length, poses of 1e300
    drawn. Refused, exit 2, naming the field and the line."""
    log = _damaged(run_log, tmp_path, field, value, index)
    png = tmp_path / "x.png"
    _refused(_run(["replay", str(log), "-o", str(png)]), field, f"line {LINE}",
             "beyond any value the recorder writes")
    assert not png.exists()


@pytest.mark.slow
def test_replay_refuses_a_run_that_starts_before_its_start(run_log, tmp_path):
    """Every time shifted by -100 s was printed as a run "over -91.33 s" (a hostile test)."""
    lines = [json.dumps({**rec, "t": rec["t"] - 100.0})
             for rec in map(json.loads, _lines(run_log))]
    log = _write(tmp_path / "early.jsonl", lines)
    _refused(_run(["replay", str(log), "-o", str(tmp_path / "x.png")]), "before the run's start",
             "line 1")


@pytest.mark.slow
def test_replay_draws_a_true_margin_the_recorder_wrote_as_null(run_log, tmp_path):
    """The recorder writes a NaN as null: a true margin not computed is a gap, not an error."""
    log = _damaged(run_log, tmp_path, "margin_true", None)
    code, out, err = _run(["replay", str(log), "-o", str(tmp_path / "x.png")])
    assert code == 0, err
    assert f"{len(_lines(run_log))} control ticks" in out


@pytest.mark.slow
def test_an_infinite_time_is_refused(run_log, tmp_path):
    lines = _lines(run_log)
    rec = json.loads(lines[LINE - 1])
    lines[LINE - 1] = json.dumps(rec).replace(f'"t": {rec["t"]}', '"t": 1e999', 1)
    assert '"t": 1e999' in lines[LINE - 1]
    log = _write(tmp_path / "inf.jsonl", lines)
    _refused(_run(["replay", str(log), "-o", str(tmp_path / "x.png")]), "t = Infinity",
             f"line {LINE}")


@pytest.mark.slow
@pytest.mark.parametrize("value, shown", [
    pytest.param(True, "true", id="bool"),
    pytest.param(1e300, "1e+300", id="huge"),
    pytest.param("0.9", "0.9", id="string"),
    pytest.param(-5, "-5", id="negative"),
    pytest.param(2.0, "2", id="above-any-plausible-mu"),
])
def test_calibrate_mu_refuses_what_is_not_a_friction_needed(run_log, tmp_path, value, shown):
    log = _damaged(run_log, tmp_path, "friction_needed", value)
    _refused(_run(["calibrate-mu", str(log)]), f"friction_needed = {shown}", f"line {LINE}")


@pytest.mark.slow
def test_calibrate_mu_reads_the_real_log(run_log):
    """The undamaged log: the largest friction the turn needed, about 0.13."""
    code, out, err = _run(["calibrate-mu", str(run_log), "--json"])
    assert code == 0, err
    r = json.loads(out)
    assert r["runs"] == 1 and r["bounded_below"] and 0.1 < r["mu_low"] < 0.2 and r["mu_high"] is None


@pytest.mark.slow
def test_two_runs_concatenated_in_one_file_are_refused(run_log, tmp_path):
    lines = _lines(run_log)
    other = json.loads(lines[0])
    other["run"]["patient_fingerprint"] = "0" * 64      # another patient's first tick
    mixed = _write(tmp_path / "mixed.jsonl", [*lines, json.dumps(other), *lines[1:]])
    _refused(_run(["calibrate-mu", str(mixed)]), "starts another run",
             f"line {len(lines) + 1}")
    # without its header the second run is still seen: its time starts again
    headless = _write(tmp_path / "headless.jsonl", [*lines, *lines[1:]])
    _refused(_run(["calibrate-mu", str(headless)]), "runs backwards", f"line {len(lines) + 1}")


@pytest.mark.slow
def test_a_plan_given_as_a_log_is_named_a_plan(turn_plan_file):
    _refused(_run(["calibrate-mu", str(turn_plan_file)]), "is a plan file, not a run log")


@pytest.mark.slow
def test_a_log_whose_held_states_bound_nothing_says_so(run_log, tmp_path):
    """Three ticks (a run killed at once): nothing needed more than mu = 0.05."""
    short = _write(tmp_path / "short.jsonl", _lines(run_log)[:3])
    code, out, err = _run(["calibrate-mu", str(short)])
    assert code == 0, err
    assert "no lower bound" in out and "mu >= 0.000" not in out
    code, out, err = _run(["calibrate-mu", str(short), "--json"])
    r = json.loads(out)
    assert code == 0 and r["bounded_below"] is False and r["mu_low"] < 0.05


@pytest.mark.slow
def test_the_same_run_given_twice_is_refused(run_log, tmp_path, monkeypatch):
    monkeypatch.chdir(run_log.parent)
    _refused(_run(["calibrate-mu", "run.jsonl", "run.jsonl", "./run.jsonl", "--json"]),
             "is the same run as run.jsonl")
    copy = shutil.copy(run_log, tmp_path / "copy.jsonl")
    _refused(_run(["calibrate-mu", "run.jsonl", str(copy)]), "is the same run as")


@pytest.mark.slow
@pytest.mark.parametrize("target, word", [
    pytest.param("plan.json", "is the plan file itself", id="the-plan"),
    pytest.param("plan-link", "is the plan file itself", id="a-link-to-the-plan"),
    pytest.param("notes", "is not a run log", id="another-file"),
    pytest.param("/dev/null", "it is a device", id="dev-null"),
    pytest.param("dir", "it is a directory", id="directory"),
])
def test_a_log_path_that_would_lose_something_is_refused_before_anything_moves(
        turn_plan_file, tmp_path, target, word):
    plan = shutil.copy(turn_plan_file, tmp_path / "plan.json")
    text = Path(plan).read_text()
    (tmp_path / "notes").write_text("the patient's notes\n")
    (tmp_path / "dir").mkdir()
    (tmp_path / "plan-link").symlink_to(plan)
    path = target if target.startswith("/") else str(tmp_path / target)
    result = _run(["execute", str(plan), "--log", path])
    _refused(result, word)
    assert "replaying the plan" not in result[2]        # refused before the run began
    assert Path(plan).read_text() == text
    assert (tmp_path / "notes").read_text() == "the patient's notes\n"


@pytest.mark.slow
def test_a_pipe_as_the_log_is_refused_at_once(turn_plan_file, tmp_path):
    """Before, the open of a pipe without a reader hung for ever (SIGTERM did not end it)."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    cradle = Path(sys.executable).parent / "cradle"
    done = subprocess.run([str(cradle), "execute", str(turn_plan_file), "--log", str(fifo)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "it is a pipe" in done.stderr and len(done.stderr.strip().split("\n")) == 1


def test_the_recorder_itself_never_opens_a_pipe(tmp_path):
    """A pipe that appears after the command's check (a reader on it: the open would
    succeed and the run be logged into the pipe) is refused by the recorder too."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    try:
        with pytest.raises(DataError, match="it is a pipe"):
            FlightRecorder(fifo)
    finally:
        os.close(reader)


@pytest.mark.slow
def test_a_previous_run_log_is_kept_beside_the_new_one(run_log, turn_plan_file, tmp_path):
    log = shutil.copy(run_log, tmp_path / "run.jsonl")
    before = Path(log).read_bytes()
    code, _, err = _run(["execute", str(turn_plan_file), "--json", "--log", str(log)])
    assert code == 0, err
    kept = [p for p in tmp_path.iterdir() if p.name != "run.jsonl"]
    assert len(kept) == 1 and kept[0].name.startswith("run-") and kept[0].suffix == ".jsonl"
    assert kept[0].read_bytes() == before                      # the previous log, whole
    assert f"kept as {kept[0]}" in err
    assert Path(log).read_bytes() != before and json.loads(_lines(Path(log))[0])["t"] > 0


@pytest.mark.slow
def test_replay_of_a_run_re_planned_after_a_slip_says_it_completed(plan_doc, tmp_path):
    """Found by a hostile test: ``cradle replay`` of a run that slipped at half the planned
    friction, was re-planned and completed (exit 0, outcome ``replanned``) printed and
    titled it "HALTED: slip detected ...", from a record before the re-plan. The end is the
    last record's."""
    import dataclasses

    from runtime.sim.scenario import Scenario
    from runtime.virtual_run import execute_on_virtual_bed

    log = tmp_path / "slip.jsonl"
    run = execute_on_virtual_bed(plan_doc, dataclasses.replace(Scenario.demo(), mu_factor=0.5),
                                 log_path=log)
    assert run.summary["outcome"] == "replanned" and not run.summary["halted"]
    code, out, err = _run(["replay", str(log), "-o", str(tmp_path / "slip.png")])
    assert code == 0, err
    assert "completed after 1 re-plan" in out and "halted" not in out, out
    assert "RuntimeWarning" not in err

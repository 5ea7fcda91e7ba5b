"""``cradle execute`` (runtime.cli): the JSON summary, the per-tick log, exit codes and
one-line errors. The one full run on the virtual bed is shared by the module."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cradle_in_process import run_cradle

from planner import planfile
from planner.checker import check_document
from runtime.cli import SUMMARY_KEYS
from runtime.executor import SETTLE_S

FIELDS = {"final_error_mm", "final_error_deg", "max_slip_mm", "limit_violations", "halted",
          "halt_reason", "ticks", "tick_p50_ms", "tick_p99_ms", "realtime_factor",
          "qp_failures", "qp_failures_by_status", "tracker_records_lost", "slip_detected",
          "slip_detected_at_s", "slip_explained", "weight_offset_cm", "weight_fos",
          "mass_measured_kg", "sheet_on_rollers_turns",
          "mu_estimate", "mu_replanned_with",
          "replans", "replan_notes", "replan_wait_s",
          "replan_refused", "outcome"}


def _one_line_error(code, out, err, expected_code, word):
    assert code == expected_code, (code, err)
    assert out == ""
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    if lines[0].startswith("{"):       # --json: the error as one JSON line
        d = json.loads(lines[0])
        assert d["exit_code"] == expected_code and d["command"] == "execute", d
    else:
        assert lines[0].startswith("cradle execute: error:"), lines[0]
    assert "Traceback" not in err
    assert word in lines[0]


@pytest.fixture(scope="module")
def json_run(turn_plan_file, tmp_path_factory):
    log = tmp_path_factory.mktemp("cli") / "run.jsonl"
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--bed", "sim", "--json",
                                 "--log", str(log)])
    return code, out, err, log


@pytest.mark.slow
def test_execute_json_summary(json_run, turn_plan_file):
    code, out, err, _ = json_run
    assert code == 0, err
    assert err == ""              # --json: no progress on stderr
    data = json.loads(out)
    assert set(data) == FIELDS == set(SUMMARY_KEYS)
    assert data["halted"] is False and data["halt_reason"] is None
    assert data["limit_violations"] == 0
    assert data["final_error_mm"] < 5.0 and data["final_error_deg"] < 1.0
    assert data["max_slip_mm"] < 0.5
    t_end = planfile.load(turn_plan_file)["samples"]["t"][-1]
    assert isinstance(data["ticks"], int)
    assert data["ticks"] == int(round(t_end / 0.01)) + int(round(SETTLE_S / 0.01))
    for k in ("tick_p50_ms", "tick_p99_ms", "realtime_factor"):
        assert isinstance(data[k], float) and math.isfinite(data[k]) and data[k] > 0
    assert data["tick_p99_ms"] >= data["tick_p50_ms"]
    # faults visible: the failed QPs by OSQP status, the tracker's lost records
    by_status = data["qp_failures_by_status"]
    assert isinstance(by_status, dict) and sum(by_status.values()) == data["qp_failures"]
    assert "solved" not in by_status
    assert data["tracker_records_lost"] == 0          # the virtual bed's tracker loses none


@pytest.mark.slow
def test_execute_log_has_one_json_line_per_tick(json_run):
    _, out, _, log = json_run
    ticks = json.loads(out)["ticks"]
    text = log.read_text()
    assert text.endswith("\n")
    lines = text.splitlines()
    assert len(lines) == ticks
    records = [json.loads(line) for line in lines]
    assert all(isinstance(r, dict) for r in records)
    ts = [r["t"] for r in records]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    assert ts[0] == pytest.approx(0.01) and ts[-1] == pytest.approx(0.01 * ticks)
    for key in ("p_meas", "p_ref", "q_ref", "q_cmd", "q_meas", "correction", "qp", "state"):
        assert all(key in r for r in records), key
    assert all(len(r["q_cmd"]) == 4 for r in records)
    assert {r["state"] for r in records} == {"tracking"}


@pytest.mark.slow
def test_execute_halted_exits_5_with_text_summary(turn_plan_file, tmp_path):
    """A tracker at 5 Hz is stale after 0.1 s: a controlled stop, exit 5, and the text
    summary says so."""
    sc = tmp_path / "slow_tracker.toml"
    sc.write_text("[tracker]\nrate_hz = 5.0\n")
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc)])
    assert code == 5, err
    assert out.startswith("execution HALTED (tracker stale)")
    assert len(out.strip().split("\n")) == 1


@pytest.mark.slow
def test_execute_plan_failing_its_replay_exits_4(turn_plan_file, tmp_path):
    """A plan whose samples were edited to slip, marked valid and re-hashed (so it loads):
    cradle execute replays it, refuses it with exit 4 naming the failed rows, and nothing
    moved (no tick was logged)."""
    import numpy as np

    doc = planfile.load(turn_plan_file)
    ramp = np.linspace(0.0, 1.0, len(doc["samples"]["q"]))
    doc["samples"]["q"][:, 2] -= 3.0 * ramp
    doc["samples"]["q"][:, 3] -= 3.0 * ramp
    doc["summary"]["valid"] = True
    doc["check"]["valid"] = True
    bad = planfile.save(doc, tmp_path / "slips.json")
    assert planfile.load(bad)["summary"]["valid"] is True    # loads: the hash matches
    log = tmp_path / "run.jsonl"
    code, out, err = run_cradle(["execute", str(bad), "--bed", "sim", "--log", str(log), "--json"])
    _one_line_error(code, out, err, 4, "replay")
    assert "failed rows" in err and "slip" in err
    assert not log.exists() or log.read_text() == ""


def test_a_plan_made_with_fos_1_is_refused_by_execute(tmp_path):
    """cradle plan --fos 1 (at the very limit of the entered friction) warns that execute
    will refuse the plan; its own check passes (it judges the plan with its own FoS), and
    execute refuses it before anything moves (exit 4; the serial bed's execute runs the same
    check_start, tests/runtime/test_supervisor.py)."""
    plan = tmp_path / "p.json"
    code, out, err = run_cradle(["plan", "turn", "--side", "left", "--angle-deg", "10", "--fos", "1",
                                 "-o", str(plan)])
    assert code == 0, err
    assert "cradle execute refuses such a plan (it needs at least 1.1)" in err
    assert check_document(planfile.load(plan)).valid
    code, out, err = run_cradle(["execute", str(plan), "--bed", "sim", "--json"])
    assert code == 4, err
    assert "factor of safety of 1.0" in json.loads(err.strip().splitlines()[-1])["error"]


def test_execute_real_bed_is_refused(turn_plan_file):
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--bed", "real", "--json"])
    _one_line_error(code, out, err, 2, "--bed")


@pytest.mark.parametrize("damage", ["truncate", "edit", "missing"])
def test_execute_corrupted_plan_exits_2(turn_plan_file, tmp_path, damage):
    bad = tmp_path / "bad.json"
    text = turn_plan_file.read_text()
    if damage == "truncate":
        bad.write_text(text[: len(text) // 2])
    elif damage == "edit":
        doc = json.loads(text)
        doc["samples"]["p"][5][0] += 0.001
        bad.write_text(json.dumps(doc))
    code, out, err = run_cradle(["execute", str(bad), "--bed", "sim", "--json"])
    _one_line_error(code, out, err, 2, "bad.json")


def test_execute_scenario_unknown_key_exits_2(turn_plan_file, tmp_path):
    sc = tmp_path / "sc.toml"
    sc.write_text("[patient]\nheight_factor = 1.1\n")
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc), "--json"])
    _one_line_error(code, out, err, 2, "scenario.patient.height_factor")


def test_execute_scenario_bad_value_exits_2(turn_plan_file, tmp_path):
    """A string where a number belongs is a ParameterError naming the key (exit 2), not an
    internal error."""
    sc = tmp_path / "sc.toml"
    sc.write_text('[patient]\na_factor = "large"\n')
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(sc), "--json"])
    _one_line_error(code, out, err, 2, "a_factor")


@pytest.mark.slow
def test_the_example_slip_scenario_is_detected_estimated_and_re_planned(turn_plan_file):
    """examples/scenario-slip.toml (the friction at 35 % of the planned) does what its
    comments say, through the command line: the slip detected, the friction estimated at
    the onset within 10 % of the true 0.35 x 0.2, the rest re-planned and completed (exit 0),
    no limit violated."""
    from pathlib import Path

    scenario = Path(__file__).parents[2] / "examples" / "scenario-slip.toml"
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--bed", "sim", "--scenario",
                                 str(scenario), "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert d["slip_detected"] and d["outcome"] == "replanned" and d["replans"] == 1
    assert d["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.1)
    assert d["limit_violations"] == 0 and d["final_error_mm"] < 5.0


def test_execute_missing_scenario_exits_2(turn_plan_file, tmp_path):
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario",
                                 str(tmp_path / "none.toml"), "--json"])
    _one_line_error(code, out, err, 2, "not found")


def test_execute_help():
    code, out, err = run_cradle(["execute", "--help"])
    assert code == 0
    assert "--device" in out and "--scenario" in out and "--log" in out
    assert "--bed" not in out    # the geometry file of cradle plan; --bed sim|serial is a hidden alias


def _operator_signals(plan, log, signals, after_ticks=150, command=None):
    """``cradle execute plan --bed sim --log log --json`` (or ``command``, a cradle command
    line that logs its run to ``log``) as a subprocess, sent ``signals``
    back to back once ``after_ticks`` ticks are logged (1.5 s into the turn, the joints
    move): ``(exit code, summary or None, stderr, records)``. (The virtual bed runs faster
    than real time: its whole stop takes milliseconds of wall time, so a second signal
    50 ms later would come after the run; that case is tested on the serial bed, in real
    time: ``tests/runtime/test_serial_bed.py``.)"""
    import os
    import signal
    import subprocess
    import time

    from bed_processes import CRADLE, kill_quietly, read_log

    argv = command or [CRADLE, "execute", str(plan), "--bed", "sim", "--log", str(log), "--json"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and proc.poll() is None:
            if os.path.exists(log) and log.read_text().count("\n") >= after_ticks:
                break
            time.sleep(0.002)
        takers = _threads_taking_sigint(proc.pid)
        for name in signals:
            proc.send_signal(getattr(signal, name))
        out, err = proc.communicate(timeout=60.0)
    finally:
        kill_quietly(proc)
    try:
        summary = json.loads(out)
    except json.JSONDecodeError:
        summary = None
    # the main thread itself holds SIGINT back while OSQP solves (runtime.qp): it may be
    # caught doing so; no other thread may take it
    assert set(takers) <= {proc.pid}, "a thread besides the main one would take SIGINT"
    return proc.returncode, summary, err, read_log(log)


def _threads_taking_sigint(pid: int) -> list[int]:
    """The threads of process ``pid`` that do not block SIGINT (from ``/proc``): none but
    the main one may (and it not while a QP solve holds SIGINT back), or OSQP's Ctrl-C
    listener could take an operator's stop (:mod:`runtime.qp`)."""
    import os
    import signal

    takers = []
    for tid in sorted(int(t) for t in os.listdir(f"/proc/{pid}/task")):
        try:
            status = open(f"/proc/{pid}/task/{tid}/status").read()
        except OSError:          # the thread ended meanwhile
            continue
        blocked = int(status.split("SigBlk:")[1].split()[0], 16)
        if not blocked >> (signal.SIGINT - 1) & 1:
            takers.append(tid)
    return takers


@pytest.mark.slow
@pytest.mark.parametrize("signals", [("SIGINT",), ("SIGTERM",), ("SIGINT", "SIGINT"),
                                     ("SIGTSTP",)],
                         ids=["sigint", "sigterm", "two_sigints", "ctrl_z"])
def test_execute_signal_is_an_operator_stop(turn_plan_file, tmp_path, signals):
    """SIGINT or SIGTERM during cradle execute is the operator's stop: a controlled stop
    (a second Ctrl-C does not skip it), the reason in the summary and the log, exit 5 (not
    130), and the bed ends at rest: the last records are "stopping" and command no speed.
    Ctrl-Z (SIGTSTP) too: before, it suspended the executor mid-motion."""
    import numpy as np

    code, summary, err, recs = _operator_signals(turn_plan_file, tmp_path / "run.jsonl",
                                                 signals)
    assert code == 5, err
    assert "Traceback" not in err
    reason = f"operator stop ({signals[0]})"
    assert summary["halted"] is True and summary["halt_reason"] == reason
    states = [r["state"] for r in recs]
    k = states.index("stopping")
    assert k >= 150 and all(s == "stopping" for s in states[k:])   # it moved, then stopped
    assert all(r["halt_reason"] == reason for r in recs[k:])
    q = np.array([r["q_cmd"] for r in recs])
    assert np.all(np.abs(q[-1] - q[-2]) < 1e-9)                    # zero commanded speed
    # the stop ran to its end: it lasted as long as the planned deceleration (+ 0.2 s)
    assert recs[-1]["t"] - recs[k]["t"] > 0.2


def test_execute_restores_the_signal_handlers(turn_plan_file, tmp_path):
    import signal

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    code, _, _ = run_cradle(["execute", str(tmp_path / "missing.json")])
    assert code == 2
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.mark.slow
def test_replay_draws_the_run_log(json_run, tmp_path):
    """A real execution log passes the log's schema (every tick record) and is drawn."""
    from runtime.recorder import read_log

    _, _, _, log = json_run
    assert len(read_log(log, ticks=True)) > 100
    png = tmp_path / "replay.png"
    code, out, err = run_cradle(["replay", str(log), "-o", str(png)])
    assert code == 0, err
    assert png.stat().st_size > 0 and "ticks" in out


@pytest.mark.slow
def test_ctrl_c_while_the_bed_holds_for_a_re_plan_is_final(turn_plan_file, tmp_path):
    """cradle execute on a patient with half the planned friction: Ctrl-C while the bed holds
    after the slip's stop, waiting for the re-plan, ends the run there (exit 5): the
    re-planned motion is never started, the reason is named."""
    import os
    import signal
    import subprocess
    import time

    from bed_processes import CRADLE, kill_quietly, read_log

    scenario = tmp_path / "slip.toml"
    scenario.write_text("[patient]\nmu_factor = 0.5\n")
    log = tmp_path / "run.jsonl"
    proc = subprocess.Popen([CRADLE, "execute", str(turn_plan_file), "--scenario", str(scenario),
                             "--log", str(log), "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120.0
        while time.monotonic() < end and proc.poll() is None:
            if os.path.exists(log) and "holding (re-planning)" in log.read_text():
                takers = _threads_taking_sigint(proc.pid)   # the re-plan's reader runs now
                proc.send_signal(signal.SIGINT)
                break
            time.sleep(0.01)
        out, err = proc.communicate(timeout=60.0)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 5, err
    assert set(takers) <= {proc.pid}      # the main thread may be inside a QP solve
    s = json.loads(out)
    assert s["outcome"] == "stopped" and s["replans"] == 0 and s["slip_detected"] is True
    assert "operator stop (SIGINT)" in s["replan_refused"]
    recs = read_log(log)
    assert not any("replan" in r for r in recs)
    assert recs[-1]["state"] != "tracking"


def _execute_on_a_terminal(plan, log, close_after_ticks=150, ignore_hup=False):
    """``cradle execute plan --log log`` on a pseudo-terminal of its own (its controlling
    terminal, as in a terminal window or an SSH session), the terminal closed once
    ``close_after_ticks`` ticks are logged (the kernel then sends SIGHUP);
    ``ignore_hup``: started with SIGHUP ignored, as ``nohup`` does. ``(exit code,
    records)``."""
    import fcntl
    import os
    import pty
    import select
    import signal
    import subprocess
    import termios
    import time

    from bed_processes import CRADLE, kill_quietly, read_log

    master, slave = pty.openpty()

    def on_the_terminal():
        os.setsid()
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)
        if ignore_hup:
            signal.signal(signal.SIGHUP, signal.SIG_IGN)

    proc = subprocess.Popen([CRADLE, "execute", str(plan), "--log", str(log)], stdin=slave,
                            stdout=slave, stderr=slave, preexec_fn=on_the_terminal)
    os.close(slave)
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and proc.poll() is None:
            if os.path.exists(log) and log.read_text().count("\n") >= close_after_ticks:
                break
            if select.select([master], [], [], 0.002)[0]:
                try:
                    os.read(master, 65536)     # what it prints, read as a terminal would
                except OSError:
                    break
        os.close(master)
        code = proc.wait(timeout=60.0)
    finally:
        kill_quietly(proc)
    return code, read_log(log)


@pytest.mark.slow
def test_a_closed_terminal_is_an_operator_stop(turn_plan_file, tmp_path):
    """The terminal of ``cradle execute`` closes mid-turn (SIGHUP): a controlled stop to
    rest, the reason in the log, exit 5; before, the process died at once, its log ending
    in "tracking". Its messages to the closed terminal do not cut the stop short."""
    import numpy as np

    code, recs = _execute_on_a_terminal(turn_plan_file, tmp_path / "run.jsonl")
    assert code == 5
    states = [r["state"] for r in recs]
    k = states.index("stopping")
    assert k >= 150 and all(s == "stopping" for s in states[k:])
    assert all(r["halt_reason"] == "operator stop (SIGHUP)" for r in recs[k:])
    q = np.array([r["q_cmd"] for r in recs])
    assert np.all(np.abs(q[-1] - q[-2]) < 1e-9)
    assert recs[-1]["t"] - recs[k]["t"] > 0.2


@pytest.mark.slow
def test_under_nohup_a_closed_terminal_does_not_stop_the_run(turn_plan_file, tmp_path):
    """Started with SIGHUP ignored (``nohup cradle execute ...``): asked to outlive its
    terminal, it runs the plan to its end (exit 0)."""
    code, recs = _execute_on_a_terminal(turn_plan_file, tmp_path / "run.jsonl",
                                        ignore_hup=True)
    assert code == 0
    assert len(recs) > 800 and all(r["state"] != "stopping" for r in recs)


def test_an_internal_error_mid_run_holds_the_bed_and_keeps_the_log(turn_plan_file, tmp_path,
                                                                   monkeypatch):
    """An unexpected exception inside the control loop (a bug, here injected into the tick
    QP at its 150th solve, mid-turn): the bed is held where it is at once (the executor's
    ``finally``: the motors' hold, on the serial bed the controller's STOP), the flight
    recorder's log is complete up to the last tick and readable, and ``cradle execute``
    says so in one line with the internal-error exit code (70), no traceback."""
    from planner.commandline import EXIT_INTERNAL
    from runtime.qp import TickQP
    from runtime.recorder import read_log
    from runtime.sim.virtual_bed import VirtualBed

    solve, calls, holds = TickQP.solve, [0], []

    def failing_solve(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] == 150:
            raise RuntimeError("injected fault")
        return solve(self, *args, **kwargs)

    hold = VirtualBed.hold

    def watched_hold(self):
        holds.append((self.t, self.motors.v.copy(), calls[0]))
        hold(self)

    monkeypatch.setattr(TickQP, "solve", failing_solve)
    monkeypatch.setattr(VirtualBed, "hold", watched_hold)
    log = tmp_path / "run.jsonl"
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--bed", "sim", "--log", str(log)])
    assert code == EXIT_INTERNAL
    lines = err.strip("\n").split("\n")
    assert lines[-1].startswith("cradle execute: internal error: RuntimeError: injected fault")
    assert "Traceback" not in err and out == ""
    assert holds, "the bed was not held after the fault"
    t_hold, v_hold, at_call = holds[0]
    assert at_call == 150                          # held right at the fault, not later
    assert np.max(np.abs(v_hold)) > 1e-3          # mid-motion: the hold stopped a moving bed
    records = read_log(log, ticks=True)            # complete and readable to the last tick
    assert 140 <= len(records) <= 150
    assert records[-1]["t"] <= t_hold + 1e-9
    assert {r["state"] for r in records} == {"tracking"}


@pytest.mark.slow
def test_ctrl_c_during_the_demo_is_the_operators_stop(tmp_path):
    """``cradle demo``'s run on the virtual bed takes Ctrl-C as cradle execute does: a
    controlled stop from where the bed is (before, the demo ended at once with exit 130 and
    no summary, the bed left mid-motion), the reason in the summary, the figures of the run
    so far drawn, exit 5."""
    from bed_processes import CRADLE

    out_dir = tmp_path / "demo"
    log = out_dir / "run.jsonl"
    code, summary, err, recs = _operator_signals(
        None, log, ("SIGINT",), command=[CRADLE, "demo", "--output-dir", str(out_dir), "--json"])
    assert code == 5, err
    assert "Traceback" not in err
    assert summary["halted"] is True and summary["halt_reason"] == "operator stop (SIGINT)"
    states = [r["state"] for r in recs]
    k = states.index("stopping")
    assert k >= 150 and all(s == "stopping" for s in states[k:])
    assert (out_dir / "execution.png").stat().st_size > 0


@pytest.mark.slow
def test_cradle_execute_sees_a_slide_without_a_jump_and_re_plans(turn_plan_file, tmp_path):
    """``cradle execute --json`` with a scenario file whose sheet's kinetic friction equals
    its static one and the friction 35 % of the planned: the slide is detected (the
    observer's slide test; before it, none of 30 seeded runs was, and the pose check
    stopped them at 57-63 mm, exit 5), the rest re-planned and completed, exit 0."""
    scenario = tmp_path / "slide.toml"
    scenario.write_text("[patient]\nmu_factor = 0.35\n\n[sheet]\nmu_kinetic_factor = 1.0\n")
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--scenario", str(scenario),
                                 "--json"])
    assert code == 0, err
    s = json.loads(out)
    assert s["slip_detected"] is True and s["outcome"] == "replanned" and s["replans"] == 1
    assert s["max_slip_mm"] < 20.0
    assert s["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.05)


@pytest.mark.parametrize("case", ["empty", "not a plan", "cannot be made"])
def test_demo_outputs_are_checked_before_the_planning(tmp_path, case):
    """Found by a hostile test: --output-dir "" wrote into the current folder, a plan.json
    there that is not a plan was replaced, and a folder that cannot be made failed only after
    the planning. Each is refused at once (exit 2), the file kept."""
    folder = {"empty": "", "not a plan": str(tmp_path), "cannot be made": str(tmp_path / "f" / "d")}[case]
    if case == "not a plan":
        (tmp_path / "plan.json").write_text("duration_h = 1\n")
    if case == "cannot be made":
        (tmp_path / "f").write_text("a file, not a folder")
    code, out, err = run_cradle(["demo", "--output-dir", folder])
    assert code == 2, err
    assert "planning" not in err and len(err.strip().splitlines()) == 1
    if case == "not a plan":
        assert (tmp_path / "plan.json").read_text() == "duration_h = 1\n"
        assert "--output-dir" in err


@pytest.mark.slow
def test_replay_says_when_a_log_was_cut(json_run, tmp_path):
    """Found by a hostile test: a run killed mid-turn (kill -9) left a log that cradle
    replay titled "completed". The run's own last record says ``run_ended``; a log that
    ends without it was cut, and replay says so."""
    _, _, _, log = json_run
    lines = log.read_text().splitlines()
    assert json.loads(lines[-1])["run_ended"] is True
    assert not any(json.loads(ln).get("run_ended") for ln in lines[:-1])
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[:300]) + "\n")
    code, out, err = run_cradle(["replay", str(cut), "-o", str(tmp_path / "cut.png")])
    assert code == 0, err
    assert "halted: the log ends at 3.00 s without the run's end" in out
    code, out, err = run_cradle(["replay", str(log), "-o", str(tmp_path / "whole.png")])
    assert code == 0 and "halted" not in out


def test_a_device_faults_figures_are_said_to_be_its_last_readings():
    """Found by a hostile test: a controller stalled mid-turn read as a plain halt, its
    "final error" of 16.5 mm from stale readings and no word of the bed's state. The text
    says where the figures come from and what to do; a plain halt reads as before."""
    from runtime.commands import _summary_text

    s = dict(halted=True, halt_reason="motors fault: motor controller on /dev/pts/3 "
             "unavailable: READ_SENSORS after 4 attempts: no answer within 0.02 s",
             outcome="stopped", final_error_mm=16.5, final_error_deg=22.3, max_slip_mm=None,
             limit_violations=0, ticks=300, tick_p50_ms=0.5, tick_p99_ms=0.9,
             realtime_factor=1.0)
    text = _summary_text(s)
    assert "from the plan's goal (from the last readings: the controller stopped" in text
    assert "cradle status for where the bed is" in text
    s["halt_reason"] = "motors fault: the controller refused SET_TARGETS: STOPPED"
    text = _summary_text(s)
    assert "the controller refused the bed's command" in text and "stopped answering" not in text
    s["halt_reason"] = "tracker fault: the tracker's line hung up"
    assert "tracker's last record before its fault" in _summary_text(s)
    s["halt_reason"] = "operator stop (SIGINT)"
    assert "last readings" not in _summary_text(s) and "last record" not in _summary_text(s)

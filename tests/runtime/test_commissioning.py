"""The commissioning commands (runtime.commissioning) against the emulated bed on real
pseudo-terminals with the real drivers: ``cradle status``, ``home``, ``jog``,
``clear-faults``, ``execute --dry-run`` and the confirmation before the serial bed moves."""

from __future__ import annotations

import io
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cradle_in_process import run_cradle

from planner.planfile import plan_objects
from runtime.commissioning import NotConfirmed, confirm
from runtime.drivers.motor_protocol import FaultBit

from bed_processes import (
    CRADLE,
    HOME_AT_THE_DEFAULT_START_RAD,
    PATIENT_FILE,
    kill_quietly,
    start_emulate,
    stop_emulate,
    write_homing,
)


@pytest.fixture
def config(tmp_path):
    """A cradle.toml whose log folder is in tmp_path (homing.json goes there), its current
    patient the default one (the serial bed is told who is on it)."""
    path = tmp_path / "cradle.toml"
    path.write_text(f'log_folder = "{tmp_path / "logs"}"\npatient = "{PATIENT_FILE}"\n')
    return path


@pytest.fixture
def homed_config(config, tmp_path):
    """:func:`config` with the rollers homed (``cradle home``'s record in its log folder):
    a commissioned bed (``cradle execute`` and ``cradle schedule`` refuse one never homed)."""
    write_homing(tmp_path / "logs")
    return config


def ports(emu):
    return ["--tracker", emu.tracker_path, "--motors", emu.motors_path]


def test_status_as_a_process_reports_joints_pose_and_no_faults(plan_doc, turn_plan_file):
    proc, tracker, motors = start_emulate("--plan", str(turn_plan_file))
    try:
        p = subprocess.run([CRADLE, "status", "--tracker", tracker, "--motors", motors,
                            "--json"], capture_output=True, text=True, timeout=30)
        assert p.returncode == 0, p.stderr
        d = json.loads(p.stdout)
        text = subprocess.run([CRADLE, "status", "--tracker", tracker, "--motors", motors],
                              capture_output=True, text=True, timeout=30)
        assert text.returncode == 0 and "joints [deg]" in text.stdout
    finally:
        stop_emulate(proc)
        kill_quietly(proc)
    assert d["controller_faults"] == [] and "ENABLED" not in d["controller_state"]
    # the version HELLO gave (it said "the controller reports no version": following the docs)
    assert d["motor_protocol_version"] == 2 and "roller torques measured" in d["motor_protocol"]
    assert "(protocol version 2)" in text.stdout
    assert set(d["joints_deg"]) == {"theta1", "theta2", "gamma1", "gamma2"}
    p0 = plan_doc["samples"]["p"][0]
    assert abs(d["pose"]["x_c_m"] - p0[0]) < 0.005 and abs(d["pose"]["y_c_m"] - p0[1]) < 0.005


def test_home_records_the_roller_zero_atomically(emulator, config, tmp_path):
    code, out, err = run_cradle(["--config", str(config), "home", *ports(emulator), "--json"])
    assert code == 0, err
    rec = json.loads((tmp_path / "logs" / "homing.json").read_text())
    q = emulator.snapshot()["q"]
    assert np.allclose(rec["roller_offset_rad"], q[2:], atol=1e-3)   # encoder resolution
    # what the other tests' bed is homed with (bed_processes.write_homing)
    assert np.allclose(rec["roller_offset_rad"], HOME_AT_THE_DEFAULT_START_RAD, atol=1e-4)
    assert not list((tmp_path / "logs").glob(".homing.json.*"))    # no temporary left
    code, out, err = run_cradle(["--config", str(config), "status", *ports(emulator), "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert abs(d["rollers_from_home_deg"]["gamma1"]) < 1e-2
    assert not emulator.controller.enabled       # nothing moved, the drives are off


def test_jog_moves_one_joint_and_nothing_else(emulator, config):
    q0 = np.array(emulator.snapshot()["q"])
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "2", "--json"])
    assert code == 0, err
    d = json.loads(out)
    q1 = np.array(emulator.snapshot()["q"])
    assert d["completed"] and abs(math.degrees(q1[0] - q0[0]) - 2.0) < 0.1
    assert d["moved_for_s"] == pytest.approx(d["duration_s"])
    assert np.allclose(q1[1:], q0[1:], atol=1e-3)
    assert emulator.controller.stats.watchdog_trips == 0
    assert not emulator.controller.enabled        # disabled at the end, brakes on


def test_jog_beyond_the_range_is_refused_before_anything_moves(emulator, config):
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta2", "--by-deg", "200"])
    assert code == 3 and "outside its range" in err and err.count("\n") == 1
    assert emulator.controller.stats.requests.get("SET_TARGETS", 0) == 0
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "gamma1", "--by-deg", "400"])
    assert code == 3 and "one turn" in err
    # a huge angle is named in a short line (it was 309 digits, 385 characters)
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "1e308"])
    assert code == 3 and "1e+308 deg" in err and len(err) < 200


def test_jog_stops_on_a_fault(emulator, config):
    """A fault latched mid-jog: SET_TARGETS refused, the jog stops (exit 5), naming it."""
    import threading

    threading.Timer(0.4, emulator.controller.inject_fault, (FaultBit.OVERCURRENT,)).start()
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "8", "--json"])
    assert code == 5, err
    d = json.loads(out)
    assert not d["completed"] and "FAULT" in d["halt_reason"]
    assert abs(d["q_end_deg"] - d["target_deg"]) > 0.5      # stopped short
    # how long it ran, not the profile's length (found by a hostile test)
    assert 0.3 < d["moved_for_s"] < d["duration_s"] - 0.3


def test_clear_faults_clears_a_stop_and_names_latched_faults(emulator, config):
    c = emulator.controller
    with c.lock:
        c._stopped = True
    code, out, err = run_cradle(["--config", str(config), "clear-faults", *ports(emulator), "--json"])
    assert code == 0, err
    assert json.loads(out)["cleared"] == ["STOPPED"] and not c.stopped and not c.enabled
    c.inject_fault(FaultBit.EMERGENCY_STOP)
    code, out, err = run_cradle(["--config", str(config), "clear-faults", *ports(emulator)])
    assert code == 3 and "EMERGENCY_STOP" in err and err.count("\n") == 1


def test_dry_run_reads_the_bed_and_drives_no_motor(emulator, homed_config, turn_plan_file):
    code, out, err = run_cradle(["--config", str(homed_config), "execute", str(turn_plan_file),
                                 *ports(emulator), "--dry-run", "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert d["verified"] and d["motors_driven"] is False and d["start_offset_mm"] < 5
    # weighed by the roller torques (the emulated controller measures them): the entered 75 kg
    assert d["mass_measured_kg"] == pytest.approx(75.0, rel=0.12)
    assert emulator.controller.stats.requests.get("SET_TARGETS", 0) == 0
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


@pytest.mark.parametrize("flag", ["--dry-run", "--yes"])
def test_a_scenario_for_the_serial_bed_is_refused_by_the_dry_run_as_by_the_run(
        emulator, config, turn_plan_file, tmp_path, flag):
    """Found by a hostile test: ``--dry-run`` with ``--scenario`` on the serial ports said it
    would execute (exit 0); the run itself refused it. Both refuse it now, exit 2."""
    scenario = tmp_path / "scenario.toml"
    scenario.write_text("[patient]\nmu_factor = 0.5\n")
    code, out, err = run_cradle(["--config", str(config), "execute", str(turn_plan_file),
                                 *ports(emulator), flag, "--scenario", str(scenario)])
    assert code == 2 and "is for the virtual bed" in err and err.count("\n") == 1
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


@pytest.mark.parametrize("command", [["execute", "PLAN", "--dry-run"],
                                     ["execute", "PLAN", "--yes"]])
def test_swapped_ports_are_refused_before_anything_moves(emulator, homed_config, turn_plan_file,
                                                         command):
    """``--tracker`` and ``--motors`` swapped: no controller answers on the tracker's port
    (before, exit 1, a code that means a numerical search, and no word of a swap); now one
    line naming the port and the swap, exit 2 like a port that cannot be opened, and the
    controller driven by nothing."""
    tracker, motors = emulator.tracker_path, emulator.motors_path
    argv = [str(turn_plan_file) if a == "PLAN" else a for a in command]
    code, out, err = run_cradle(["--config", str(homed_config), *argv, "--tracker", motors,
                                 "--motors", tracker])
    assert code == 2, err
    assert err.count("\n") == 1 and f"no motor controller answers on {tracker}" in err
    assert "swapped" in err
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0
    assert emulator.controller.stats.requests.get("SET_TARGETS", 0) == 0


def test_serial_execute_without_a_terminal_or_yes_is_refused(emulator, homed_config, turn_plan_file):
    code, out, err = run_cradle(["--config", str(homed_config), "execute", str(turn_plan_file),
                                 *ports(emulator)])
    assert code == 2 and "--yes" in err and err.count("\n") == 1
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


class _Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("answer, ok", [("y\n", True), ("yes\n", True), ("\n", False),
                                        ("n\n", False)])
def test_confirmation_on_a_terminal(plan_doc, answer, ok):
    out = io.StringIO()
    args = type("A", (), {"yes": False})()
    if ok:
        confirm(plan_doc, "plan.json", args, stdin=_Tty(answer), out=out)
    else:
        with pytest.raises(NotConfirmed):
            confirm(plan_doc, "plan.json", args, stdin=_Tty(answer), out=out)
    assert "Proceed? [y/N]" in out.getvalue() and "VALID" in out.getvalue()


def test_the_question_and_the_dry_run_show_the_replays_figures_not_the_files(
        plan_doc, turn_plan_file, tmp_path):
    """Found by a hostile test: a plan whose summary was edited (duration 60 s, no-slip
    margin with FoS 0.5) and given a new checksum was shown so before the serial bed moved
    and by ``--dry-run``: the operator confirmed on figures nobody had checked. Now both show
    the replay's margin and the samples' duration; the file's are not read."""
    from planner import planfile
    from runtime.supervisor import verified_figures

    doc = json.loads(turn_plan_file.read_text())
    doc["summary"].update(duration_s=60.0, min_margin_with_fos=0.5)
    doc["sha256"] = planfile.content_hash(doc)
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(doc))
    true = verified_figures(plan_doc)
    assert true["duration_s"] == pytest.approx(plan_doc["samples"]["t"][-1])
    assert 0.0 <= true["min_margin_with_fos"] < 0.1
    shown = (f"duration {true['duration_s']:.2f} s, no-slip margin with FoS "
             f"{true['min_margin_with_fos']:.3f}")
    out = io.StringIO()
    confirm(planfile.load(edited), "edited.json", type("A", (), {"yes": False})(),
            stdin=_Tty("y"), out=out)
    assert shown in out.getvalue() and "60.00" not in out.getvalue()
    assert "0.500" not in out.getvalue()
    code, stdout, err = run_cradle(["execute", str(edited), "--dry-run", "--json",
                                    "--patient", PATIENT_FILE])
    assert code == 0, err
    d = json.loads(stdout)
    assert shown in d["plan_summary"] and "60.00" not in d["plan_summary"]


@pytest.mark.slow
def test_serial_execution_logs_and_audits_by_default(emulator, turn_plan_file, tmp_path):
    """No --log and no log_folder: the run's log and one audit line go to
    $XDG_STATE_HOME/cradle/logs (who, which plan and its sha256, when, outcome)."""
    import hashlib
    import os

    code, out, err = run_cradle(["execute", str(turn_plan_file), *ports(emulator), "--yes",
                                 "--json", "--patient", PATIENT_FILE])
    assert code == 0, err
    folder = Path(os.environ["XDG_STATE_HOME"]) / "cradle" / "logs"
    lines = (folder / "audit.jsonl").read_text().splitlines()
    # a line before the drives are enabled (a killed run leaves it: a hostile test), one
    # at the end, both naming the same log by its full path
    assert len(lines) == 2
    started, rec = json.loads(lines[0]), json.loads(lines[1])
    assert started["outcome"] == "started" and started["log"] == rec["log"]
    assert rec["outcome"] == "completed" and rec["halt_reason"] is None and rec["user"]
    assert rec["plan_sha256"] == hashlib.sha256(turn_plan_file.read_bytes()).hexdigest()
    assert Path(rec["log"]).parent == folder and Path(rec["log"]).stat().st_size > 0


def test_errors_are_one_json_line_with_json(tmp_path):
    code, out, err = run_cradle(["execute", str(tmp_path / "missing.json"), "--json"])
    assert code == 2 and err.count("\n") == 1
    d = json.loads(err)
    assert d["exit_code"] == 2 and "missing.json" in d["error"]


# ------------------------------------------------------------------ found by a hostile test
def test_jog_keeps_the_rollers_within_the_configured_sheet(emulator, tmp_path):
    """A bed configured with less sheet than the nominal: jog_target took the nominal four
    turns (found by a hostile test: with two, three jogs of 300 degrees left a roller 900
    degrees from home). Here 400 degrees of sheet, one turn of which stays: 40 to jog."""
    cfg = tmp_path / "cradle.toml"
    cfg.write_text(f'log_folder = "{tmp_path / "logs"}"\n[bed]\nsheet_wrap_deg = 400\n')
    assert run_cradle(["--config", str(cfg), "home", *ports(emulator)])[0] == 0
    code, out, err = run_cradle(["--config", str(cfg), "jog", *ports(emulator), "--joint", "gamma1",
                                 "--by-deg", "30"])
    assert code == 0, err
    code, out, err = run_cradle(["--config", str(cfg), "jog", *ports(emulator), "--joint", "gamma1",
                                 "--by-deg", "30"])
    assert code == 3 and "beyond the +-40 deg of sheet" in err


def test_a_roller_that_was_never_homed_is_not_jogged(emulator, config):
    """Found by an audit: a roller that was never homed jogged one turn at a time with no
    overall limit (how much sheet is on it is not known). Refused before anything moves,
    exit 3; the arms, absolute, still jog; once homed, the roller jogs."""
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "gamma2", "--by-deg", "10"])
    assert code == 3 and "gamma2 is not homed" in err and "cradle home" in err
    assert err.count("\n") == 1
    assert emulator.controller.stats.requests.get("SET_TARGETS", 0) == 0
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0
    assert run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint", "theta1",
                       "--by-deg", "1"])[0] == 0
    assert run_cradle(["--config", str(config), "home", *ports(emulator)])[0] == 0
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "gamma2", "--by-deg", "10", "--json"])
    assert code == 0, err
    assert json.loads(out)["completed"]


def test_a_port_given_twice_is_named_where_it_came_from(emulator, tmp_path, turn_plan_file):
    """Found by a hostile test: ``--tracker X`` with X the configured motors port was told
    "invalid --motors = X", an option not given. Each port is named by its source."""
    cfg = tmp_path / "cradle.toml"
    cfg.write_text(f'log_folder = "{tmp_path / "logs"}"\npatient = "{PATIENT_FILE}"\n'
                   f'[serial]\ntracker = "{emulator.tracker_path}"\n'
                   f'motors = "{emulator.motors_path}"\n')
    for command in (["status"], ["execute", str(turn_plan_file), "--dry-run"]):
        code, out, err = run_cradle(["--config", str(cfg), *command, "--tracker",
                                     emulator.motors_path])
        assert code == 2 and err.count("\n") == 1, err
        assert f"invalid [serial] motors in {cfg}" in err and "(--tracker = " in err
        assert "invalid --motors" not in err
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_jog_with_a_fault_latched_is_refused_up_front(emulator, config):
    emulator.controller.inject_fault(FaultBit.OVERCURRENT)
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "2"])
    assert code == 3 and "OVERCURRENT" in err and "clear them at the controller" in err
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_execute_with_a_fault_latched_is_refused_up_front(emulator, turn_plan_file, homed_config,
                                                          tmp_path):
    """An OVERCURRENT fault latched: ``execute --yes`` went on to the controller's ENABLE,
    which refused it, and the run ended as a halt (exit 5). It is refused before the drives
    are enabled now, like home and jog: exit 3, the fault named, the audit line says so."""
    emulator.controller.inject_fault(FaultBit.OVERCURRENT)
    code, out, err = run_cradle(["--config", str(homed_config), "execute", str(turn_plan_file),
                                 *ports(emulator), "--yes", "--log", str(tmp_path / "run.jsonl")])
    assert code == 3, err
    assert "OVERCURRENT" in err and "clear them at the controller" in err
    assert len(err.strip().splitlines()) <= 2      # the message and its hint
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0
    audit = [json.loads(line) for line in (tmp_path / "logs" / "audit.jsonl").read_text()
             .splitlines()]
    assert audit[-1]["outcome"] == "error" and "OVERCURRENT" in audit[-1]["halt_reason"]


def test_home_with_a_fault_latched_records_no_zero(emulator, config, tmp_path):
    """An ENCODER fault latched: home wrote homing.json from the faulty angles, exit 0."""
    emulator.controller.inject_fault(FaultBit.ENCODER)
    code, out, err = run_cradle(["--config", str(config), "home", *ports(emulator)])
    assert code == 3 and "ENCODER" in err and "no zero recorded" in err
    assert not (tmp_path / "logs" / "homing.json").exists()


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGTSTP"])   # SIGHUP and SIGINT: the same handler
def test_a_signal_during_a_jog_is_the_operators_stop(turn_plan_file, tmp_path, sig):
    """SIGTERM and SIGHUP killed a jog at once with the drives enabled, Ctrl-Z suspended it
    mid-motion holding the ports, SIGINT ended it as 'interrupted' (exit 130): each is now
    the operator's stop, the joint held short of its target, exit 5, the drives disabled."""
    import os
    import signal
    import time

    emu, tracker, motors = start_emulate("--plan", str(turn_plan_file))
    cfg = tmp_path / "cradle.toml"
    cfg.write_text(f'log_folder = "{tmp_path / "logs"}"\n')
    try:
        proc = subprocess.Popen([CRADLE, "--config", str(cfg), "jog", "--tracker", tracker,
                                 "--motors", motors, "--joint", "theta1", "--by-deg", "10"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        end = time.monotonic() + 60
        assert proc.stderr is not None
        while time.monotonic() < end:          # the jog has begun to move
            line = proc.stderr.readline()
            if "jog theta1 by" in line or not line:
                break
        time.sleep(0.8)
        os.kill(proc.pid, getattr(signal, sig))
        out, err = proc.communicate(timeout=30)
        status = subprocess.run([CRADLE, "--config", str(cfg), "status", "--tracker", tracker,
                                 "--motors", motors, "--json"], capture_output=True, text=True,
                                timeout=30)
    finally:
        kill_quietly(proc)
        stop_emulate(emu)
        kill_quietly(emu)
    assert proc.returncode == 5, (out, err)
    assert f"STOPPED (operator stop ({sig}))" in out
    import re

    end, target = (float(v) for v in re.search(r"-> (\S+) deg \(target (\S+) deg", out).groups())
    assert abs(end - target) > 1.0          # held short of the target
    assert status.returncode == 0, status.stderr
    assert "ENABLED" not in json.loads(status.stdout)["controller_state"]


def test_a_plan_for_another_bed_is_refused_on_the_serial_bed(emulator, tmp_path,
                                                              turn_plan_file):
    """A [bed] of other arms and pivots: the nominal bed's plan was dry-run (exit 0) and
    executed with --yes (exit 0, 'completed'). Refused, exit 4, before anything moves,
    naming what differs. (Found then without a patient configured; the serial bed now
    refuses to run without one, exit 2: tests/runtime/test_config.py.)"""
    cfg = tmp_path / "cradle.toml"
    cfg.write_text(f'log_folder = "{tmp_path / "logs"}"\npatient = "{PATIENT_FILE}"\n'
                   '[bed]\narm1 = 0.7\narm2 = 0.7\npivot1 = [-0.6, 0.3]\npivot2 = [0.6, 0.3]\n')
    for extra in (["--dry-run"], ["--yes"]):
        code, out, err = run_cradle(["--config", str(cfg), "execute", str(turn_plan_file),
                                     *ports(emulator), *extra])
        assert code == 4, err
        assert "another patient or bed" in err and "arm1 plan 0.6, this bed 0.7" in err
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_configured_ports_without_device_serial_warn_that_the_bed_is_virtual(tmp_path,
                                                                            turn_plan_file):
    """Found by a hostile test: with the ports in cradle.toml, the dry run and the execution
    that docs/hardware.md's steps showed ran on the virtual bed without a word, exit 0,
    while nobody was turned. They still run there (the virtual bed is the default), and
    say so."""
    cfg = tmp_path / "cradle.toml"
    cfg.write_text('[serial]\ntracker = "/dev/ttyNONE0"\nmotors = "/dev/ttyNONE1"\n')
    code, out, err = run_cradle(["--config", str(cfg), "execute", str(turn_plan_file), "--dry-run"])
    assert code == 0, err
    assert "on the VIRTUAL bed" in err and "/dev/ttyNONE0" in err
    assert "virtual (sim) bed, no device read" in out


class _CtrlCThenYes(_Tty):
    """A terminal at which the operator presses Ctrl-C, then types y."""

    def readline(self):
        import signal

        signal.raise_signal(signal.SIGINT)
        return "y\n"


def test_ctrl_c_at_the_question_is_a_no_at_once(plan_doc):
    """Under the operator's stop handler (as in cradle execute), a Ctrl-C at Proceed? printed
    "stopping the bed" and the question waited on; a y typed then enabled the drives."""
    from runtime.operator_stop import OperatorStop

    args = type("A", (), {"yes": False})()
    with OperatorStop() as operator:
        with pytest.raises(NotConfirmed, match="SIGINT at the question: nothing moved"):
            confirm(plan_doc, "plan.json", args, stdin=_CtrlCThenYes(""), out=io.StringIO())
        assert operator.reason is None       # the question took it, not the stop handler


class _CtrlCWhenAsked(io.StringIO):
    """An output on which the question's ``Proceed?`` is the moment a SIGINT comes."""

    def write(self, text):
        import signal

        n = super().write(text)
        if "Proceed?" in text:
            signal.raise_signal(signal.SIGINT)
        return n


def test_ctrl_c_as_the_question_appears_is_a_no(plan_doc):
    """Found by a second hostile test: a SIGINT sent as soon as ``Proceed?`` appeared went to
    the operator's stop handler in 3 of 5 tries (the question's own refusal was put in place
    only after it was printed); the question then waited and a y enabled the drives."""
    from runtime.operator_stop import OperatorStop

    args = type("A", (), {"yes": False})()
    with OperatorStop() as operator:
        with pytest.raises(NotConfirmed, match="SIGINT at the question: nothing moved"):
            confirm(plan_doc, "plan.json", args, stdin=_Tty("y\n"), out=_CtrlCWhenAsked())
        assert operator.reason is None


def test_a_stop_asked_for_before_the_question_moves_nothing(emulator, turn_plan_file,
                                                            monkeypatch, tmp_path):
    """A Ctrl-C while ``cradle execute`` prepared the re-plan's NLPs, before the question:
    the operator's stop was recorded, the question was asked anyway (here --yes) and the
    drives were enabled for the stop's ticks. Now a "no": exit 2, no ENABLE, no log."""
    import signal

    from runtime import replan

    real = replan.compile_ahead

    def compile_then_ctrl_c(*a, **k):       # the signal at that moment, then as before
        out = real(*a, **k)
        signal.raise_signal(signal.SIGINT)
        return out

    monkeypatch.setattr(replan, "compile_ahead", compile_then_ctrl_c)
    log = tmp_path / "run.jsonl"
    code, out, err = run_cradle(["execute", str(turn_plan_file), *ports(emulator), "--yes",
                                 "--log", str(log), "--patient", PATIENT_FILE])
    assert code == 130, err
    assert "operator stop (SIGINT) before the motion: nothing moved" in err
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0
    assert not log.exists() or log.stat().st_size == 0


def test_a_jog_that_moves_the_patient_too_far_is_stopped(emulator, config):
    """Found by an audit: three homed roller jogs of -360 deg lowered the patient's centre
    by 26 cm with no word. The tracker watches the patient during a jog: a small jog
    completes and says how far they moved; one that moves them more than 50 mm (or turns
    them more than 10 deg) stops there, naming it, exit 5."""
    from runtime.commissioning import JOG_BODY_MOTION_M

    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "2", "--json"])
    assert code == 0, err
    small = json.loads(out)
    assert small["completed"] and 1.0 < small["patient_moved_mm"] < 20.0
    assert run_cradle(["--config", str(config), "home", *ports(emulator)])[0] == 0
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "gamma1", "--by-deg", "-300", "--json"])
    assert code == 5, err
    d = json.loads(out)
    assert not d["completed"] and "the patient moved" in d["halt_reason"]
    assert "move a patient with a planned task" in d["halt_reason"]
    assert 1e3 * JOG_BODY_MOTION_M < d["patient_moved_mm"] < 1e3 * JOG_BODY_MOTION_M + 10.0
    assert -300.0 < d["q_end_deg"] - d["q_start_deg"] < -60.0    # stopped well short
    assert emulator.controller.stats.watchdog_trips == 0


def test_a_jog_whose_tracker_does_not_answer_goes_on_unwatched_and_says_so(emulator, config):
    """The tracker powered off (the emulated bird mute): the jog waits 0.3 s for a record,
    then moves unwatched (commissioning before the tracker is set up) and says so; the
    JSON's patient_moved_mm is null."""
    emulator.tracker.mute = True
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "2"])
    assert code == 0, err
    assert "the patient is not watched during the jog" in err
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "-2", "--json"])
    assert code == 0 and json.loads(out)["patient_moved_mm"] is None


def test_a_tracker_that_falls_silent_mid_jog_stops_it(emulator, config):
    """The patient is watched from the jog's start: the tracker silent 0.4 s into an 8 deg
    jog (1.8 s) stops it within the tracker's timeout, naming it, exit 5."""
    import threading

    threading.Timer(0.4, setattr, (emulator.tracker, "mute", True)).start()
    code, out, err = run_cradle(["--config", str(config), "jog", *ports(emulator), "--joint",
                                 "theta1", "--by-deg", "8", "--json"])
    assert code == 5, err
    d = json.loads(out)
    assert not d["completed"] and d["halt_reason"] == "tracker stale during the jog (the patient is watched)"
    assert abs(d["q_end_deg"] - d["target_deg"]) > 1.0      # stopped short


def test_the_dry_run_measures_where_the_weight_lies_as_the_run_does(homed_config, turn_plan_file,
                                                                    plan_doc, sim_model,
                                                                    sim_forward):
    """``cradle execute --dry-run`` on the serial bed checks the weight at rest as the run
    would before its first tick (runtime.weight_check): a patient lying as planned is
    measured there and passes; one whose centre of mass is 2 cm towards the bed's right is
    refused, exit 4, naming the offset, and no motor was driven."""
    import dataclasses

    from runtime.emulate import BedEmulator
    from runtime.sim.scenario import Scenario

    patient, bed, limits = plan_objects(plan_doc)
    for com, code_expected in (((0.0, 0.0), 0), ((0.02, 0.0), 4)):
        sc = dataclasses.replace(Scenario(), com_offset=com)
        emu = BedEmulator(scenario=sc, patient=patient, bed=bed, limits=limits,
                          model=sim_model, forward=sim_forward,
                          p_start=plan_doc["samples"]["p"][0]).start()
        try:
            code, out, err = run_cradle(["--config", str(homed_config), "execute", str(turn_plan_file),
                                         *ports(emu), "--dry-run", "--json"])
        finally:
            emu.stop()
        assert code == code_expected, err
        assert emu.controller.stats.requests.get("ENABLE", 0) == 0
        if code == 0:
            d = json.loads(out)
            assert abs(d["weight_offset_cm"]) < 0.1 and d["weight_fos"] > 1.45
        else:
            e = json.loads(err)
            assert "weight lies" in e["error"]
            assert e["weight_offset_cm"] == pytest.approx(2.0, abs=0.1)


@pytest.mark.parametrize("record", [
    '{"roller_offset_rad": [true, 0]}', '{"roller_offset_rad": ["0", 0]}',
    '{"roller_offset_rad": [1e300, 0]}', '{"roller_offset_rad": [0.1]}', '[1, 2]', '{}'])
def test_a_homing_record_holds_two_plausible_numbers(config, tmp_path, record):
    """Found by a hostile test: ``true`` in homing.json was read as an offset of 1 rad (and
    a roller jogged with it), ``"0"`` as 0, 1e300 taken (status printed a 300-digit angle),
    and a list for the record gave a raw Python message. Each is refused, naming the file
    and what to do."""
    from planner.errors import DataError
    from runtime.commissioning import read_homing
    from runtime.config import BedConfig

    cfg = BedConfig.load(config)
    (tmp_path / "logs").mkdir(exist_ok=True)
    (tmp_path / "logs" / "homing.json").write_text(record)
    with pytest.raises(DataError, match="is not a homing record") as info:
        read_homing(cfg)
    assert "cradle home" in info.value.hint and "list indices" not in info.value.message
    (tmp_path / "logs" / "homing.json").write_text('{"roller_offset_rad": [0.25, -2]}')
    assert read_homing(cfg)["roller_offset_rad"] == [0.25, -2.0]


@pytest.mark.slow
def test_after_a_jog_a_plan_starts_from_what_the_bed_measures(emulator, homed_config, tmp_path):
    """Found by following the docs: after a stop for a device fault (its log ends without
    fresh joints) or after a jog (which writes no log) no command planned from where the
    patient lay; a plan from the nominal start was refused at the 10 mm start check (a
    3-degree arm jog moved the patient 23 mm), and the patient had to be jogged back by
    hand. ``cradle plan --from-bed`` starts from the bed's tracker and encoders, at rest,
    without enabling the drives: its plan's start is where the dry run measures the
    patient. Without a patient it is refused (exit 2), as on the serial bed everywhere."""
    code, out, err = run_cradle(["--config", str(homed_config), "jog", *ports(emulator), "--joint",
                                 "theta2", "--by-deg", "3", "--json"])
    assert code == 0, err
    plan = tmp_path / "from-bed.json"
    code, out, err = run_cradle(["--config", str(homed_config), "plan", "turn", "--from-bed",
                                 *ports(emulator), "--knots", "40", "-o", str(plan), "--json"])
    assert code == 0, err
    assert not emulator.controller.enabled
    code, out, err = run_cradle(["--config", str(homed_config), "execute", str(plan),
                                 *ports(emulator), "--dry-run", "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert d["start_offset_mm"] < 1.0 and d["start_offset_deg"] < 0.1
    bare = tmp_path / "bare.toml"
    bare.write_text(f'log_folder = "{tmp_path / "logs"}"\n')
    code, out, err = run_cradle(["--config", str(bare), "plan", "turn", "--from-bed",
                                 *ports(emulator), "-o", str(tmp_path / "x.json")])
    assert code == 2 and "needs to know who is on it" in err
    code, out, err = run_cradle(["--config", str(homed_config), "plan", "turn", "--tracker",
                                 emulator.tracker_path, "-o", str(tmp_path / "y.json")])
    assert code == 2 and "only with --from-bed" in err


def test_execute_judges_the_sheet_on_the_rollers_from_home(emulator, config, turn_plan_file,
                                                          tmp_path):
    """Through the emulated serial bed with the real drivers: after ``cradle home`` the
    dry run reports the turns on the rollers; with a record that says roller 1 has been
    unwound 3.3 turns since (as after repeated transfers), the dry run and the run itself
    refuse the plan, exit 4, one line naming roller 1, and no motor is enabled."""
    plan = str(turn_plan_file)
    assert run_cradle(["--config", str(config), "home", *ports(emulator)])[0] == 0
    code, out, err = run_cradle(["--config", str(config), "execute", plan, *ports(emulator),
                                 "--dry-run", "--json"])
    assert code == 0, err
    w = json.loads(out)["sheet_on_rollers_turns"]
    assert w["now"] == pytest.approx([4.23, 4.23], abs=0.01)
    assert 1.0 < min(w["least"]) <= min(w["now"])
    home = json.loads((tmp_path / "logs" / "homing.json").read_text())["roller_offset_rad"]
    write_homing(tmp_path / "logs", [home[0] + 3.3 * 2 * math.pi, home[1]])
    for flag in ("--dry-run", "--yes"):
        code, out, err = run_cradle(["--config", str(config), "execute", plan, *ports(emulator),
                                     flag, "--json"])
        assert code == 4 and out == "" and err.count("\n") == 1, (flag, err)
        d = json.loads(err)
        assert "roller 1 holds 0.93 turns" in d["error"] and "cradle home" in d["error"]
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_a_broken_homing_record_refuses_execute_before_the_question(emulator, config,
                                                                    turn_plan_file, tmp_path):
    """A homing.json that is not a record: ``cradle execute`` on the serial bed is refused
    (exit 2, one line naming the file) before it asks, audits a start or enables a drive
    (it was read only once the run had begun, after the audit's "started")."""
    write_homing(tmp_path / "logs", [0.0, 0.0])
    (tmp_path / "logs" / "homing.json").write_text("[1, 2]")
    code, out, err = run_cradle(["--config", str(config), "execute", str(turn_plan_file),
                                 *ports(emulator), "--yes", "--json"])
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert "is not a homing record" in json.loads(err)["error"]
    assert not (tmp_path / "logs" / "audit.jsonl").exists()
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_a_bed_never_homed_is_refused_unless_told(emulator, config, turn_plan_file, tmp_path):
    """Without ``cradle home``'s record how much sheet is on each roller is not known, and
    neither the plan's limit on it nor the executor's check from home can be judged: before,
    ``cradle execute`` said so and moved. Now ``cradle execute`` (the run and its dry run)
    and ``cradle schedule`` on the serial bed are refused, exit 4, one line naming the
    missing homing and ``cradle home``, before the question, the audit or any drive;
    ``--rollers-not-homed`` runs them as before, saying the sheet on the rollers is not
    known."""
    plan = str(turn_plan_file)
    schedule = tmp_path / "s.toml"
    schedule.write_text('duration_h = 1\n[[step]]\nposition = "left"\nangle_deg = 20\n'
                        'dwell_min = 30\n')
    for argv in (["execute", plan, "--yes"], ["execute", plan, "--dry-run"],
                 ["schedule", str(schedule), "--yes"]):
        code, out, err = run_cradle(["--config", str(config), *argv, *ports(emulator),
                                     "--json"])
        assert code == 4 and out == "" and err.count("\n") == 1, (argv, err)
        msg = json.loads(err)["error"]
        assert "never homed" in msg and "cradle home" in msg and "--rollers-not-homed" in msg
    assert not (tmp_path / "logs" / "audit.jsonl").exists()
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0
    code, out, err = run_cradle(["--config", str(config), "execute", plan, *ports(emulator),
                                 "--dry-run", "--rollers-not-homed"])
    assert code == 0 and "never homed" in out, (out, err)
    code, out, err = run_cradle(["--config", str(config), "execute", plan, *ports(emulator),
                                 "--dry-run", "--rollers-not-homed", "--json"])
    assert code == 0 and json.loads(out)["sheet_on_rollers_turns"] is None, err

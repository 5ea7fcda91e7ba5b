"""``cradle schedule`` on the serial bed: against the emulated bed on real pseudo-terminals
(``cradle emulate`` and ``cradle schedule`` as processes, the real drivers):
the programme's first turn in real time, the operator's stop during the dwell, the default
logs and the audit line; and the refusals before anything moves (a missing port, a time
scale, no confirmation)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from cradle_in_process import run_cradle

from planner import planfile
from planner.planfile import plan_objects
from runtime.schedule import SerialSession

from bed_processes import (
    CRADLE,
    PATIENT_FILE,
    final_state,
    kill_quietly,
    read_log,
    start_emulate,
    stop_emulate,
)

TURN_DEG = 10.0
"""The programme's turn in the end-to-end test: what it checks (the turn through the ports
ends at the plan's goal, the dwell, the stop in it, the records) does not depend on the
angle; 10 degrees takes less real time than the default 30."""

SCHEDULE = f'''duration_h = 1
[[step]]
position = "left"
angle_deg = {TURN_DEG:g}
dwell_min = 30
'''


@pytest.fixture
def schedule_file(tmp_path):
    path = tmp_path / "ward.toml"
    path.write_text(SCHEDULE)
    return path


@pytest.mark.parametrize("extra, word", [
    pytest.param(["--tracker", "/dev/null"], "--motors", id="no-motors"),
    pytest.param(["--device", "serial"], "--tracker", id="no-ports"),
    pytest.param(["--tracker", "/dev/null", "--motors", "/dev/null", "--time-scale", "600",
                  "--yes"], "--time-scale", id="time-scale"),
    pytest.param(["--tracker", "/dev/null", "--motors", "/dev/null", "--scenario", "s.toml",
                  "--yes"], "--scenario", id="scenario"),
    pytest.param(["--tracker", "/dev/null", "--motors", "/dev/null"], "--yes", id="unconfirmed"),
])
def test_serial_schedule_refusals_before_anything_moves(schedule_file, tmp_path, extra, word):
    """Each is one line naming the option, exit 2, and nothing written (no log folder: the
    state folder holds only the homing record the tests' bed starts with)."""
    code, out, err = run_cradle(["schedule", str(schedule_file), "--patient", PATIENT_FILE,
                                 *extra])
    assert code == 2, (out, err)
    assert out == "" and err.count("\n") == 1 and word in err
    state = Path(os.environ["XDG_STATE_HOME"]) / "cradle"
    assert sorted(str(p.relative_to(state)) for p in state.rglob("*")) == ["logs",
                                                                          "logs/homing.json"]


def test_the_dwell_watches_without_enabling_the_drives(emulator, plan_doc):
    """:class:`SerialSession` between motions: the measured centre is the emulator's true
    one (noise-free tracker: to 0.1 mm), passing time reads the tracker and ends within
    its poll of a stop request, and the drives are never enabled (no watchdog runs)."""
    emu = emulator
    b = plan_objects(plan_doc)[0].b
    session = SerialSession(emu.tracker_path, emu.motors_path, (0.0, b))
    try:
        pose = session.measure()
        assert pose is not None
        assert 1e3 * abs(pose[0] - emu.p_true[0]) < 0.1 and 1e3 * abs(pose[1] - emu.p_true[1]) < 0.1
        t0 = session.now()
        session.pass_time(t0 + 0.5, lambda: False)
        assert 0.5 <= session.now() - t0 < 0.8
        t0 = session.now()
        session.pass_time(t0 + 30.0, lambda: session.now() - t0 > 0.3)
        assert session.now() - t0 < 0.3 + SerialSession.POLL_S + 0.2
    finally:
        session.close()


def test_a_dwell_watch_never_takes_a_silent_trackers_last_record(emulator, plan_doc):
    """Found by a hostile test: with the tracker silent after the turn (its line up, no
    record), every watch of the dwell read the turn's last record, and a patient who had
    drifted 4 cm and rolled from 20 to 9 deg was reported as held, the schedule completed.
    A record older than :attr:`SerialSession.STALE_RECORD_S` is now no measurement: the
    watch waits for a newer one and then says the tracker has fallen silent."""
    from planner.errors import CradleError

    emu = emulator
    session = SerialSession(emu.tracker_path, emu.motors_path, (0.0, plan_objects(plan_doc)[0].b))
    try:
        assert session.measure() is not None
        emu.tracker.mute = True           # the bird sends nothing more
        time.sleep(SerialSession.STALE_RECORD_S + 0.1)
        t0 = session.now()
        with pytest.raises(CradleError, match="fallen silent") as info:
            session.measure()
        assert session.now() - t0 >= SerialSession.FIRST_RECORD_S - 0.05   # it waited
        assert "s old" in info.value.message and "cradle status" in info.value.hint
        emu.tracker.mute = False
        assert session.measure() is not None        # a record again: measured again
    finally:
        session.close()
    assert emu.controller.stats.requests.get("ENABLE", 0) == 0
    assert not emu.controller.watchdog_tripped


def test_a_programme_that_cannot_see_the_patient_at_its_start_moves_nothing(emulator,
                                                                          schedule_file):
    """The tracker silent from the start: where the patient lies cannot be measured, so the
    programme does not begin (exit 5, one line saying so and what to check; as the start's
    measurement was first written, a plain error, exit 1, a code the CLI does not document),
    no drive enabled."""
    emulator.tracker.mute = True
    code, out, err = run_cradle(["schedule", str(schedule_file), "--tracker",
                                 emulator.tracker_path, "--motors", emulator.motors_path,
                                 "--yes", "--patient", PATIENT_FILE, "--json"])
    assert code == 5 and out == "" and err.count("\n") == 1, (code, err)
    msg = json.loads(err)["error"]
    assert "could not be measured at the programme's start, nothing has moved" in msg
    assert "no tracker record" in msg and "check the tracker" in msg
    assert emulator.controller.stats.requests.get("ENABLE", 0) == 0


def test_a_resumed_programme_on_the_serial_bed_goes_on_at_the_wall_clocks_step(emulator,
                                                                              plan_doc,
                                                                              planner,
                                                                              tmp_path):
    """On the serial bed programme time is the wall clock since the programme's first start,
    taken when the programme begins, not when the resume point was read (the planning and
    the question take their time): a point read 30 s into a programme that began 100 s ago
    goes on at step 2 (its step 1 has less than a minute left), turning the patient left."""
    from runtime.schedule import ResumePoint, Schedule, ScheduleRunner, Step

    programme = Schedule((Step("supine", math.radians(30), 120.0),
                          Step("left", math.radians(TURN_DEG), 120.0)), 600.0)
    stale = ResumePoint(step=0, due_s=0.0, elapsed_s=30.0, start_wall=time.time() - 100.0,
                        log=str(tmp_path / "old" / "schedule.jsonl"))
    session = SerialSession(emulator.tracker_path, emulator.motors_path,
                            (0.0, plan_objects(plan_doc)[0].b))
    runner = ScheduleRunner(programme, time_scale=1.0, log_dir=tmp_path, planner=planner,
                            session=session, resume=stale)

    def progress(message: str) -> None:
        if "resumed)" in message:
            runner.request_stop("operator stop (test)")

    runner.progress = progress
    report = runner.run()
    assert report.resumed_at_step == 2 and not report.halted, report.halt_reason
    assert [e["task"] for e in report.events] == ["turn"] and report.overdue == 0
    head = read_log(tmp_path / "schedule.jsonl")[0]
    assert head["resumed_from"]["step"] == 1 and 100.0 < 3600 * head["t_h"] < 130.0
    assert head["programme_start_wall"] == stale.start_wall


@pytest.mark.slow
def test_serial_schedule_turns_then_stops_on_sigint_in_the_dwell(schedule_file):
    """``cradle schedule --tracker --motors --yes`` on the emulated bed: plans the left turn,
    executes it through the ports (the patient ends within 3 mm and 1 deg of the plan's
    goal), holds for the dwell with the drives disabled (no watchdog trip while nobody
    commands), and SIGINT in the dwell ends it at once: exit 5, the reason in the report,
    the schedule's log and the audit line; the plan, the run's log and the schedule's log
    in a new folder of the state folder."""
    emu, tracker, motors = start_emulate()     # the patient level at the default turn's start
    proc = subprocess.Popen([CRADLE, "schedule", str(schedule_file), "--tracker", tracker,
                             "--motors", motors, "--yes", "--patient", PATIENT_FILE],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        end = time.monotonic() + 120
        dwell = f"left {TURN_DEG:g} deg for 30 min"
        while time.monotonic() < end:       # progress is on stderr: wait for the dwell
            line = proc.stderr.readline()
            lines.append(line)
            if dwell in line or not line:
                break
        assert dwell in lines[-1], "".join(lines)
        time.sleep(1.0)
        t_sig = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        t_exit = time.monotonic() - t_sig
        ecode, _, eout, eerr = stop_emulate(emu)
    finally:
        kill_quietly(proc)
        kill_quietly(emu)
    assert ecode == 0, eerr
    state = final_state(eout)
    assert proc.returncode == 5, (out, err)
    assert "stopped: operator stop (SIGINT)" in out and "on the serial bed" in out
    assert "1 of 1 turns done" in out and "max slip not measured on the real bed" in out
    assert t_exit < 5.0                       # a dwell ends at once (within the 0.2 s poll)
    # the records: one audit line naming the schedule, the logs in their own folder
    folder = Path(os.environ["XDG_STATE_HOME"]) / "cradle" / "logs"
    audit = [json.loads(x) for x in (folder / "audit.jsonl").read_text().splitlines()]
    assert len(audit) == 2 and audit[0]["outcome"] == "started"   # before anything moved
    rec = audit[1]
    assert rec["command"] == "schedule" and rec["outcome"] == "stopped"
    assert rec["halt_reason"] == "operator stop (SIGINT)" and rec["plan"] == str(schedule_file)
    logs = Path(rec["log"]).parent
    assert logs.parent == folder and logs.name.startswith("ward-")
    # the turn and its return planned before anything moved; only the turn run
    assert sorted(p.name for p in logs.iterdir()) == ["plan_00.json", "plan_01.json",
                                                      "run_000.jsonl", "schedule.jsonl"]
    goal = planfile.load(logs / "plan_00.json")["samples"]["p"][-1]
    p = state["p_true"]
    assert 1e3 * math.hypot(p[0] - goal[0], p[1] - goal[1]) < 3.0
    assert math.degrees(abs(p[2] - goal[2])) < 1.0 and math.degrees(p[2]) > TURN_DEG - 1.0
    assert state["watchdog_trips"] == 0
    run = read_log(logs / "run_000.jsonl")
    plan_ticks = round(float(planfile.load(logs / "plan_00.json")["samples"]["t"][-1]) / 0.01)
    assert run[-1].get("halt_reason") is None and len(run) > plan_ticks   # every tick logged
    last = read_log(logs / "schedule.jsonl")[-1]
    assert last["end"] is True and last["stopped"] is True and last["bed"] == "serial"
    assert last["turns_done"] == 1 and last["max_slip_mm"] is None
    assert last["stop_reason"] == "operator stop (SIGINT)"


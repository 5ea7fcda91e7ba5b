"""The turning schedule: a programme runs, watches the patient during dwells, re-centres a
drifting patient, and stops cleanly on request."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cradle_in_process import run_cradle
from read_only_folder import read_only

from planner.errors import DataError, ParameterError
from runtime.recorder import read_log
from runtime.schedule import Schedule, ScheduleRunner, Step
from runtime.sim.scenario import Disturbance, Scenario

DEG = math.pi / 180


@pytest.fixture(scope="module")
def short_run(planner, tmp_path_factory):
    """Supine 2 min, left 2 min, repeated over 10 minutes of bed time."""
    schedule = Schedule((Step("supine", 30 * DEG, 120.0), Step("left", 30 * DEG, 120.0)), 600.0)
    logs = tmp_path_factory.mktemp("schedule")
    runner = ScheduleRunner(schedule, time_scale=1e9, log_dir=logs, planner=planner)
    return runner.run(), logs


@pytest.mark.slow
def test_short_programme_completes_without_slip_or_violations(short_run):
    report, logs = short_run
    assert report.turns_due == 5 and report.turns_done == 5
    assert report.overdue == 0
    assert report.max_slip_mm == 0.0
    assert report.limit_violations == 0
    assert not report.halted
    assert report.bed_time_h >= 600 / 3600
    # the log is complete: every run's lines plus the schedule's own
    runs = sorted(logs.glob("run_*.jsonl"))
    assert len(runs) == 4   # left, supine, left, supine
    lines = sum(len(read_log(r)) for r in runs) + len(read_log(logs / "schedule.jsonl"))
    assert lines == report.log_lines
    assert read_log(logs / "schedule.jsonl")[-1]["end"] is True


@pytest.mark.slow
def test_drifting_patient_is_noticed_during_the_dwell(planner, tmp_path):
    """A persistent 3 cm shift of the centre of mass during a dwell moves the body 3.5 cm
    off the centre line and tilts it by about 11 degrees: the dwell watch notices and stops
    the programme with the reason (the caregiver is called) instead of moving blindly.
    Before session 27 the first dwell did not hold the inclination measured at the start
    (every later one holds the last motion's end): it tried a re-centring from a level start,
    which the executor refused 10.8 deg from the patient."""
    schedule = Schedule((Step("supine", 30 * DEG, 300.0),), 300.0)
    drift = Scenario(disturbances=(Disturbance("com_shift", t_start=60.0, shift_m=0.03),))
    runner = ScheduleRunner(schedule, scenario=drift, time_scale=1e9, log_dir=tmp_path,
                            planner=planner)
    report = runner.run()
    assert report.halted and report.recenterings == 0 and report.turns_done == 1
    assert "inclination is -10.8 deg" in report.halt_reason
    assert "measured at the programme's start" in report.halt_reason
    assert not list(tmp_path.glob("run_*.jsonl"))      # no motion tried
    assert report.bed_time_h < 300 / 3600


def _session_at(planner, p_start):
    """The schedule's virtual bed with the patient hanging at ``p_start`` (the caregivers
    laid them there), the default patient and limits."""
    from planner.params import Limits, Patient
    from runtime.schedule import VirtualSession

    return VirtualSession(planner, Patient(), Limits(), Scenario(), p_start)


@pytest.mark.slow
def test_a_patient_laid_off_centre_is_re_centred_during_the_first_dwell(planner, tmp_path):
    """Level but 4 cm off the centre line at the start: the first dwell's watch re-centres
    (a level re-centring from where the patient lies), and the programme goes on."""
    from planner.params import Limits, Patient
    from planner.tasks import hang_height

    start = [0.04, hang_height(Patient(), planner.bed, Limits(), 0.0), 0.0, Limits().alpha_max]
    runner = ScheduleRunner(Schedule((Step("supine", 30 * DEG, 120.0),), 120.0), time_scale=1e9,
                            log_dir=tmp_path, planner=planner, session=_session_at(planner, start))
    report = runner.run()
    assert not report.halted, report.halt_reason
    assert report.recenterings == 1 and report.limit_violations == 0
    assert abs(runner.bed.p_true[0]) < 0.005 and abs(runner.bed.p_true[2]) < 1 * DEG


def test_a_patient_lying_turned_starts_the_programme_from_that_turn_or_is_refused(planner,
                                                                                  tmp_path):
    """Found by a hostile test on the emulated serial bed: the runner took every patient for
    supine at the start, so a patient left turned 20 deg to the left was reported as held
    supine for the first step's whole dwell (the turn counted as done). The start is now
    measured: turned by one of the programme's turns, the programme starts from it (the
    first step, supine, is the return from that turn); turned by another angle, refused
    before anything moves, exit 4, naming the angle and what to do."""
    from planner.params import Limits, Patient
    from planner.tasks import hang_height
    from runtime.schedule import NotWhereTheProgrammeStarts

    turned = [0.0, hang_height(Patient(), planner.bed, Limits(), 20 * DEG), 20 * DEG,
              Limits().alpha_max]
    runner = ScheduleRunner(Schedule((Step("supine", 30 * DEG, 60.0), Step("left", 20 * DEG, 60.0)),
                                     120.0),
                            time_scale=1e9, log_dir=tmp_path / "a", planner=planner,
                            session=_session_at(planner, turned))
    report = runner.run()
    assert not report.halted, report.halt_reason
    assert [e["task"] for e in report.events] == ["supine", "turn"]
    assert report.events[0]["side"] == "left" and report.limit_violations == 0
    runner = ScheduleRunner(Schedule((Step("supine", 30 * DEG, 60.0), Step("right", 30 * DEG, 60.0)),
                                     120.0),
                            time_scale=1e9, log_dir=tmp_path / "b", planner=planner,
                            session=_session_at(planner, turned))
    with pytest.raises(NotWhereTheProgrammeStarts) as info:
        runner.run()
    assert info.value.exit_code == 4 and info.value.side == "left"
    assert info.value.phi_deg == pytest.approx(20.0, abs=1.0)
    assert "turned 20" in str(info.value) and "right 30 deg" in str(info.value)
    assert "cradle plan supine --from-bed" in info.value.hint
    assert not list((tmp_path / "b").glob("run_*.jsonl"))


@pytest.mark.slow
def test_a_patient_who_rolls_during_the_dwell_halts_the_programme(planner, tmp_path):
    """Found by a hostile test: a patient who rolled from 20 deg back to level during a
    dwell (a shift of the centre of mass; on the emulated bed the sheet slid 60 mm) was
    reported as held and the programme completed: the watch looked only at the drift off
    the centre line. An inclination more than the supervisor's pose tolerance (6 deg) from
    where the last motion ended halts it, naming both (measured: 12.8 and -1.5 deg for a
    2 and a 4 cm shift)."""
    schedule = Schedule((Step("left", 20 * DEG, 120.0),), 120.0)
    roll = Scenario(disturbances=(Disturbance("com_shift", t_start=30.0, shift_m=0.04),))
    runner = ScheduleRunner(schedule, scenario=roll, time_scale=1e9, log_dir=tmp_path,
                            planner=planner)
    report = runner.run()
    assert report.halted and report.turns_done == 1
    assert "the patient's inclination is -1.5 deg" in report.halt_reason
    assert "from the 20.0 deg of the last motion's end" in report.halt_reason
    steady = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path / "steady",
                            planner=planner).run()
    assert not steady.halted and steady.turns_done == 1


def test_stop_request_ends_cleanly(planner, tmp_path):
    schedule = Schedule((Step("supine", 30 * DEG, 600.0), Step("left", 30 * DEG, 600.0)), 7200.0)
    runner = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner)
    runner.request_stop()
    report = runner.run()
    assert report.stopped is True and not report.halted
    assert report.turns_done == 0


def test_schedule_toml(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text('duration_h = 2\n[[step]]\nposition = "left"\nangle_deg = 30\ndwell_min = 30\n')
    s = Schedule.from_toml(good)
    assert s.duration == 7200.0 and s.steps[0].position == "left"
    assert s.steps[0].dwell == 1800.0 and s.steps[0].angle == pytest.approx(30 * DEG)
    bad = tmp_path / "b.toml"
    bad.write_text('[[step]]\nposition = "left"\ndwell_min = 500\n')
    with pytest.raises(ParameterError, match="dwell_min"):
        Schedule.from_toml(bad)
    bad.write_text('[[step]]\nposition = "upside-down"\n')
    with pytest.raises(ParameterError, match="position"):
        Schedule.from_toml(bad)
    bad.write_text('speed = 3\n[[step]]\nposition = "left"\n')
    with pytest.raises(ParameterError, match="speed"):
        Schedule.from_toml(bad)
    with pytest.raises(DataError, match="not found"):
        Schedule.from_toml(tmp_path / "missing.toml")


@pytest.mark.parametrize("text, name", [
    pytest.param("step = 3\n", "schedule.step", id="step-number"),
    pytest.param("step = [1, 2]\n", "schedule.step", id="step-items"),
    pytest.param('[[step]]\nposition = ["left"]\n', "position", id="position-list"),
    pytest.param('[[step]]\nposition = "left"\nangle_deg = "30"\n', "angle_deg", id="angle-string"),
    pytest.param('[[step]]\nposition = "left"\nangle_deg = true\n', "angle_deg", id="angle-bool"),
    pytest.param('[[step]]\nposition = "left"\ndwell_min = [30]\n', "dwell_min", id="dwell-list"),
    pytest.param('[[step]]\nposition = "left"\ndwell_min = {a = 1}\n', "dwell_min", id="dwell-table"),
    pytest.param('duration_h = "2"\n[[step]]\nposition = "left"\n', "duration_h", id="hours-string"),
    pytest.param('duration_h = 1e9\n[[step]]\nposition = "left"\n', "duration_h", id="hours-huge"),
    # a hostile test: 3.6 ns was accepted and the programme's first turn made
    pytest.param('duration_h = 1e-12\n[[step]]\nposition = "left"\n', "duration_h",
                 id="hours-tiny"),
    pytest.param('duration_h = 0.01\n[[step]]\nposition = "left"\n', "duration_h",
                 id="hours-below-a-minute"),
    pytest.param('[[step]]\nposition = "left"\nangle_deg = nan\n', "angle_deg", id="angle-nan"),
    pytest.param("".join('[[step]]\nposition = "left"\n' for _ in range(101)), "schedule.step",
                 id="too-many-steps"),
])
def test_structurally_wrong_schedule_is_named(tmp_path, text, name):
    bad = tmp_path / "b.toml"
    bad.write_text(text)
    with pytest.raises(ParameterError) as info:
        Schedule.from_toml(bad)
    assert name in info.value.name


def test_unwritable_log_folder_is_a_data_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    runner = ScheduleRunner(Schedule.thesis(), log_dir=blocker / "logs")
    with pytest.raises(DataError, match="cannot create the log folder"):
        runner.run()


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_schedule_signal_is_an_operator_stop(tmp_path, sig):
    """SIGINT/SIGTERM/SIGHUP during a dwell of ``cradle schedule``: the operator's stop, the reason
    in the report and in the schedule's log, exit 5 (not 130, not a clean 0)."""
    import json
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    sched = tmp_path / "s.toml"
    sched.write_text('duration_h = 1\n[[step]]\nposition = "supine"\ndwell_min = 30\n')
    cradle = str(Path(sys.executable).with_name("cradle"))
    proc = subprocess.Popen([cradle, "schedule", str(sched), "--time-scale", "60", "--log-dir",
                             str(tmp_path / "logs")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while time.monotonic() < end:                 # the dwell has begun
        line = proc.stderr.readline()
        if "supine for" in line or not line:
            break
    time.sleep(0.5)
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 5, (out, err)
    assert f"operator stop ({sig})" in out
    last = json.loads((tmp_path / "logs" / "schedule.jsonl").read_text().splitlines()[-1])
    assert last["end"] is True and last["stop_reason"] == f"operator stop ({sig})"
    assert last["stopped"] is True


@pytest.mark.slow
def test_the_return_to_supine_starts_where_the_turn_ended(short_run):
    """The supine plan chains onto the turn's end (the same pose, joints and sheet state, to
    1e-9): no jump between the two motions of a transition."""
    from planner import planfile

    _, logs = short_run
    plans = [planfile.load(p) for p in sorted(logs.glob("plan_*.json"))]
    turns = [d for d in plans if d["task"]["kind"] == "turn"]
    supines = [d for d in plans if d["task"]["kind"] == "supine"]
    assert turns and supines
    turn, supine = turns[0], supines[0]
    assert supine["task"]["start"]["source"] == "plan end"
    np.testing.assert_allclose(supine["samples"]["p"][0], turn["samples"]["p"][-1], atol=1e-9)
    np.testing.assert_allclose(supine["samples"]["q"][0], turn["samples"]["q"][-1], atol=1e-9)


@pytest.mark.slow
def test_schedule_signal_during_a_motion_is_a_controlled_stop(tmp_path):
    """SIGINT while ``cradle schedule`` turns the patient (150 ticks into the turn's run
    log, the joints moving): the executor's controlled stop, then the programme ends; the
    reason in the run's log and the schedule's, exit 5, the bed at rest (no speed
    commanded at the end), and no further motion started."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    sched = tmp_path / "s.toml"
    sched.write_text('duration_h = 1\n[[step]]\nposition = "left"\nangle_deg = 30\n'
                     'dwell_min = 30\n[[step]]\nposition = "supine"\ndwell_min = 30\n')
    logs = tmp_path / "logs"
    cradle = str(Path(sys.executable).with_name("cradle"))
    proc = subprocess.Popen([cradle, "schedule", str(sched), "--time-scale", "60", "--log-dir",
                             str(logs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None:
            runs = sorted(logs.glob("run_*.jsonl"))
            if runs and runs[0].read_text().count("\n") >= 150:
                break
            time.sleep(0.002)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 5, (out, err)
    runs = sorted(logs.glob("run_*.jsonl"))
    assert len(runs) == 1                                   # nothing moved after the stop
    recs = read_log(runs[0])
    states = [r["state"] for r in recs]
    k = states.index("stopping")
    assert k >= 150 and all(s == "stopping" for s in states[k:])
    assert recs[k]["halt_reason"] == "operator stop (SIGINT)"
    q = np.array([r["q_cmd"] for r in recs])
    assert np.all(np.abs(q[-1] - q[-2]) < 1e-9)
    last = read_log(logs / "schedule.jsonl")[-1]
    assert last["end"] is True and "operator stop (SIGINT)" in (last["stop_reason"] or
                                                               last["halt_reason"] or "")


# ------------------------------------------------------------------ found by a hostile test
def _angles_turned(logs) -> list[float]:
    """The largest |phi| [deg] of each run of a schedule's log folder, in order."""
    return [round(max(abs(math.degrees(r["p_ref"][2])) for r in read_log(p)), 1)
            for p in sorted(logs.glob("run_*.jsonl"))]


@pytest.mark.slow
def test_a_step_to_the_same_side_at_another_angle_is_moved_to(planner, tmp_path):
    """left 15 deg then left 40 deg: before, the second step was counted as done without a
    motion (the patient stayed at 15 deg, "3 of 3 turns done"). Now the patient goes back to
    supine and turns to 40, and the schedule's log names each step's angle."""
    schedule = Schedule((Step("left", 15 * DEG, 60.0), Step("left", 40 * DEG, 60.0)), 180.0)
    runner = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner)
    report = runner.run()
    assert not report.halted and report.turns_done == 3
    assert _angles_turned(tmp_path) == [15.0, 15.0, 40.0, 40.0, 15.0]
    events = read_log(tmp_path / "schedule.jsonl")
    steps = [e for e in events if "step" in e]
    assert [e["angle_deg"] for e in steps] == [15.0, 40.0, 15.0]
    # the log names the programme and the patient first
    assert events[0]["programme"]["steps"][1] == {"position": "left", "angle_deg": 40.0,
                                                  "dwell_min": 1.0}
    assert events[0]["patient"]["mu"] == 0.2 and len(events[0]["patient_fingerprint"]) == 64
    assert math.degrees(runner.bed.p_true[2]) == pytest.approx(15.0, abs=0.5)


def test_a_step_that_cannot_be_planned_is_refused_before_anything_moves(planner, tmp_path):
    """With a factor of safety of 4 the right turn by 60 deg cannot be planned: before, it was
    found when reached, an hour of bed time into the programme (HALTED, exit 5); now the
    programme is refused before the bed is built or moved, naming the step (exit 3)."""
    from planner.params import Limits
    from runtime.schedule import ProgrammeInfeasible

    schedule = Schedule((Step("supine", 30 * DEG, 1800.0), Step("left", 20 * DEG, 1800.0),
                         Step("right", 60 * DEG, 1800.0)), 7200.0)
    runner = ScheduleRunner(schedule, limits=Limits(factor_of_safety=4.0), time_scale=1e9,
                            log_dir=tmp_path, planner=planner)
    with pytest.raises(ProgrammeInfeasible) as info:
        runner.run()
    assert info.value.exit_code == 3 and info.value.step == "right 60 deg"
    assert "nothing has moved" in str(info.value) and "largest turn" in str(info.value)
    assert runner.bed is None and not list(tmp_path.glob("run_*.jsonl"))


def test_a_second_schedule_in_the_same_folder_moves_the_first_ones_files_aside(planner, tmp_path):
    """Before, a second schedule with the same --log-dir wrote over the first one's plans,
    runs and event log (a mix of two patients' files), and over any file of those names."""
    schedule = Schedule((Step("supine", 30 * DEG, 60.0),), 60.0)
    ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner).run()
    first = (tmp_path / "schedule.jsonl").read_text()
    (tmp_path / "plan_00.json").write_text("a plan of the user's")
    messages: list[str] = []
    ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner,
                   progress=messages.append).run()
    earlier = list(tmp_path.glob("earlier-*"))
    assert len(earlier) == 1
    assert (earlier[0] / "schedule.jsonl").read_text() == first
    assert (earlier[0] / "plan_00.json").read_text() == "a plan of the user's"
    assert read_log(tmp_path / "schedule.jsonl")[-1]["end"] is True      # the second's own
    assert not (tmp_path / "plan_00.json").exists()          # a supine programme plans nothing
    assert any("earlier schedule's files: moved to" in m for m in messages)


def test_the_programme_ends_at_its_duration_within_a_dwell(planner, tmp_path):
    """duration_h shorter than the dwell: before, the dwell ran to its end (6 h of bed time
    for a programme of 0.01 h)."""
    schedule = Schedule((Step("supine", 30 * DEG, 3600.0),), 36.0)
    report = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner).run()
    assert not report.halted
    assert report.bed_time_h * 3600 == pytest.approx(36.0, abs=WATCH_TOLERANCE_S)


WATCH_TOLERANCE_S = 1.0
"""How far past its end a dwell's watch may look [s of bed time]."""


@pytest.mark.slow
def test_a_stop_asked_for_while_a_motion_is_planned_starts_no_motion(planner, tmp_path):
    """A stop requested while the next motion was planned: before, that motion was still
    started (on the serial bed: the ports opened and the drives enabled for a cancelled
    motion) and at once stopped."""
    schedule = Schedule((Step("left", 30 * DEG, 60.0),), 60.0)
    runner = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner)
    plan, calls = runner._plan, []

    def planning(task):
        calls.append(task.kind)
        doc = plan(task)
        if len(calls) > 2:          # the programme's own plans (turn, back) done: now a move
            runner.request_stop("operator stop (test)")
        return doc
    runner._plan = planning          # type: ignore[method-assign]
    report = runner.run()
    assert calls == ["turn", "supine", "turn"]
    assert report.stopped and report.turns_done == 0
    assert not list(tmp_path.glob("run_*.jsonl"))


def test_an_empty_log_dir_is_refused(tmp_path):
    """Before, --log-dir "" fell back to the default folder silently."""
    sched = tmp_path / "s.toml"
    sched.write_text('duration_h = 0.02\n[[step]]\nposition = "supine"\ndwell_min = 1\n')
    code, _, err = run_cradle(["schedule", str(sched), "--log-dir", ""])
    assert code == 2 and "--log-dir" in err and "empty" in err


def test_a_log_dir_that_cannot_be_written_is_refused_before_any_plan(tmp_path):
    """Found by a hostile test: a read-only --log-dir was found only when the first plan was
    saved there, and refused as "the programme's step ... cannot be planned ...; change the
    programme, or the patient's limits". Now refused first, naming the folder; below it too."""
    sched = tmp_path / "s.toml"
    sched.write_text('duration_h = 1\n[[step]]\nposition = "left"\nangle_deg = 10\n'
                     'dwell_min = 30\n')
    ro = tmp_path / "ro"
    ro.mkdir()
    with read_only(ro):
        for given in (ro, ro / "new" / "deeper"):
            code, out, err = run_cradle(["schedule", str(sched), "--log-dir", str(given)])
            assert code == 2 and err.count("\n") == 1, err
            assert "cannot be written" in err and f"the folder {ro} takes no new file" in err
            assert "change the programme" not in err and "planning" not in err
    assert list(ro.iterdir()) == []


def test_a_programme_file_where_the_schedule_writes_its_log_is_refused(tmp_path):
    """The programme given as schedule.jsonl inside its --log-dir: before, it was replaced by
    the schedule's event log (exit 0)."""
    text = 'duration_h = 0.02\n[[step]]\nposition = "supine"\ndwell_min = 1\n'
    sched = tmp_path / "schedule.jsonl"
    sched.write_text(text)
    code, _, err = run_cradle(["schedule", str(sched), "--log-dir", str(tmp_path)])
    assert code == 2 and "holds the programme file itself" in err
    assert sched.read_text() == text


def test_a_turn_below_a_degree_is_refused_naming_radians(tmp_path):
    """angle_deg = 0.5236 (30 degrees typed in radians) was a half-degree turn; -30 was echoed
    as -29.999999999999996."""
    f = tmp_path / "s.toml"
    f.write_text('[[step]]\nposition = "left"\nangle_deg = 0.5236\ndwell_min = 30\n')
    with pytest.raises(ParameterError, match="radians given as degrees") as info:
        Schedule.from_toml(f)
    assert "0.5236 rad is 30 deg" in info.value.reason
    f.write_text('[[step]]\nposition = "left"\nangle_deg = -30\ndwell_min = 30\n')
    with pytest.raises(ParameterError) as info:
        Schedule.from_toml(f)
    assert info.value.value == -30.0


def test_a_supine_step_with_an_angle_is_refused(tmp_path):
    """Found by a hostile test: ``position = "supine", angle_deg = 40`` (meant as a turn) held
    the patient flat without a word, and ``angle_deg = 0`` was refused as a turn below a
    degree. Any angle on a supine step is now refused, naming the key; without one it loads."""
    f = tmp_path / "s.toml"
    for angle in ("40", "0"):
        f.write_text(f'[[step]]\nposition = "supine"\nangle_deg = {angle}\ndwell_min = 30\n')
        with pytest.raises(ParameterError, match="a supine step has no angle") as info:
            Schedule.from_toml(f)
        assert info.value.name == "schedule.step.angle_deg" and info.value.value == int(angle)
    code, _, err = run_cradle(["schedule", str(f), "--log-dir", str(tmp_path / "logs")])
    assert code == 2 and "a supine step has no angle" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "logs").exists()
    f.write_text('[[step]]\nposition = "supine"\ndwell_min = 30\n')
    assert Schedule.from_toml(f).steps[0].position == "supine"


def test_a_dwell_in_seconds_and_a_misspelt_key_are_named(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[[step]]\nposition = "left"\nangle_deg = 30\ndwell_min = 1800\n')
    with pytest.raises(ParameterError, match=r"seconds given as minutes\? 1800 s is 30 min"):
        Schedule.from_toml(f)
    f.write_text('[[step]]\nposition = "left"\nangel_deg = 30\n')
    with pytest.raises(ParameterError, match="position, angle_deg and dwell_min") as info:
        Schedule.from_toml(f)
    assert info.value.name == "schedule.step.angel_deg" and info.value.value == 30


def test_a_log_folder_in_use_by_a_running_run_is_refused(planner, tmp_path):
    """Found by a hostile test: a second schedule given the folder of a running schedule (or
    of a running execute's log) moved that run's files aside, and the running one stopped on
    its lost log (an execute halted its patient half-turned). Refused before anything moves."""
    from runtime.recorder import FlightRecorder

    running = FlightRecorder(tmp_path / "run_000.jsonl")     # an execute writing there
    running.append({"t": 0.0})
    schedule = Schedule((Step("supine", 30 * DEG, 60.0),), 60.0)
    try:
        with pytest.raises(DataError, match="is in use: run_000.jsonl is being written"):
            ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner).run()
        assert (tmp_path / "run_000.jsonl").exists() and not list(tmp_path.glob("earlier-*"))
        assert running.error is None
    finally:
        running.close()


def test_a_step_without_a_position_is_refused_and_errors_name_the_step(tmp_path):
    """Found by a hostile test: a step without ``position`` was supine (``angle_deg = 30``
    alone was refused as "a supine step has no angle", ``dwell_min`` alone held the patient
    flat); an error never said which step; ``dwell_min = 1e308`` was shown as inf."""
    f = tmp_path / "s.toml"
    f.write_text('[[step]]\nposition = "left"\n[[step]]\ndwell_min = 30\n')
    with pytest.raises(ParameterError, match=r"missing: each step names its position "
                       r"\(supine, left, right\) \(step 2 of 2\)") as info:
        Schedule.from_toml(f)
    assert info.value.name == "schedule.step.position"
    f.write_text('[[step]]\nposition = "left"\n' * 2 + '[[step]]\nposition = "right"\n'
                 'angle_deg = 0.5236\n')
    with pytest.raises(ParameterError, match=r"radians given as degrees.*\(step 3 of 3\)"):
        Schedule.from_toml(f)
    f.write_text('[[step]]\nposition = "left"\ndwell_min = 1e308\n')
    with pytest.raises(ParameterError, match="minutes") as info:
        Schedule.from_toml(f)
    assert info.value.value == 1e308

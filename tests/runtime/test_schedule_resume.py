"""Resuming an interrupted turning programme (runtime/schedule_resume.py, ``cradle schedule
--resume``): the timetable, the virtual bed's programme stopped and resumed, the refusals."""

from __future__ import annotations

import json
import math
import shutil

import pytest
from cradle_in_process import run_cradle

from planner import planfile
from planner.errors import DataError
from planner.params import Bed, Patient
from runtime.recorder import read_log
from runtime.schedule import Schedule, ScheduleRunner, Step, step_due_at
from runtime.schedule_resume import resume_point

DEG = math.pi / 180
PROGRAMME = Schedule((Step("supine", 30 * DEG, 120.0), Step("left", 30 * DEG, 120.0)), 600.0)
PROGRAMME_TOML = ('duration_h = 0.16666666666666666\n[[step]]\nposition = "supine"\ndwell_min = 2\n'
                  '[[step]]\nposition = "left"\nangle_deg = 30\ndwell_min = 2\n')
FINGERPRINT = planfile.fingerprint(Patient(), Bed())


def test_the_timetable_holds_each_step_from_its_due_time():
    s = Schedule((Step("supine", 30 * DEG, 60.0), Step("left", 30 * DEG, 120.0)), 3600.0)
    assert step_due_at(s, 0.0) == (0, 0.0)
    assert step_due_at(s, 59.9) == (0, 0.0)
    assert step_due_at(s, 60.0) == (1, 60.0)
    assert step_due_at(s, 179.9) == (1, 60.0)
    assert step_due_at(s, 180.0) == (2, 180.0)
    assert step_due_at(s, 1000.0) == (11, 960.0)     # 5 cycles of 180 s, then 60 s more


@pytest.fixture(scope="module")
def stopped(planner, tmp_path_factory):
    """:data:`PROGRAMME` on the virtual bed, stopped when its third step (supine, after the
    first turn and its return) begins: its log folder and report."""
    logs = tmp_path_factory.mktemp("stopped")
    runner = ScheduleRunner(PROGRAMME, time_scale=1e9, log_dir=logs, planner=planner)

    def progress(message: str) -> None:
        if "(step 3)" in message:
            runner.request_stop("operator stop (test)")

    runner.progress = progress
    return logs, runner.run()


def test_a_stopped_programme_goes_on_at_its_timetable_on_the_virtual_bed(planner, stopped,
                                                                          tmp_path):
    """Stopped as its third step began (bed time 4 min and the return's few seconds), the
    programme goes on at that step: the patient, level on the new virtual bed, holds it (no
    motion, not late), then the turn and the return of steps 4 and 5, ending at the
    programme's 10 minutes; the new log says where it came from."""
    logs, first = stopped
    assert first.stopped and first.turns_done == 3
    point = resume_point(logs, PROGRAMME, FINGERPRINT, "sim", 0.0)
    assert point.step == 2 and point.due_s == 240.0
    assert 240.0 < point.elapsed_s < 260.0 and point.resumes == 0
    assert point.last_step == 2 and point.steps_missed == 0
    report = ScheduleRunner(PROGRAMME, time_scale=1e9, log_dir=tmp_path, planner=planner,
                            resume=point).run()
    assert not report.halted and not report.stopped, report.halt_reason
    assert report.resumed_at_step == 3 and report.turns_due == 3 and report.turns_done == 3
    assert report.overdue == 0 and report.limit_violations == 0 and report.steps_missed == 0
    assert report.bed_time_h * 60 == pytest.approx(10.0, abs=0.01)
    assert [e["task"] for e in report.events] == ["turn", "supine"]
    log = read_log(tmp_path / "schedule.jsonl")
    assert log[0]["resumed_from"]["step"] == 2 and log[0]["resumed_from"]["log"] == point.log
    assert log[0]["t_h"] * 3600 == pytest.approx(point.elapsed_s, abs=0.1)   # + the first look
    assert [r["step"] for r in log if "step" in r] == [2, 3, 4]
    assert log[1]["late_s"] == 0.0
    from runtime.commands import schedule_text

    words = schedule_text({**report.to_dict(), "log_dir": str(tmp_path)})
    assert "completed (resumed at step 3) after 0.17 h" in words and "passed while" not in words
    assert "(resumed at step 3; 12 steps of the timetable passed while it was interrupted)" in \
        schedule_text({**report.to_dict(), "log_dir": str(tmp_path), "steps_missed": 12})
    # a programme that completed has nothing to resume
    with pytest.raises(DataError, match="completed: there is nothing to resume"):
        resume_point(tmp_path, PROGRAMME, FINGERPRINT, "sim", 0.0)


def test_cradle_schedule_resume_on_the_virtual_bed(stopped, tmp_path):
    logs, _ = stopped
    prog = tmp_path / "prog.toml"
    prog.write_text(PROGRAMME_TOML)
    code, out, err = run_cradle(["schedule", str(prog), "--resume", str(logs), "--time-scale",
                                 "1e6", "--log-dir", str(tmp_path / "again"), "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert d["resumed_at_step"] == 3 and d["turns_due"] == 3 and not d["halted"]
    code, out, err = run_cradle(["schedule", str(prog), "--resume", str(logs), "--time-scale",
                                 "1e6", "--log-dir", str(tmp_path / "words")])
    assert code == 0, err
    assert "goes on: at step 3 (supine)" in err and "(resumed at step 3)" in out


def _refusal(argv_tail, tmp_path) -> str:
    code, out, err = run_cradle(["schedule", *argv_tail, "--time-scale", "1e6", "--log-dir",
                                 str(tmp_path / "new"), "--json"])
    assert code == 2 and out == "" and err.count("\n") == 1, (code, err)
    return json.loads(err)["error"]


def test_what_cannot_be_resumed_is_refused_before_anything_moves(stopped, tmp_path):
    logs, _ = stopped
    prog = tmp_path / "prog.toml"
    prog.write_text(PROGRAMME_TOML)
    other = tmp_path / "other.toml"
    other.write_text(PROGRAMME_TOML.replace("dwell_min = 2\n", "dwell_min = 3\n", 1))
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("a = 0.18\nb = 0.115\nmass = 90.0\nmu = 0.35\n")
    assert "another programme" in _refusal([str(other), "--resume", str(logs)], tmp_path)
    assert "another patient" in _refusal([str(prog), "--resume", str(logs), "--patient",
                                          str(heavy)], tmp_path)
    assert "holds no event log" in _refusal([str(prog), "--resume", str(tmp_path)], tmp_path)
    # a programme started again in that folder moved the first one's log aside: named
    moved = tmp_path / "again" / "earlier-20261225-120000"
    moved.mkdir(parents=True)
    shutil.copy(logs / "schedule.jsonl", moved / "schedule.jsonl")
    msg = _refusal([str(prog), "--resume", str(tmp_path / "again")], tmp_path)
    assert f"the newest earlier programme's is in {moved}" in msg
    run_log = sorted(logs.glob("run_*.jsonl"))[0]
    assert "not the event log of a programme" in _refusal([str(prog), "--resume",
                                                           str(run_log)], tmp_path)
    edited = tmp_path / "edited"
    edited.mkdir()
    lines = (logs / "schedule.jsonl").read_text().splitlines()
    last = json.loads(lines[-1])
    last["t_h"] = "0.1"
    (edited / "schedule.jsonl").write_text("\n".join([*lines[:-1], json.dumps(last)]) + "\n")
    msg = _refusal([str(prog), "--resume", str(edited)], tmp_path)
    assert "t_h of record" in msg and "damaged or edited" in msg
    assert not (tmp_path / "new").exists()


def test_another_patient_of_the_same_measurements_does_not_resume(planner, tmp_path):
    """Two patients of the same measurements share a fingerprint: their identities (the
    profiles' ids) tell the programmes apart."""
    profile = ('id = "{}"\nchest_width_cm = 36.0\nchest_depth_cm = 22.0\nmass_kg = 75.0\n'
               'mu = 0.2\nmu_source = "table"\n')
    for pid in ("W3-B2-0417", "W3-B2-0418"):
        (tmp_path / f"{pid}.toml").write_text(profile.format(pid))
    prog = tmp_path / "prog.toml"
    prog.write_text(PROGRAMME_TOML)
    code, out, err = run_cradle(["schedule", str(prog), "--patient", str(tmp_path / "W3-B2-0417.toml"),
                                 "--time-scale", "1e6", "--log-dir", str(tmp_path / "first"),
                                 "--json"])
    assert code == 0, err
    # (completed: the refusal by identity comes first)
    msg = _refusal([str(prog), "--resume", str(tmp_path / "first"), "--patient",
                    str(tmp_path / "W3-B2-0418.toml")], tmp_path)
    assert "patient id 'W3-B2-0417', not of 'W3-B2-0418'" in msg


def test_on_the_serial_bed_the_timetable_runs_on_the_wall_clock(stopped, tmp_path):
    """Programme time on the serial bed is the wall clock since the programme's first start:
    250 s after it, step 3 (due at 240 s), and 185 s after it too (step 2 has less than a
    minute left); past its 10 minutes, or within a minute of them, nothing to resume; a log
    of the virtual bed is not resumed on the serial one."""
    logs, _ = stopped
    log = read_log(logs / "schedule.jsonl")
    with pytest.raises(DataError, match="on the sim bed, not the serial one"):
        resume_point(logs, PROGRAMME, FINGERPRINT, "serial", log[0]["wall_time"] + 1.0)
    serial = tmp_path / "serial"
    serial.mkdir()
    shutil.copy(logs / "schedule.jsonl", serial / "schedule.jsonl")
    text = (serial / "schedule.jsonl").read_text().splitlines()
    head = json.loads(text[0])
    head.update(bed="serial", programme_start_wall=1000.0)
    (serial / "schedule.jsonl").write_text("\n".join([json.dumps(head), *text[1:]]) + "\n")
    point = resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 1250.0)
    assert (point.step, point.due_s, point.elapsed_s, point.start_wall) == (2, 240.0, 250.0, 1000.0)
    assert point.steps_missed == 0           # step 3 (index 2) was reached before the stop
    # 8 minutes in: step 5; step 4 came and went while the programme was interrupted
    point = resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 1490.0)
    assert (point.step, point.last_step, point.steps_missed) == (4, 2, 1)
    # less than a minute left of the step: the next one, a little early
    point = resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 1185.0)
    assert (point.step, point.due_s) == (2, 240.0)
    with pytest.raises(DataError, match="ends within a minute"):
        resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 1545.0)
    with pytest.raises(DataError, match="its duration, 0.166667 h, has passed"):
        resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 1700.0)
    with pytest.raises(DataError, match="in the future"):
        resume_point(serial, PROGRAMME, FINGERPRINT, "serial", 900.0)

"""The picture of a programme's event log (runtime/schedule_plot.py, ``cradle replay
DIR/schedule.jsonl``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cradle_in_process import run_cradle

from planner.errors import DataError
from runtime.recorder import read_log
from runtime.schedule import Schedule, ScheduleRunner, Step
from runtime.schedule_plot import schedule_timeline

DEG = math.pi / 180


@pytest.fixture(scope="module")
def stopped_log(planner, tmp_path_factory):
    """Supine 2 min, left 30 deg 2 min, over 10 min of bed time, stopped as its fourth step
    (left, the second turn) is reached: its event log."""
    logs = tmp_path_factory.mktemp("timeline")
    runner = ScheduleRunner(Schedule((Step("supine", 30 * DEG, 120.0),
                                      Step("left", 30 * DEG, 120.0)), 600.0),
                            time_scale=1e9, log_dir=logs, planner=planner)

    def progress(message: str) -> None:
        if "(step 4)" in message:
            runner.request_stop("operator stop (test)")

    runner.progress = progress
    runner.run()
    return logs / "schedule.jsonl"


def test_the_timeline_holds_each_step_from_its_record_against_the_timetable(stopped_log):
    records = read_log(stopped_log)
    tl = schedule_timeline(records)
    steps = [r for r in records if "step" in r]
    t, held = tl["held"]
    assert list(t[:-1]) == [r["t_h"] for r in steps] and t[-1] == records[-1]["t_h"]
    assert list(held) == [0.0, 30.0, 0.0, 30.0, 30.0]       # left is positive
    t, planned = tl["timetable"]
    assert np.allclose(60 * t, [0, 2, 4, 6, 8, 10]) and list(planned) == [0, 30, 0, 30, 0, 0]
    # the turns reached their due time plus their motion (seconds: none late)
    assert len(tl["late"]) == 0 and 3600 * tl["start_h"] < 0.1    # after the first look
    assert tl["ended"] == "stopped: operator stop (test)"
    # cut off (no end record): said
    assert "without the programme's end" in schedule_timeline(records[:-1])["ended"]
    with pytest.raises(DataError, match="names no programme"):
        schedule_timeline(records[1:])


def test_cradle_replay_draws_a_programmes_log(stopped_log, tmp_path):
    out = tmp_path / "timeline.png"
    code, text, err = run_cradle(["replay", str(stopped_log), "-o", str(out)])
    assert code == 0, err
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "4 steps" in text and "stopped: operator stop (test)" in text
    lines = stopped_log.read_text().splitlines()
    step = json.loads(lines[2])
    step["angle_deg"] = "thirty"
    edited = tmp_path / "schedule.jsonl"
    edited.write_text("\n".join([lines[0], lines[1], json.dumps(step), *lines[3:]]) + "\n")
    code, text, err = run_cradle(["replay", str(edited), "-o", str(tmp_path / "x.png")])
    assert code == 2 and "damaged or edited" in err and err.count("\n") == 1, err

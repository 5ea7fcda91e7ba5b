"""The flight recorder survives SIGKILL: every complete line parses, the last is fresh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from planner.errors import DataError
from runtime.recorder import FlightRecorder, read_log

CRADLE = Path(sys.executable).with_name("cradle")


def test_records_round_trip(tmp_path):
    path = tmp_path / "log.jsonl"
    with FlightRecorder(path) as rec:
        for k in range(5):
            rec.append({"t": 0.01 * k, "x": float("nan"), "q": [1.0, 2.0]})
    log = read_log(path)
    assert [r["t"] for r in log] == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert log[0]["x"] is None  # NaN is written as null, the file stays JSON


def test_truncated_last_line_is_ignored_but_corruption_is_not(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"t": 0.0}\n{"t": 0.01}\n{"t": 0.0')
    assert [r["t"] for r in read_log(path)] == [0.0, 0.01]
    path.write_text('{"t": 0.0}\nnot json\n{"t": 0.02}\n')
    with pytest.raises(DataError, match="line 2"):
        read_log(path)
    with pytest.raises(DataError, match="not found"):
        read_log(tmp_path / "missing.jsonl")
    # a file of one line that is not JSON is named so (it read "holds no records", the
    # hint "was the run started?": found by a hostile test), an empty one as empty
    path.write_text("[" * 1000 + "\n")
    with pytest.raises(DataError, match="its only line is not JSON"):
        read_log(path)
    path.write_text("")
    with pytest.raises(DataError, match="holds no records; was the run started"):
        raise_one_line(read_log, path)


def raise_one_line(f, *args):
    """``f(*args)``, its :class:`DataError` raised with its one line as the message."""
    try:
        return f(*args)
    except DataError as exc:
        raise DataError(exc.one_line()) from None


@pytest.mark.slow
def test_sigkill_leaves_a_parsable_fresh_log(turn_plan_file, tmp_path):
    log = tmp_path / "run.jsonl"
    proc = subprocess.Popen([str(CRADLE), "execute", str(turn_plan_file), "--bed", "sim",
                             "--log", str(log), "--json"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and (not log.exists() or log.stat().st_size < 20000):
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        killed_at = time.time()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = log.read_text().split("\n")
    complete = lines[:-1]  # the text after the last newline may be a partial line
    assert len(complete) > 10
    records = [json.loads(line) for line in complete]  # every complete line parses
    assert killed_at - records[-1]["wall"] <= 0.1
    assert all(b["t"] > a["t"] for a, b in zip(records, records[1:]))


TICK = {"t": 0.0, "p_ref": [0.0, 0.13, 0.0, 1.7], "p_meas": [0.0, 0.13, 0.0, 1.7],
        "correction": [0.0, 0.0, 0.0, 0.0], "margin_est": 0.3, "halt_reason": None}


def _log(tmp_path, records):
    p = tmp_path / "run.jsonl"
    p.write_text("".join(json.dumps(r) + "\n" for r in records))
    return p


@pytest.mark.parametrize("records, words", [
    pytest.param([[1, 2, 3]], ["not a JSON object"], id="list-line"),
    pytest.param([7], ["not a JSON object"], id="number-line"),
    pytest.param([{**TICK, "t": "0.1"}], ["t = 0.1", "must be a number"], id="t-string"),
    pytest.param([{**TICK, "t": True}], ["must be a number"], id="t-bool"),
    pytest.param([{k: v for k, v in TICK.items() if k != "p_ref"}], ["no field 'p_ref'"], id="no-p_ref"),
    pytest.param([{**TICK, "p_ref": {"x": 0}}], ["p_ref", "4 numbers"], id="p_ref-dict"),
    pytest.param([{**TICK, "p_meas": [0.0, 0.1]}], ["p_meas", "4 numbers"], id="p_meas-short"),
    pytest.param([{**TICK, "correction": [0, 0, "0", 0]}], ["correction"], id="correction-string"),
    pytest.param([{**TICK, "margin_est": [0.3]}], ["margin_est"], id="margin-list"),
    pytest.param([{**TICK, "halt_reason": 5}], ["halt_reason", "string"], id="reason-int"),
    pytest.param([{**TICK, "p_true": 1.0}], ["p_true"], id="p_true-number"),
    pytest.param([{**TICK, "t": 1.0}, {**TICK, "t": 0.5}], ["runs backwards"], id="t-backwards"),
    # (a hostile test: every time of a cut log edited to 1.0 s, --from-log took its end
    # for at rest)
    pytest.param([{**TICK, "t": 1.0}, {**TICK, "t": 1.0}], ["does not advance"], id="t-standing"),
])
def test_structurally_wrong_execution_log_is_refused(tmp_path, records, words):
    with pytest.raises(DataError) as info:
        read_log(_log(tmp_path, records), ticks=True)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_well_formed_execution_log_is_read(tmp_path):
    recs = read_log(_log(tmp_path, [TICK, {**TICK, "t": 0.01, "p_meas": None, "margin_est": None}]),
                    ticks=True)
    assert len(recs) == 2


def test_replay_of_a_malformed_log_is_a_one_line_error(tmp_path, capsys):
    from runtime.cli import main

    code = main(["replay", str(_log(tmp_path, [{**TICK, "p_ref": "here"}])), "-o",
                 str(tmp_path / "r.png")])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and len(err.strip().split("\n")) == 1 and "p_ref" in err
    assert not (tmp_path / "r.png").exists()


def test_non_finite_number_in_a_log_is_corruption(tmp_path):
    p = tmp_path / "run.jsonl"
    p.write_text('{"t": 0.0}\n{"t": NaN}\n')
    with pytest.raises(DataError, match="NaN"):
        read_log(p)


def test_a_failed_write_is_named_not_raised(tmp_path):
    """The disk full (``/dev/full``): no exception from append, sync or close; ``error``
    names the file and the reason; nothing counted as written."""
    rec = FlightRecorder("/dev/full")
    for k in range(3):
        rec.append({"t": 0.01 * k})
    rec.sync()
    rec.close()
    assert rec.error == "cannot write the log /dev/full: No space left on device"
    assert rec.lines == 0


def test_a_log_that_cannot_be_written_mid_run_ends_in_a_controlled_stop(turn_plan_file,
                                                                         tmp_path):
    """``cradle execute`` whose log hits a file-size limit mid-turn (150 kB, about 120
    ticks; the disk filling up would do the same): a controlled stop, the reason in the
    summary, exit 5; the log keeps every complete line written before. Before, the
    exception ended the run mid-motion as an internal error (exit 70)."""
    import resource

    log = tmp_path / "run.jsonl"

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))

    p = subprocess.run([str(CRADLE), "execute", str(turn_plan_file), "--log", str(log),
                        "--json"], capture_output=True, text=True, preexec_fn=limited,
                       timeout=120)
    assert p.returncode == 5, p.stderr
    s = json.loads(p.stdout)
    assert s["halted"] is True
    assert s["halt_reason"] == f"flight recorder: cannot write the log {log}: File too large"
    recs = read_log(log)
    assert 100 <= len(recs) < 200 and recs[-1]["state"] == "tracking"
    assert s["ticks"] >= len(recs) + 20          # the stop ran on, unrecorded, to rest


def test_a_schedule_whose_log_cannot_be_written_stops(tmp_path, monkeypatch):
    """``schedule.jsonl`` on a full disk (here written to ``/dev/full``; a link of that name
    left in the folder is now moved aside with an earlier schedule's files): the programme
    stops at its first step, the reason in the report, no motion started."""
    import runtime.schedule as schedule_module
    from runtime.schedule import Schedule, ScheduleRunner, Step

    logs = tmp_path / "logs"
    logs.mkdir()
    real = schedule_module.FlightRecorder
    monkeypatch.setattr(schedule_module, "FlightRecorder", lambda path: real("/dev/full"))
    schedule = Schedule((Step("supine", 0.5, 600.0), Step("left", 0.5, 600.0)), 3600.0)
    report = ScheduleRunner(schedule, time_scale=1e9, log_dir=logs).run()
    assert report.stopped is True
    assert report.stop_reason == ("flight recorder: cannot write the log /dev/full: No space "
                                  "left on device")
    assert report.turns_done == 1 and not list(logs.glob("run_*.jsonl"))


def test_the_log_is_forced_to_the_disk_by_its_own_thread_never_by_the_writer(tmp_path,
                                                                           monkeypatch):
    """fsync waits for the disk (128-618 ms on this machine while another process wrote; a
    tick held that long on the serial bed trips the controller's watchdog): while running,
    every fsync is the sync thread's; the writer's append never calls it. close() forces
    the rest; every line is in the file."""
    import threading

    import runtime.recorder as recorder

    callers = []
    real_fsync = os.fsync

    def fsync(fd):
        callers.append(threading.current_thread().name)
        return real_fsync(fd)

    monkeypatch.setattr(recorder, "SYNC_INTERVAL_S", 0.01)
    monkeypatch.setattr(os, "fsync", fsync)
    rec = FlightRecorder(tmp_path / "run.jsonl")
    for k in range(40):
        rec.append({"t": 0.01 * k})
        time.sleep(0.005)
    end = time.monotonic() + 5.0
    while rec.syncs < 2 and time.monotonic() < end:
        time.sleep(0.01)
    running = list(callers)
    rec.close()
    assert rec.syncs >= 2 and rec.error is None
    assert running and set(running) == {"flight-recorder-sync"}
    assert callers[-1] == threading.current_thread().name       # close's own, at the end
    assert [r["t"] for r in read_log(tmp_path / "run.jsonl")] == [0.01 * k for k in range(40)]


def test_a_failed_fsync_of_the_sync_thread_is_named_at_the_next_append(tmp_path, monkeypatch):
    """The medium gone under the sync thread (fsync raises EIO): ``error`` names the log and
    the reason, later records are dropped, close() raises nothing."""
    import errno

    import runtime.recorder as recorder

    def fsync(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(recorder, "SYNC_INTERVAL_S", 0.01)
    monkeypatch.setattr(os, "fsync", fsync)
    rec = FlightRecorder(tmp_path / "run.jsonl")
    rec.append({"t": 0.0})
    end = time.monotonic() + 5.0
    while rec.error is None and time.monotonic() < end:
        time.sleep(0.01)
    assert rec.error == f"cannot write the log {tmp_path / 'run.jsonl'}: Input/output error"
    rec.append({"t": 0.01})
    rec.close()
    assert rec.lines == 1


def test_the_log_of_a_running_run_is_neither_moved_nor_written_over(tmp_path):
    """Found by a hostile test: a second cradle execute with the same --log, refused because
    the bed's ports were busy, had already moved the running run's log aside (its audit line
    then named a file that no longer existed). The running run's log is locked while open:
    another run is refused before anything is moved, and once it has ended, its log is moved
    aside as before."""
    from runtime.recorder import FlightRecorder, being_written, prepare_log

    path = tmp_path / "run.jsonl"
    running = FlightRecorder(path)
    running.append({"t": 0.0, "state": "tracking"})
    with pytest.raises(DataError, match="being written by a cradle run now"):
        prepare_log(path)
    with pytest.raises(DataError, match="a cradle run is writing it now"):
        FlightRecorder(path)
    assert path.exists() and not list(tmp_path.glob("run-*.jsonl"))
    running.close()
    assert not being_written(path)
    FlightRecorder(path).close()          # a new run may write it (prepare_log moves a
    #                                       finished run's log aside first: its own tests)


def test_a_run_log_held_by_another_process_is_refused(tmp_path):
    """The same across processes (flock binds open files, in any process)."""
    from runtime.recorder import being_written, prepare_log

    path = tmp_path / "run.jsonl"
    code = ("import sys, time; from runtime.recorder import FlightRecorder; "
            "r = FlightRecorder(sys.argv[1]); r.append({'t': 0.0}); print('ready', flush=True); "
            "time.sleep(30)")
    p = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout is not None and p.stdout.readline() == "ready\n"
        with pytest.raises(DataError, match="being written"):
            prepare_log(path)
    finally:
        p.kill()
        p.wait()
    assert not being_written(path)       # the holder gone, its lock with it


def test_a_log_removed_during_the_run_is_an_error_of_the_recorder(tmp_path):
    """Found by a hostile test: a schedule's log folder deleted mid-run, the event log went on
    into the deleted file and the programme ended "completed", exit 0, its log lost. The sync
    thread (and the final sync) sees that the file at the log's path is no longer the one
    written, and the recorder's error says so (the executor and the schedule stop on it)."""
    import shutil

    from runtime.recorder import SYNC_INTERVAL_S, FlightRecorder

    folder = tmp_path / "logs"
    rec = FlightRecorder(folder / "schedule.jsonl")
    rec.append({"t": 0.0})
    assert rec.error is None
    shutil.rmtree(folder)
    deadline = time.monotonic() + 5 * SYNC_INTERVAL_S
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert rec.error is not None and "removed or replaced during the run" in rec.error
    rec.close()


def test_a_schedule_whose_log_folder_is_deleted_stops_and_says_so(tmp_path, monkeypatch):
    """The schedule answers it in a dwell too: stopped, the reason given (exit 5)."""
    from runtime.schedule import Schedule, ScheduleRunner, Step

    logs = tmp_path / "logs"
    runner = ScheduleRunner(Schedule((Step("supine", 0.5, 3600.0),), 3600.0), time_scale=1e9,
                            log_dir=logs)
    real_watch = runner._watch

    def watch(until, report, wall0):
        import shutil

        shutil.rmtree(logs)                 # the folder gone at the dwell's start
        runner._events.sync()               # what the sync thread finds within a second
        return real_watch(until, report, wall0)
    monkeypatch.setattr(runner, "_watch", watch)
    report = runner.run()
    assert report.stopped and "removed or replaced during the run" in report.stop_reason
    assert report.bed_time_h < 0.1          # not the whole hour

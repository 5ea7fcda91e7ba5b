"""Where an interrupted turning programme goes on (``cradle schedule PROG --resume DIR``).

The runner (:class:`runtime.schedule.ScheduleRunner`) writes its event log
``schedule.jsonl`` as it goes: a first record naming the patient and the programme
(:func:`runtime.schedule.programme_record`) with the wall clock at the programme's start,
a record for each step reached, and a last record when it ends. A programme is a fixed timetable in programme
time: its step ``k`` (counting the repeats) is due at

    due_k = sum_{j < k} dwell_(j mod n)          [s]

and the programme ends at its duration, whenever the steps were really reached (a late
step does not shift the next ones: the runner adds each dwell to the due time, not to the
clock). So a programme that a crash, a pulled plug or the operator's stop ended goes on at
the step its timetable holds now, until that step's due end (with less than
:data:`runtime.schedule.MIN_LEFT_S` of it left, at the next step, early):

* on the serial bed programme time is the wall clock: ``elapsed = now - start`` with
  ``start`` the wall clock at the programme's first start (carried through every resume);
* on the virtual bed, bed time passes only while a programme runs: ``elapsed`` is the last
  record's time.

Where the patient lies is measured then, as at any start
(:meth:`runtime.schedule.ScheduleRunner.take_the_start`): a step already held is not moved
to again. On the serial bed the runner takes the programme time from the wall clock
again when it begins (the planning and the serial bed's question take their time).
Refused (:class:`planner.errors.DataError`, exit 2, before anything moves): a folder without
an event log, a log of another programme, another patient or another bed, a programme that
completed, one whose duration has passed or ends within a minute, an edited or damaged log.
"""

from __future__ import annotations

import math
from pathlib import Path

from planner.errors import DataError

from .recorder import read_log
from .schedule import ResumePoint, programme_record, resume_step

EVENT_LOG = "schedule.jsonl"
"""The runner's event log in its log folder."""


def _number(value, what: str, path: Path) -> float:
    """``value`` as a finite float, else a :class:`DataError` naming ``what`` in ``path``
    (an edited or damaged log)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(f"{path}: {what} is {str(value)[:40]!r}, not a number the runner writes",
                        hint="the log is damaged or edited: start the programme anew")
    return float(value)


def _records(log_dir: str | Path) -> tuple[Path, list[dict]]:
    folder = Path(log_dir)
    path = folder / EVENT_LOG if folder.is_dir() else folder
    if not path.is_file():
        # a programme started again in the same folder moved the earlier one's files into
        # earlier-<time> (runtime.schedule.move_earlier_logs): name the newest there
        earlier = sorted(folder.glob(f"earlier-*/{EVENT_LOG}"),
                         key=lambda p: p.stat().st_mtime) if folder.is_dir() else []
        raise DataError(f"{log_dir} holds no event log of a programme ({EVENT_LOG})"
                        + (f"; the newest earlier programme's is in {earlier[-1].parent}"
                           if earlier else ""),
                        hint="give the log folder of the programme to resume (its path is "
                             "in the schedule's last line and in audit.jsonl)")
    return path, read_log(path)


def resume_point(log_dir: str | Path, schedule, patient_fingerprint: str, bed: str,
                 now_wall: float, patient_id: str | None = None) -> ResumePoint:
    """Where the programme ``schedule`` whose event log is in ``log_dir`` (the folder or
    the file) goes on, for the patient of ``patient_fingerprint`` (and ``patient_id``, the
    profile's identity, None when there is none) on the ``bed`` (``serial`` or ``sim``) at
    the wall clock ``now_wall`` [s since the epoch] (the module docstring). Raises
    :class:`~planner.errors.DataError` when it cannot go on."""
    path, records = _records(log_dir)
    head = records[0] if records else {}
    if "programme" not in head or "patient_fingerprint" not in head:
        raise DataError(f"{path} is not the event log of a programme (its first record "
                        "names no programme and no patient)",
                        hint="give the log folder of the programme to resume")
    if head["programme"] != programme_record(schedule):
        raise DataError(f"{path} is the log of another programme than the one given",
                        hint="resume with the programme file that was running")
    if head["patient_fingerprint"] != patient_fingerprint:
        raise DataError(f"{path} is the log of another patient's programme (the patient's "
                        "fingerprint differs)", hint="resume with the patient who was on the "
                                                     "bed, or start the programme anew")
    if head.get("patient_id") != patient_id:
        # two patients of the same measurements share a fingerprint: the identity tells them
        # apart, as cradle execute compares a plan's
        raise DataError(f"{path} is the programme of patient id {head.get('patient_id')!r}, "
                        f"not of {patient_id!r}", hint="resume with the patient who was on "
                                                       "the bed, or start the programme anew")
    if head.get("bed", bed) != bed:
        raise DataError(f"{path} is the log of a programme on the {head['bed']} bed, not "
                        f"the {bed} one", hint="resume it on the bed it ran on")
    end = next((r for r in records if r.get("end")), None)
    if end is not None and not (end.get("halted") or end.get("stopped")):
        raise DataError(f"the programme of {path} completed: there is nothing to resume",
                        hint="start the programme anew (without --resume)")
    start = head.get("programme_start_wall", head.get("wall_time"))
    if start is None:
        raise DataError(f"{path} does not say when the programme started (a log of an older "
                        "cradle)", hint="start the programme anew")
    start = _number(start, "programme_start_wall", path)
    if bed == "serial":
        elapsed = float(now_wall) - start
    else:      # bed time passes only while the programme runs
        elapsed = 3600 * max(_number(r.get("t_h", 0.0), f"t_h of record {i + 1}", path)
                             for i, r in enumerate(records))
    if elapsed < 0:
        raise DataError(f"{path} says the programme started {-elapsed:.0f} s from now, in "
                        "the future (the clock changed, or the log was edited?)",
                        hint="start the programme anew")
    if elapsed >= schedule.duration:
        raise DataError(f"the programme of {path} ended {(elapsed - schedule.duration) / 60:.0f} "
                        f"min ago (its duration, {schedule.duration / 3600:g} h, has passed)",
                        hint="start the programme anew (without --resume)")
    at = resume_step(schedule, elapsed)
    if at is None:
        raise DataError(f"the programme of {path} ends within a minute: there is "
                        "nothing to resume", hint="start the programme anew (without "
                                                  "--resume)")
    k, due = at
    before = head.get("resumed_from")
    resumes = 0 if not isinstance(before, dict) else \
        int(_number(before.get("resumes", 0), "resumed_from.resumes", path)) + 1
    reached = [int(_number(r["step"], f"step of record {i + 1}", path))
               for i, r in enumerate(records) if "step" in r and "position" in r]
    return ResumePoint(k, due, elapsed, start, str(path), resumes,
                       max(reached) if reached else None)

"""The picture of a turning programme's event log (``cradle replay DIR/schedule.jsonl``):
where the patient was held over the programme's hours, against its timetable.

The held position is the signed tilt [deg], left positive (the sign of ``phi``,
:attr:`planner.tasks.Task.sign`), supine 0: from each step's record (the time it was
reached, after its motion) to the next record or the programme's end. The timetable is the
programme's own (:func:`runtime.schedule.step_due_at`: step ``k`` due at the sum of
the dwells before it), from the programme's start, or from the step a resumed programme went
on at. A step reached more than :data:`runtime.schedule.OVERDUE_S` after its due time is
marked late. matplotlib is imported lazily (:func:`planner.plots.pyplot`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.errors import DataError
from planner.plots import pyplot, save_figure


def _signed_deg(position: str, angle_deg) -> float:
    if position == "supine":
        return 0.0
    return float(angle_deg) if position == "left" else -float(angle_deg)


def schedule_timeline(records: list[dict]) -> dict:
    """From a programme's event log (its records, :func:`runtime.recorder.read_log`):
    ``held`` ``(t_h, deg)`` arrays (a step function: the signed tilt held from each step
    record's time), ``timetable`` ``(t_h, deg)`` (the programme's steps at their due times,
    to its duration), ``late`` (the times [h] of steps reached late), ``start_h`` (the
    programme time the log begins at: 0, or where a resumed programme went on), ``end_h``
    and ``ended`` (``completed``, ``stopped: ...``, ``HALTED: ...``, or ``the log ends
    without the programme's end`` for a programme killed or cut off)."""
    from .schedule import OVERDUE_S

    head = records[0] if records else {}
    prog = head.get("programme")
    if not isinstance(prog, dict) or not isinstance(prog.get("steps"), list) or not prog["steps"]:
        raise DataError("the log names no programme (its first record)",
                        hint="give a schedule's event log (schedule.jsonl)")
    steps = [r for r in records[1:] if "step" in r and "position" in r]
    end = next((r for r in records if r.get("end")), None)
    try:
        start_h = float(head.get("t_h", 0.0))
        dwells_h = [float(st["dwell_min"]) / 60 for st in prog["steps"]]
        angles = [_signed_deg(st["position"], st["angle_deg"]) for st in prog["steps"]]
        duration_h = float(prog["duration_h"])
        t_held = [float(r["t_h"]) for r in steps]
        held = [_signed_deg(r["position"], r["angle_deg"]) for r in steps]
        late = [float(r["t_h"]) for r in steps if float(r.get("late_s", 0.0)) > OVERDUE_S]
        end_h = float(end["t_h"]) if end is not None else max([start_h, *t_held])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"a record of the programme's log is not as the runner writes it: "
                        f"{exc!r}", hint="the log is damaged or edited") from None
    # the timetable from the step the log begins with (a resumed programme: its first step's)
    k = int(steps[0]["step"]) if steps else 0
    cycle = sum(dwells_h)
    due = (k // len(dwells_h)) * cycle + sum(dwells_h[:k % len(dwells_h)])
    tt, ta = [], []
    while due < duration_h:
        tt.append(due)
        ta.append(angles[k % len(angles)])
        due += dwells_h[k % len(dwells_h)]
        k += 1
    tt.append(duration_h)
    ta.append(ta[-1] if ta else 0.0)
    if end is None:
        ended = "the log ends without the programme's end (killed, or the power lost?)"
    elif end.get("halted"):
        ended = f"HALTED: {end.get('halt_reason')}"
    elif end.get("stopped"):
        ended = f"stopped: {end.get('stop_reason') or 'on request'}"
    else:
        ended = "completed"
    t_held.append(end_h)
    held.append(held[-1] if held else 0.0)
    return {"held": (np.array(t_held), np.array(held)), "timetable": (np.array(tt), np.array(ta)),
            "late": np.array(late), "start_h": start_h, "end_h": end_h, "ended": ended}


def schedule_figure(records: list[dict], path: str | Path, title: str = "",
                    timeline: dict | None = None) -> Path:
    """The held tilt against the timetable over the programme's hours (the module
    docstring), saved to ``path``; ``timeline``: :func:`schedule_timeline` of ``records``
    when the caller has it already."""
    tl = timeline or schedule_timeline(records)
    # hours, or minutes for a programme shorter than two hours
    scale, unit = (1.0, "h") if float(tl["timetable"][0][-1]) >= 2.0 else (60.0, "min")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(12, 4.5))
    t, a = tl["timetable"]
    ax.step(scale * t, a, where="post", color="0.6", ls="--", lw=1.5, label="timetable")
    t, a = tl["held"]
    ax.step(scale * t, a, where="post", color="C0", lw=2.5, label="held (from each step reached)")
    if len(tl["late"]):
        ax.plot(scale * tl["late"], np.interp(tl["late"], t, a), "v", color="C3", ms=9,
                label="late")
    ax.axvline(scale * tl["end_h"], color="C3" if "HALTED" in tl["ended"] else "k", lw=1)
    ax.set_xlim(scale * min(tl["start_h"], float(tl["timetable"][0][0])),
                scale * float(tl["timetable"][0][-1]))
    ax.set_xlabel(f"programme time [{unit}]")
    ax.set_ylabel("tilt [deg] (left +, right -; 0 supine)")
    head = records[0]
    resumed = head.get("resumed_from")
    words = f" (resumed at step {int(resumed['step']) + 1})" if isinstance(resumed, dict) else ""
    ax.set_title(f"{title} {tl['ended'][:90]}{words}".strip())
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)

"""The turning schedule (thesis 3.1.2 C, the task planner): a repeating programme of
positions and dwell times, planned and executed in turn.

A programme is a list of steps ``(position, angle, dwell)``: ``supine``, ``left`` or
``right``, the tilt [rad] and the dwell [s] (1 to 360 minutes; the thesis's example is 30
minutes each of supine, left and right). The runner moves the patient from the current
position to the next (supine -> side: a turn; side -> supine: back; side -> other side:
back, then a turn), holds for the dwell while it keeps watching the patient (every
:data:`WATCH_INTERVAL_S` of bed time) and re-centres them when they drift towards an edge,
and reports turns done, due and overdue. Plans are made once per transition and re-used
(the planner's check runs on each). A stop request (SIGINT/SIGTERM in the CLI) ends it
cleanly after the current motion has come to rest.

``time_scale``: bed time runs this many times faster than the wall clock (the virtual bed
runs as fast as it can; the runner waits when it would run ahead of the scale).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner import planfile
from planner.errors import CradleError, DataError, ParameterError
from planner.model.trajectory import edge_distances
from planner.params import Limits, Patient, read_toml
from planner.planning import Planner
from planner.tasks import Task

from .executor import Executor
from .interface import chest_to_centre
from .recorder import FlightRecorder
from .sim.scenario import Scenario
from .sim.virtual_bed import VirtualBed

POSITIONS = ("supine", "left", "right")
MAX_STEPS = 100
"""Most steps a programme may have."""
DWELL_MIN_S, DWELL_MAX_S = 60.0, 360 * 60.0
WATCH_INTERVAL_S = 10.0
"""How often the patient is looked at during a dwell [s of bed time]."""
RECENTER_DRIFT_M = 0.03
"""A patient whose centre drifted this far from the bed's centre line is re-centred [m]."""
OVERDUE_S = 300.0
"""A turn that starts more than this after it was due counts as overdue [s]."""


@dataclass(frozen=True)
class Step:
    """One programme step: ``position``, ``angle`` [rad], ``dwell`` [s]."""

    position: str
    angle: float
    dwell: float

    def __post_init__(self):
        if self.position not in POSITIONS:
            raise ParameterError("schedule.step.position", self.position,
                                 f"must be one of {', '.join(POSITIONS)}")
        if not (math.isfinite(self.angle) and 0 < self.angle <= math.radians(80)):
            raise ParameterError("schedule.step.angle_deg", math.degrees(self.angle),
                                 "must lie in (0, 80]")
        if not (math.isfinite(self.dwell) and DWELL_MIN_S <= self.dwell <= DWELL_MAX_S):
            raise ParameterError("schedule.step.dwell_min", self.dwell / 60, "must lie in [1, 360] minutes")


@dataclass(frozen=True)
class Schedule:
    """The programme, repeated until ``duration`` [s] of bed time has passed."""

    steps: tuple[Step, ...]
    duration: float = 24 * 3600.0

    @classmethod
    def from_toml(cls, path: str | Path) -> Schedule:
        """``duration_h = 24`` and ``[[step]] position = "left", angle_deg = 30, dwell_min = 30``."""
        data = read_toml(path, "schedule file")

        def num(name, value):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(name, value, "must be a number"
                                     + (", not a string" if isinstance(value, str) else ""))
            return float(value)

        raw_steps = data.pop("step", [])
        if not isinstance(raw_steps, list):
            raise ParameterError("schedule.step", raw_steps, "must be a list of [[step]] tables")
        if len(raw_steps) > MAX_STEPS:
            raise ParameterError("schedule.step", len(raw_steps), f"at most {MAX_STEPS} steps")
        steps = []
        for raw in raw_steps:
            if not isinstance(raw, dict):
                raise ParameterError("schedule.step", raw, "each step must be a [[step]] table")
            bad = set(raw) - {"position", "angle_deg", "dwell_min"}
            if bad:
                raise ParameterError(f"schedule.step.{sorted(bad)[0]}", raw, "unknown key")
            position = raw.get("position", "supine")
            if not isinstance(position, str):
                raise ParameterError("schedule.step.position", position,
                                     f"must be one of {', '.join(POSITIONS)}")
            angle = num("schedule.step.angle_deg", raw.get("angle_deg", 30))
            dwell = num("schedule.step.dwell_min", raw.get("dwell_min", 30))
            steps.append(Step(position, math.radians(angle), 60.0 * dwell))
        if not steps:
            raise ParameterError("schedule.step", [], "the programme needs at least one [[step]]")
        hours = num("schedule.duration_h", data.pop("duration_h", 24))
        if data:
            k = sorted(data)[0]
            raise ParameterError(f"schedule.{k}", data[k], "unknown key")
        if not (math.isfinite(hours) and 0 < hours <= 24 * 14):
            raise ParameterError("schedule.duration_h", hours, "must lie in (0, 336]")
        return cls(tuple(steps), hours * 3600.0)

    @classmethod
    def thesis(cls) -> Schedule:
        """The thesis's example: 30 minutes each on the back, the left and the right."""
        return cls((Step("supine", math.radians(30), 1800.0), Step("left", math.radians(30), 1800.0),
                    Step("right", math.radians(30), 1800.0)))


@dataclass
class ScheduleReport:
    turns_done: int = 0
    turns_due: int = 0
    overdue: int = 0
    recenterings: int = 0
    max_slip_mm: float = 0.0
    limit_violations: int = 0
    log_lines: int = 0
    halted: bool = False
    halt_reason: str | None = None
    stopped: bool = False
    stop_reason: str | None = None
    bed_time_h: float = 0.0
    events: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("events")
        return d


class ScheduleRunner:
    """Runs a :class:`Schedule` on the virtual bed."""

    def __init__(self, schedule: Schedule, patient: Patient | None = None,
                 limits: Limits | None = None, scenario: Scenario | None = None,
                 time_scale: float = 600.0, log_dir: str | Path = "schedule-logs",
                 planner: Planner | None = None, progress: Callable[[str], None] | None = None,
                 tick_hook: Callable | None = None):
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ParameterError("--time-scale", time_scale, "must be a finite number > 0")
        self.schedule = schedule
        self.patient = patient or Patient()
        self.limits = limits or Limits()
        self.scenario = scenario or Scenario()
        self.time_scale = time_scale
        self.log_dir = Path(log_dir)
        self.planner = planner or Planner()
        self.progress = progress or (lambda m: None)
        self.stop_requested = False
        self.stop_reason: str | None = None
        self.tick_hook = tick_hook
        """Passed to every :class:`~runtime.executor.Executor` (the CLI's operator stop)."""
        self._plans: dict = {}
        self.position = "supine"
        self.angle = 0.0

    def request_stop(self, reason: str | None = None) -> None:
        """End the programme: after the current motion (or, with the CLI's operator stop,
        through the motion's controlled stop) and at once during a dwell. ``reason`` (e.g.
        "operator stop (SIGINT)") goes into the report."""
        self.stop_requested = True
        if reason is not None and self.stop_reason is None:
            self.stop_reason = reason

    # ------------------------------------------------------------------ helpers
    def _plan(self, task: Task) -> dict:
        key = (task.kind, task.side, round(task.angle, 6), round(task.x_start, 3))
        if key not in self._plans:
            self.progress(f"planning {task.kind} {task.side} {math.degrees(task.angle):.0f} deg "
                          f"from x = {task.x_start:+.3f} m")
            result = self.planner.plan(task, self.patient, self.limits)
            if not result.summary["valid"]:
                raise CradleError(f"the {task.kind} plan fails its check",
                                  hint="relax the limits or change the programme")
            path = planfile.save(result.doc, self.log_dir / f"plan_{len(self._plans):02d}.json")
            self._plans[key] = planfile.load(path)
        return self._plans[key]

    def _measured_x(self) -> float:
        tr = self.bed.read_tracker()
        if tr is None:
            self.bed.wait_until(self.bed.now() + 0.05)
            tr = self.bed.read_tracker()
        return float(chest_to_centre(tr, self.bed.tracker_mount)[0]) if tr else 0.0

    def _move(self, task: Task, report: ScheduleReport) -> bool:
        """Plan (or re-use) and execute ``task``; False when it could not be done, with the
        reason in the report (the schedule then stops and calls for the caregiver)."""
        n = len(report.events)
        try:
            doc = self._plan(task)
            ex = Executor(doc, self.bed, patient=self.patient, limits=self.limits,
                          model=self.planner.model, log_path=self.log_dir / f"run_{n:03d}.jsonl",
                          tick_hook=self.tick_hook)
            s = ex.run().summary
        except CradleError as exc:
            report.halted, report.halt_reason = True, f"{task.kind}: {exc.one_line()}"
            report.events.append({"t_h": self.bed.now() / 3600, "task": task.kind, "refused": exc.one_line()})
            return False
        report.log_lines += s["ticks"]
        report.limit_violations += s["limit_violations"]
        report.max_slip_mm = max(report.max_slip_mm, 1e3 * self.bed.slip_total)
        report.events.append({"t_h": self.bed.now() / 3600, "task": task.kind, "side": task.side,
                              "final_error_mm": s["final_error_mm"], "halted": s["halted"]})
        if s["halted"]:
            report.halted, report.halt_reason = True, s["halt_reason"]
            return False
        return True

    def _transition(self, target: Step, report: ScheduleReport) -> bool:
        tasks = []
        if self.position != "supine" and target.position != self.position:
            tasks.append(Task("supine", self.position, self.angle))
        if target.position != "supine" and target.position != self.position:
            tasks.append(Task("turn", target.position, target.angle))
        for task in tasks:
            x = round(self._measured_x(), 2)
            task = Task(task.kind, task.side, task.angle, 0.0, x)
            if not self._move(task, report):
                return False
        self.position, self.angle = target.position, target.angle
        return True

    def _watch(self, until: float, report: ScheduleReport, wall0: float) -> bool:
        while self.bed.now() < until and not self.stop_requested:
            t = min(until, self.bed.now() + WATCH_INTERVAL_S)
            self.bed.fast_forward(t)
            self._pace(wall0)
            x = self._measured_x()
            pose = np.array([x, 0.0, self.bed.p_true[2], 0.0])
            edges = np.asarray(edge_distances(pose, self.patient.vector(), self.planner.bed))
            near_edge = float(np.min(edges)) < 2 * self.limits.edge_margin
            if abs(x) > RECENTER_DRIFT_M or near_edge:
                self.progress(f"patient drifted to x = {x:+.3f} m at {self.bed.now() / 3600:.2f} h: "
                              "re-centring")
                report.recenterings += 1
                side, angle = self.position, self.angle
                if side != "supine" and not self._move(
                        Task("supine", side, angle, 0.0, round(x, 2)), report):
                    return False
                x = round(self._measured_x(), 2)
                if abs(x) > 0.005 and not self._move(Task("recenter", x_start=x), report):
                    return False
                if side != "supine" and not self._move(Task("turn", side, angle), report):
                    return False
        return True

    def _pace(self, wall0: float) -> None:
        ahead = self.bed.now() / self.time_scale - (time.monotonic() - wall0)
        if ahead > 0:
            time.sleep(min(ahead, 1.0))

    # ------------------------------------------------------------------ run
    def run(self) -> ScheduleReport:
        report = ScheduleReport()
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"cannot create the log folder {self.log_dir}: {exc}",
                            hint="choose a writable --log-dir") from None
        spec_start = np.array([0.0, 0.0, 0.0, self.limits.alpha_max])
        from planner.tasks import hang_height

        spec_start[1] = hang_height(self.patient, self.planner.bed, self.limits, 0.0)
        self.bed = VirtualBed(self.planner.model, self.patient, self.limits, self.scenario, spec_start,
                              self.planner.forward)
        events = FlightRecorder(self.log_dir / "schedule.jsonl")
        wall0 = time.monotonic()
        due = 0.0
        k = 0
        try:
            while due < self.schedule.duration and not self.stop_requested:
                step = self.schedule.steps[k % len(self.schedule.steps)]
                report.turns_due += 1
                late = self.bed.now() - due
                if late > OVERDUE_S:
                    report.overdue += 1
                if step.position != self.position:
                    if not self._transition(step, report):
                        break
                    report.turns_done += 1
                else:
                    report.turns_done += 1  # nothing to move: the position is already held
                events.append({"t_h": self.bed.now() / 3600, "step": k, "position": step.position,
                               "late_s": max(late, 0.0), "slip_mm": 1e3 * self.bed.slip_total})
                self.progress(f"{self.bed.now() / 3600:6.2f} h: {step.position} for "
                              f"{step.dwell / 60:.0f} min (step {k + 1})")
                due += step.dwell
                if not self._watch(due, report, wall0):
                    break
                k += 1
        finally:
            report.stopped = self.stop_requested
            report.stop_reason = self.stop_reason
            report.bed_time_h = self.bed.now() / 3600
            events.append({"t_h": report.bed_time_h, "end": True, **report.to_dict()})
            events.close()
            report.log_lines += events.lines
        return report

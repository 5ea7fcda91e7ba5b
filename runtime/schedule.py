"""The turning schedule (thesis 3.1.2 C, the task planner): a repeating programme of
positions and dwell times, planned and executed in turn.

A programme is a list of steps ``(position, angle, dwell)``: ``supine``, ``left`` or
``right``, the tilt [rad] (none for supine: a supine step that names an angle is refused)
and the dwell [s] (1 to 360 minutes; the thesis's example is 30 minutes each of supine,
left and right). The runner moves the patient from the current position to the next
(supine -> side: a turn; side -> supine: back; side -> other side: back, then a turn),
holds for the dwell while it keeps watching the patient (every :data:`WATCH_INTERVAL_S` of
bed time) and re-centres them when they drift towards an edge, and reports turns done, due
and overdue. Where the patient lies when the programme starts is measured
(:meth:`ScheduleRunner.take_the_start`: supine, one of the programme's turns, or refused).
Every motion of the programme is planned before anything moves
(:meth:`ScheduleRunner.plan_programme`: a step that cannot be planned is refused at once,
:class:`ProgrammeInfeasible`) and re-used (the planner's check runs on each) — from the
bed's centre: a patient found 5 mm or more off it when a motion is due, and a re-centring,
are planned then, for where the patient lies (a step that cannot be planned from there
halts the programme with the patient at rest); a step to the side the patient lies on at
another angle goes back to supine and turns anew. The programme ends at its duration,
within a dwell too. A stop request (SIGINT/SIGTERM in the CLI) ends it cleanly after the
current motion has come to rest, and starts no motion after it. Earlier files in the log
folder (a previous schedule's plans, runs and event log) are moved into a folder
``earlier-<time>`` inside it, never written over.

``time_scale``: bed time runs this many times faster than the wall clock (the virtual bed
runs as fast as it can; the runner waits when it would run ahead of the scale).

The bed. By default the runner builds the virtual bed (:class:`VirtualSession`); on the
real bed (``cradle schedule --tracker PATH --motors PATH``, :class:`SerialSession`) time is
the wall clock (``time_scale`` 1), each motion is one :func:`~runtime.serial_bed.
execute_on_serial` (the ports opened, the plan verified and its start checked against the
measured patient by the executor, the drives disabled with the brakes on once the joints
are at rest, the ports closed), and during a dwell the tracker is read on ports opened
without enabling the drives (no watchdog runs; the brakes hold the sheet). The slip of a
real patient is not measured: ``max_slip_mm`` is None there.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner import planfile
from planner.errors import CradleError, DataError, ParameterError
from planner.model.trajectory import edge_distances
from planner.params import Limits, Patient, check_turn_deg, read_toml
from planner.planning import Planner
from planner.tasks import Task, start_of_plan_end
from planner.unit_mistakes import unit_mistake

from .executor import Executor
from .interface import chest_to_centre
from .recorder import FlightRecorder
from .sim.scenario import Scenario
from .sim.virtual_bed import VirtualBed

logger = logging.getLogger(__name__)

POSITIONS = ("supine", "left", "right")
CHAIN_TOLERANCE_M = 0.005
"""A return to supine chains onto the last turn's end while the measured centre is this
close to it [m] ..."""
CHAIN_TOLERANCE_RAD = math.radians(1.0)
"""... and the inclination this close [rad]."""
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
        if not math.isfinite(self.angle):
            raise ParameterError("schedule.step.angle_deg", self.angle, "must be a number")
        check_turn_deg("schedule.step.angle_deg", round(math.degrees(self.angle), 9))
        if not (math.isfinite(self.dwell) and DWELL_MIN_S <= self.dwell <= DWELL_MAX_S):
            minutes = self.dwell / 60
            found = unit_mistake(minutes, DWELL_MIN_S / 60, DWELL_MAX_S / 60, "min")
            hint = f" ({found[0]}? {minutes:g} s is {found[1]:g} min)" if found else ""
            raise ParameterError("schedule.step.dwell_min", minutes,
                                 f"must lie in [1, 360] minutes{hint}")


def step_angle_deg(step: Step) -> float | None:
    """The step's tilt in degrees, rounded to 0.1 mdeg (None for supine: no tilt)."""
    return None if step.position == "supine" else round(math.degrees(step.angle), 4)


@dataclass(frozen=True)
class ResumePoint:
    """Where a programme goes on: its step ``step`` (counting the repeats from 0), due at
    programme time ``due_s`` [s], programme time now ``elapsed_s`` [s], the wall clock at the
    programme's first start ``start_wall`` [s since the epoch], the event log it was read
    from (``log``), how many times the programme had been resumed before (``resumes``) and
    the last step it had reached (``last_step``, None: none)."""

    step: int
    due_s: float
    elapsed_s: float
    start_wall: float
    log: str
    resumes: int = 0
    last_step: int | None = None

    @property
    def steps_missed(self) -> int:
        """The timetable's steps that came and went while the programme was interrupted
        (a patient left in one position through them: said in the report)."""
        return max(self.step - (-1 if self.last_step is None else self.last_step) - 1, 0)

    def to_dict(self) -> dict:
        return {"log": self.log, "step": self.step, "due_h": self.due_s / 3600,
                "elapsed_h": self.elapsed_s / 3600, "resumes": self.resumes,
                "last_step": self.last_step, "steps_missed": self.steps_missed}


def duration_text(seconds: float) -> str:
    """``25 s`` below two minutes, else ``12 min``."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def programme_record(schedule) -> dict:
    """The programme as the event log names it (the runner's first record, compared by
    :func:`runtime.schedule_resume.resume_point`): ``duration_h`` and each step's
    ``position``, ``angle_deg`` (None for supine) and ``dwell_min``."""
    return {"duration_h": schedule.duration / 3600, "steps": [
        {"position": st.position, "angle_deg": step_angle_deg(st), "dwell_min": st.dwell / 60}
        for st in schedule.steps]}


MIN_LEFT_S = 60.0
"""A step with less than this left of its dwell [s] (the shortest dwell,
:data:`DWELL_MIN_S`) is not resumed: the programme goes on at the next
step, that much early (found on the virtual bed: resumed with 3 s left of a turn to the
left, the patient was turned and returned at once)."""


def step_due_at(schedule, elapsed_s: float) -> tuple[int, float]:
    """The step ``k`` (counting the repeats) of the timetable under way at programme time
    ``elapsed_s`` [s], and its due time ``due_k`` [s] (:mod:`runtime.schedule_resume`):
    ``due_k <= elapsed_s < due_k + dwell_k``."""
    dwells = [st.dwell for st in schedule.steps]
    cycle = sum(dwells)
    laps = math.floor(elapsed_s / cycle)
    k, due = laps * len(dwells), laps * cycle
    while due + dwells[k % len(dwells)] <= elapsed_s:
        due += dwells[k % len(dwells)]
        k += 1
    return k, due


def resume_step(schedule, elapsed_s: float) -> tuple[int, float] | None:
    """The step a programme interrupted goes on at, at programme time ``elapsed_s`` [s]:
    :func:`step_due_at`'s, or the next one when less than :data:`MIN_LEFT_S` is left of it;
    None when that lies at or past the programme's duration (nothing to go on with)."""
    if elapsed_s >= schedule.duration:
        return None
    k, due = step_due_at(schedule, elapsed_s)
    dwell = schedule.steps[k % len(schedule.steps)].dwell
    if due + dwell - elapsed_s < MIN_LEFT_S:      # the next step, a little early
        k, due = k + 1, due + dwell
    return None if due >= schedule.duration else (k, due)


def step_label(step: Step) -> str:
    """``supine``, or ``left 30 deg``: what a step holds, in words."""
    return "supine" if step.position == "supine" else f"{step.position} {step_angle_deg(step):g} deg"


def _step_of(raw, num) -> Step:
    """One ``[[step]]`` table of a schedule file as a :class:`Step` (``num`` the file's number
    check); its position must be given (found by a hostile test: a step without one was
    supine, so ``angle_deg = 30`` alone was refused as "a supine step has no angle", and a
    step with only ``dwell_min`` held the patient flat)."""
    if not isinstance(raw, dict):
        raise ParameterError("schedule.step", raw, "each step must be a [[step]] table")
    bad = set(raw) - {"position", "angle_deg", "dwell_min"}
    if bad:
        k = sorted(bad)[0]
        raise ParameterError(f"schedule.step.{k}", raw[k], "unknown key; a step's keys "
                             "are position, angle_deg and dwell_min")
    if "position" not in raw:
        raise ParameterError("schedule.step.position", None,
                             f"missing: each step names its position ({', '.join(POSITIONS)})")
    position = raw["position"]
    if not isinstance(position, str):
        raise ParameterError("schedule.step.position", position,
                             f"must be one of {', '.join(POSITIONS)}")
    if position == "supine" and "angle_deg" in raw:
        # the patient lies flat: an angle here was meant for another step (a
        # programme "supine 30" would otherwise hold the patient flat, silently)
        raise ParameterError("schedule.step.angle_deg", raw["angle_deg"],
                             "a supine step has no angle: remove angle_deg, or give "
                             "the step a side (position = \"left\" or \"right\")")
    angle = num("schedule.step.angle_deg", raw.get("angle_deg", 30))
    dwell = num("schedule.step.dwell_min", raw.get("dwell_min", 30))
    if not math.isfinite(60.0 * dwell):     # named as typed (1e308 was shown as inf)
        raise ParameterError("schedule.step.dwell_min", dwell, "must lie in [1, 360] minutes")
    return Step(position, math.radians(angle), 60.0 * dwell)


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
        for n, raw in enumerate(raw_steps, 1):
            try:
                steps.append(_step_of(raw, num))
            except ParameterError as exc:  # which step (found by a hostile test: in a long
                # programme the error never said which)
                raise ParameterError(exc.name, exc.value,
                                     f"{exc.reason} (step {n} of {len(raw_steps)})") from None
        if not steps:
            raise ParameterError("schedule.step", [], "the programme needs at least one [[step]]")
        hours = num("schedule.duration_h", data.pop("duration_h", 24))
        if data:
            k = sorted(data)[0]
            raise ParameterError(f"schedule.{k}", data[k], "unknown key")
        if not (math.isfinite(hours) and DWELL_MIN_S / 3600 <= hours <= 24 * 14):
            # (a hostile test: 1e-12 h, 3.6 ns, was accepted and turned the patient)
            raise ParameterError("schedule.duration_h", hours,
                                 f"must lie in [{DWELL_MIN_S / 3600:.4g}, 336] hours (one "
                                 "minute, the shortest dwell, to two weeks)")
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
    max_slip_mm: float | None = 0.0
    """Largest accumulated slip [mm] (the virtual bed's truth; None on the real bed)."""
    limit_violations: int = 0
    log_lines: int = 0
    halted: bool = False
    halt_reason: str | None = None
    stopped: bool = False
    stop_reason: str | None = None
    bed_time_h: float = 0.0
    bed: str = "sim"
    """Which bed ran it: ``sim`` (the virtual bed) or ``serial``."""
    resumed_at_step: int | None = None
    """The step (counting from 1, with the repeats) a resumed programme went on at
    (:mod:`runtime.schedule_resume`); None for a programme run from its start."""
    steps_missed: int | None = None
    """The timetable's steps that came and went while a resumed programme was interrupted
    (:attr:`ResumePoint.steps_missed`); None for a programme run from its start."""
    events: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("events")
        return d


class VirtualSession:
    """The schedule's virtual bed: the patient hanging level at the centre (or at
    ``p_start``, ``(x_c, y_c, phi, alpha)`` [m, m, rad, rad]: where the caregivers laid
    them), bed time as fast as the runner asks (:meth:`pass_time` fast-forwards the plant)."""

    name = "sim"
    time_scale_fixed: float | None = None

    def __init__(self, planner: Planner, patient: Patient, limits: Limits, scenario: Scenario,
                 p_start=None):
        from planner.tasks import hang_height

        if p_start is None:
            start = np.array([0.0, 0.0, 0.0, limits.alpha_max])
            start[1] = hang_height(patient, planner.bed, limits, 0.0)
        else:
            start = np.asarray(p_start, float)
        self.bed = VirtualBed(planner.model, patient, limits, scenario, start, planner.forward)

    def now(self) -> float:
        return self.bed.now()

    def measure(self) -> np.ndarray | None:
        """The measured ``(x_c, y_c, phi)`` [m, m, rad] (None: no tracker record)."""
        tr = self.bed.read_tracker()
        if tr is None:
            self.bed.wait_until(self.bed.now() + 0.05)
            tr = self.bed.read_tracker()
        return None if tr is None else chest_to_centre(tr, self.bed.tracker_mount)

    def pass_time(self, t: float, stopped: Callable[[], bool]) -> None:
        self.bed.fast_forward(t)

    def execute(self, doc: dict, executor_kwargs: dict) -> dict:
        """Run ``doc`` on this bed: the executor's summary."""
        return Executor(doc, self.bed, **executor_kwargs).run().summary

    def slip_mm(self) -> float | None:
        return 1e3 * self.bed.slip_total

    def close(self) -> None:
        pass


class SerialSession:
    """The schedule on the real bed (or ``cradle emulate``) on its serial ports; see the
    module docstring. ``bed_kwargs`` go to :class:`~runtime.serial_bed.SerialBed`
    (calibration, range, latency, baud rates, the controller's timeout and retries);
    ``supervisor``, ``tracker_mount`` [m] and ``roller_home`` (the encoders' roller angles
    at ``gamma = 0`` [rad], ``cradle home``'s record, or None) to the executor."""

    name = "serial"
    time_scale_fixed: float | None = 1.0
    """Bed time is the wall clock."""
    POLL_S = 0.2
    """During a dwell a stop request is seen within this long [s]."""
    FIRST_RECORD_S = 1.0
    """How long a measurement waits for the tracker's first record [s]."""
    STALE_RECORD_S = 0.5
    """A measurement takes no tracker record older than this [s] (25 periods of the 50 Hz
    tracker): it waits :data:`FIRST_RECORD_S` for a newer one, else the tracker has fallen
    silent (found by a hostile test: with the tracker silent after the turn, every watch of
    the dwell read the turn's last record, and a patient who drifted 4 cm and rolled from
    20 to 9 deg was reported as held, the schedule completed)."""

    def __init__(self, tracker: str, motors: str, mount: tuple[float, float],
                 supervisor: Any = None, progress: Callable[[str], None] | None = None,
                 roller_home: Any = None, **bed_kwargs: Any):
        self.tracker, self.motors = tracker, motors
        self.roller_home = roller_home
        self.mount = mount
        self.supervisor = supervisor
        self.progress = progress
        self.bed_kwargs = bed_kwargs
        self.t0 = time.monotonic()
        self._watch: Any = None

    def _watch_bed(self):
        from .serial_bed import SerialBed

        if self._watch is None:
            logger.debug("opening %s and %s to watch the patient", self.tracker, self.motors)
            self._watch = SerialBed(self.tracker, self.motors, progress=self.progress,
                                    **self.bed_kwargs)
        return self._watch

    def close(self) -> None:
        """Close the watching ports (the drives were never enabled on them)."""
        if self._watch is not None:
            self._watch.close()
            self._watch = None

    def now(self) -> float:
        return time.monotonic() - self.t0

    def measure(self) -> np.ndarray | None:
        bed = self._watch_bed()
        end = bed.now() + self.FIRST_RECORD_S

        def stale(tr) -> bool:
            return tr is None or bed.now() - tr.t > self.STALE_RECORD_S

        tr = bed.read_tracker()
        while stale(tr) and bed.now() < end and not bed.faults:
            bed.wait_until(bed.now() + 0.01)
            tr = bed.read_tracker()
        if bed.faults:
            raise WatchError(f"while watching the patient: {bed.fault_reason}",
                             hint="check the cable; cradle status")
        if tr is not None and stale(tr):
            raise WatchError(f"the tracker's newest record is {bed.now() - tr.t:.1f} s old: "
                             "it has fallen silent, and where the patient lies is not known",
                             hint="check the tracker's cable and power; cradle status")
        return None if tr is None else chest_to_centre(tr, self.mount)

    def pass_time(self, t: float, stopped: Callable[[], bool]) -> None:
        bed = self._watch_bed()
        while self.now() < t and not stopped():
            bed.wait_until(bed.now() + min(self.POLL_S, t - self.now()))
            bed.read_tracker()

    def execute(self, doc: dict, executor_kwargs: dict) -> dict:
        """Run ``doc`` like ``cradle execute`` on the serial bed (the watching ports closed
        first): the executor's summary."""
        from .serial_bed import execute_on_serial

        self.close()
        kw = dict(executor_kwargs)
        kw.pop("model", None)
        kw.pop("limits", None)     # the plan's own (the runner planned with them)
        return execute_on_serial(doc, self.tracker, self.motors, "qp", kw.pop("log_path"),
                                 self.progress, kw.pop("tick_hook"), patient=kw.pop("patient"),
                                 supervisor=self.supervisor, tracker_mount=self.mount,
                                 roller_home=self.roller_home, **self.bed_kwargs).summary

    def slip_mm(self) -> float | None:
        return None


OUTPUT_PATTERNS = ("schedule.jsonl", "plan_[0-9][0-9].json", "run_[0-9][0-9][0-9].jsonl")
"""The files a schedule writes into its log folder: its event log, its plans, its runs."""


def earlier_outputs(log_dir: Path) -> list[Path]:
    """The files in ``log_dir`` that a schedule would write over (:data:`OUTPUT_PATTERNS`)."""
    return sorted(p for pattern in OUTPUT_PATTERNS for p in log_dir.glob(pattern)
                  if p.is_file() or p.is_symlink())


def move_earlier_logs(log_dir: Path) -> Path | None:
    """Move the files an earlier schedule left in ``log_dir`` (or any file of the names this
    one writes) into a new folder ``earlier-<time of the newest>`` inside it, and return that
    folder (None: nothing to move). Before, a second schedule with the same folder wrote over
    the first one's plans, runs and event log, leaving a mix of two patients' files."""
    old = earlier_outputs(log_dir)
    if not old:
        return None
    from .recorder import being_written

    busy = [p for p in old if being_written(p)]
    if busy:     # found by a hostile test: moving them stopped a running schedule or execute
        raise DataError(f"the log folder {log_dir} is in use: {busy[0].name} is being written by "
                        "a cradle run now", hint="give another --log-dir, or wait for that run "
                        "to end")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(max(p.lstat().st_mtime for p in old)))
    dest = log_dir / f"earlier-{stamp}"
    k = 1
    while dest.exists():
        k += 1
        dest = log_dir / f"earlier-{stamp}-{k}"
    dest.mkdir()
    for p in old:
        p.rename(dest / p.name)
    return dest


class WatchError(CradleError):
    """The patient could not be seen: no tracker record, a record too old, a device fault
    while watching. During a dwell the programme halts on it (exit 5); at the programme's
    start nothing has moved and it ends the command, exit 5 as a tracker's failure
    (:class:`runtime.drivers.flock_of_birds.TrackerError`); raised as a plain
    :class:`CradleError` (the start's measurement as first written, session 27) it was exit 1,
    a code the CLI does not document."""

    exit_code = 5


class ProgrammeInfeasible(CradleError):
    """A step of the programme that cannot be planned, found before anything moves
    (:meth:`ScheduleRunner.plan_programme`): ``step`` the step in words, ``cause`` the
    planner's error; the exit code is the cause's (3 for an infeasible turn)."""

    exit_code = 3

    def __init__(self, step: str, cause: CradleError):
        self.step, self.cause = step, cause
        self.exit_code = cause.exit_code
        super().__init__(f"the programme's step {step} cannot be planned, nothing has moved: "
                         f"{cause}" + (f" ({cause.hint})" if cause.hint else ""),
                         hint="change the programme, or the patient's limits"
                         if cause.exit_code == 3 else "")


class NotWhereTheProgrammeStarts(CradleError):
    """The patient lies turned, but neither level nor at one of the programme's turns, when
    the programme starts (:meth:`ScheduleRunner.take_the_start`): refused before anything
    moves, exit 4. Carries ``phi_deg`` (the measured inclination [deg]) and ``side``."""

    exit_code = 4

    def __init__(self, phi_deg: float, side: str, turns: list[str]):
        self.phi_deg, self.side = phi_deg, side
        super().__init__(
            f"the patient lies turned {abs(phi_deg):.1f} deg to the {side}: the programme "
            f"starts from supine or from one of its turns ({', '.join(turns) or 'none'}), "
            "within the start tolerance; nothing has moved",
            hint="bring the patient back to supine first (cradle plan supine --from-bed -o "
                 "back.json, then cradle execute back.json) and start the programme again")


class ScheduleRunner:
    """Runs a :class:`Schedule` on the virtual bed, or on ``session`` (a
    :class:`SerialSession`: the real bed). ``patient_id``: the patient's identity, written
    into every plan (``cradle execute --patient`` compares it)."""

    def __init__(self, schedule: Schedule, patient: Patient | None = None,
                 limits: Limits | None = None, scenario: Scenario | None = None,
                 time_scale: float = 600.0, log_dir: str | Path = "schedule-logs",
                 planner: Planner | None = None, progress: Callable[[str], None] | None = None,
                 tick_hook: Callable | None = None, session: SerialSession | None = None,
                 patient_id: str | None = None, resume: ResumePoint | None = None):
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ParameterError("--time-scale", time_scale, "must be a finite number > 0")
        if session is not None and session.time_scale_fixed not in (None, time_scale):
            raise ParameterError("--time-scale", time_scale, f"the {session.name} bed runs in "
                                 f"real time: leave it out (or give {session.time_scale_fixed:g})")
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
        self.session: VirtualSession | SerialSession | None = session
        self.patient_id = patient_id
        self.resume = resume
        """Where an interrupted programme goes on (:mod:`runtime.schedule_resume`), or None."""
        self._offset = resume.elapsed_s if resume is not None else 0.0
        """Programme time at the session's time 0 [s]: a resumed programme goes on at its
        timetable's present time."""
        self._plans: dict = {}
        self._events: FlightRecorder | None = None
        """The schedule's event log while it runs."""
        self._last_doc: dict | None = None
        """The plan of the last motion done (a return to supine starts where it ended)."""
        self._held_phi: float | None = None
        """The inclination the last motion ended at [rad] (what a dwell's watch expects), or
        the one measured at the programme's start."""
        self._held_since = "of the last motion's end"
        """Where :attr:`_held_phi` came from, in the watch's words."""
        self.position = "supine"
        self.angle = 0.0

    @property
    def bed(self):
        """The virtual bed (:class:`~runtime.sim.virtual_bed.VirtualBed`) once running."""
        return getattr(self.session, "bed", None)

    def request_stop(self, reason: str | None = None) -> None:
        """End the programme: after the current motion (or, with the CLI's operator stop,
        through the motion's controlled stop) and at once during a dwell. ``reason`` (e.g.
        "operator stop (SIGINT)") goes into the report."""
        self.stop_requested = True
        if reason is not None and self.stop_reason is None:
            self.stop_reason = reason

    # ------------------------------------------------------------------ helpers
    def _plan(self, task: Task) -> dict:
        key = (task.kind, task.side, round(task.angle, 6), round(task.x_start, 3),
               None if task.start is None else tuple(round(v, 9) for v in task.start.p))
        if key not in self._plans:
            self.progress(f"planning {task.kind} {task.side} {math.degrees(task.angle):.0f} deg "
                          f"from x = {task.x_start:+.3f} m")
            result = self.planner.plan(task, self.patient, self.limits)
            if not result.summary["valid"]:
                raise CradleError(f"the {task.kind} plan fails its check",
                                  hint="relax the limits or change the programme")
            if self.patient_id is not None:
                result.doc["patient_id"] = self.patient_id
            path = planfile.save(result.doc, self.log_dir / f"plan_{len(self._plans):02d}.json")
            logger.debug("plan %s saved to %s", key, path)
            self._plans[key] = planfile.load(path)
        return self._plans[key]

    def plan_programme(self) -> None:
        """Plan every motion of the programme before anything moves: each side and angle it
        turns to, from the bed's centre, and the return to supine from that turn's end (the
        plans :meth:`_transition` then re-uses while the patient lies centred). Raises
        :class:`ProgrammeInfeasible` naming the first step that cannot be planned (before,
        it was found when reached: a turn infeasible with the patient's limits halted the
        programme after an hour of bed time, exit 5, with the patient left supine)."""
        turns = {(st.position, round(st.angle, 9)): st for st in self.schedule.steps
                 if st.position != "supine"}
        for step in turns.values():
            if self.stop_requested:
                break
            try:
                doc = self._plan(Task("turn", step.position, step.angle, 0.0, 0.0))
                self._plan(Task("supine", step.position, step.angle,
                                start=start_of_plan_end(doc, self.planner.model)))
            except CradleError as exc:
                raise ProgrammeInfeasible(step_label(step), exc) from None

    def take_the_start(self) -> None:
        """Where the patient lies when the programme starts, measured (before, the runner
        took every patient for supine at the start: on the serial bed a patient left turned
        20 degrees to the left was reported as held supine for the first step's whole dwell,
        and the turn counted as done): level within the supervisor's start tolerance
        (``start_tolerance_rad``, 3 deg), supine; turned to a side by one of the programme's
        turns within it, that turn (its return to supine planned from there and checked
        against the measured patient by the executor); else
        :class:`NotWhereTheProgrammeStarts`. The first dwell's watch then holds the
        measured inclination, like every later one holds the last motion's end."""
        try:
            meas = self._measured()
        except WatchError as exc:
            raise WatchError(f"where the patient lies could not be measured at the programme's "
                             f"start, nothing has moved: {exc.message}", hint=exc.hint) from None
        phi = float(meas[2])
        tol = self._start_tolerance()
        self._held_phi, self._held_since = phi, "measured at the programme's start"
        if abs(phi) <= tol:
            self.position, self.angle = "supine", 0.0
            return
        side = "left" if phi > 0 else "right"     # a left turn raises phi (Task.sign)
        turns = {(st.position, st.angle): st for st in self.schedule.steps
                 if st.position != "supine"}
        for (position, angle), st in turns.items():
            if position == side and abs(angle - abs(phi)) <= tol:
                self.position, self.angle = position, angle
                self.progress(f"the patient lies turned {math.degrees(abs(phi)):.1f} deg to "
                              f"the {side}: the programme starts from its {step_label(st)}")
                return
        raise NotWhereTheProgrammeStarts(math.degrees(phi), side,
                                         [step_label(st) for st in turns.values()])

    def _start_tolerance(self) -> float:
        """The supervisor's ``start_tolerance_rad`` [rad] (:meth:`_supervisor_config`)."""
        return self._supervisor_config().start_tolerance_rad

    def _measured(self) -> np.ndarray:
        """The measured ``(x_c, y_c, phi)``; no tracker record is a :class:`WatchError`."""
        assert self.session is not None
        pose = self.session.measure()
        if pose is None:
            raise WatchError("no tracker record to see where the patient is",
                             hint="check the tracker; cradle status")
        return np.asarray(pose, float)

    def _now(self) -> float:
        assert self.session is not None
        return self.session.now() + self._offset

    def _move(self, task: Task, report: ScheduleReport) -> bool:
        """Plan (or re-use) and execute ``task``; False when it could not be done, with the
        reason in the report (the schedule then stops and calls for the caregiver)."""
        assert self.session is not None
        n = len(report.events)
        try:
            doc = self._plan(task)
            if self.stop_requested:     # asked for while it was planned: start no motion
                return False
            s = self.session.execute(doc, {
                "patient": self.patient, "limits": self.limits, "model": self.planner.model,
                "log_path": self.log_dir / f"run_{n:03d}.jsonl", "tick_hook": self.tick_hook})
        except CradleError as exc:
            report.halted, report.halt_reason = True, f"{task.kind}: {exc.one_line()}"
            report.events.append({"t_h": self._now() / 3600, "task": task.kind, "refused": exc.one_line()})
            return False
        self._last_doc = doc if not s["halted"] else None
        # the inclination the patient is held at until the next motion (the dwell's watch)
        self._held_phi = None if s["halted"] else float(doc["samples"]["p"][-1][2])
        self._held_since = "of the last motion's end"
        report.log_lines += s["ticks"]
        report.limit_violations += s["limit_violations"]
        slip = self.session.slip_mm()
        report.max_slip_mm = None if slip is None else max(report.max_slip_mm or 0.0, slip)
        report.events.append({"t_h": self._now() / 3600, "task": task.kind, "side": task.side,
                              "final_error_mm": s["final_error_mm"], "halted": s["halted"]})
        logger.debug("%s %s done: %s", task.kind, task.side, {k: s[k] for k in (
            "final_error_mm", "final_error_deg", "halted", "halt_reason")})
        if s["halted"]:
            report.halted, report.halt_reason = True, s["halt_reason"]
            return False
        return True

    def _chained(self, task: Task, meas: np.ndarray) -> Task | None:
        """A return to supine that starts exactly where the last turn left the patient
        (:func:`planner.tasks.start_of_plan_end`: the same pose, sheet state and joints, so
        the two plans chain without a jump), when the patient is still there: the measured
        centre within :data:`CHAIN_TOLERANCE_M` and the inclination within
        :data:`CHAIN_TOLERANCE_RAD` of the turn's end. None otherwise (the supine task is
        then planned from its own start at the measured x)."""
        last = self._last_doc
        if task.kind != "supine" or last is None or last["task"]["kind"] != "turn" \
                or last["task"]["side"] != task.side:
            return None
        end = np.asarray(last["samples"]["p"][-1], float)
        if float(np.hypot(*(end[:2] - meas[:2]))) > CHAIN_TOLERANCE_M or \
                abs(end[2] - float(meas[2])) > CHAIN_TOLERANCE_RAD:
            return None
        return Task("supine", task.side, task.angle, start=start_of_plan_end(last, self.planner.model))

    def _holds(self, step: Step) -> bool:
        """The patient is already where ``step`` puts them: supine, or turned to its side by
        its angle (before, a step to the same side at another angle was counted as done
        without a motion)."""
        return step.position == self.position and (
            step.position == "supine" or math.isclose(step.angle, self.angle, abs_tol=1e-9))

    def _transition(self, target: Step, report: ScheduleReport) -> bool:
        tasks = []
        if self.position != "supine" and not self._holds(target):
            tasks.append(Task("supine", self.position, self.angle))
        if target.position != "supine" and not self._holds(target):
            tasks.append(Task("turn", target.position, target.angle))
        for task in tasks:
            meas = self._measured()
            x = round(float(meas[0]), 2)
            task = self._chained(task, meas) or Task(task.kind, task.side, task.angle, 0.0, x)
            if not self._move(task, report):
                return False
        self.position, self.angle = target.position, target.angle
        return True

    def _watch(self, until: float, report: ScheduleReport, wall0: float) -> bool:
        assert self.session is not None
        while self._now() < until and not self.stop_requested:
            t = min(until, self._now() + WATCH_INTERVAL_S)
            self.session.pass_time(t - self._offset, lambda: self.stop_requested)
            events = self._events
            if events is not None and events.error:    # not on unrecorded, in a dwell either
                self.request_stop(f"flight recorder: {events.error}")
            if self.stop_requested:
                break
            self._pace(wall0)
            try:
                meas = self._measured()
            except CradleError as exc:
                report.halted, report.halt_reason = True, f"watch: {exc.one_line()}"
                return False
            x = float(meas[0])
            held = self._held_phi
            if held is not None and abs(float(meas[2]) - held) > self._phi_tolerance():
                # (found by a hostile test: a patient who slid 60 mm and rolled from 20 deg
                # back to level during a dwell was reported as held, the schedule completed)
                report.halted, report.halt_reason = True, (
                    f"watch: the patient's inclination is {math.degrees(float(meas[2])):.1f} "
                    f"deg, {math.degrees(abs(float(meas[2]) - held)):.1f} deg from the "
                    f"{math.degrees(held):.1f} deg {self._held_since} (slid or rolled on "
                    "the sheet?); check the patient, then plan from where they lie")
                return False
            pose = np.array([x, 0.0, meas[2], 0.0])
            edges = np.asarray(edge_distances(pose, self.patient.vector(), self.planner.bed))
            near_edge = float(np.min(edges)) < 2 * self.limits.edge_margin
            logger.debug("watch at %.3f h: x_c = %+.4f m, phi = %.2f deg, nearest edge %.3f m",
                      self._now() / 3600, x, math.degrees(meas[2]), float(np.min(edges)))
            if abs(x) > RECENTER_DRIFT_M or near_edge:
                self.progress(f"patient drifted to x = {x:+.3f} m at {self._now() / 3600:.2f} h: "
                              "re-centring")
                report.recenterings += 1
                side, angle = self.position, self.angle
                if side != "supine" and not self._move(
                        Task("supine", side, angle, 0.0, round(x, 2)), report):
                    return False
                try:
                    x = round(float(self._measured()[0]), 2)
                except CradleError as exc:
                    report.halted, report.halt_reason = True, f"watch: {exc.one_line()}"
                    return False
                if abs(x) > 0.005 and not self._move(Task("recenter", x_start=x), report):
                    return False
                if side != "supine" and not self._move(Task("turn", side, angle), report):
                    return False
        return True

    def _phi_tolerance(self) -> float:
        """How far the measured inclination may move during a dwell from the last motion's
        end [rad]: the supervisor's pose tolerance (``max_pose_error_rad``,
        :meth:`_supervisor_config`)."""
        return self._supervisor_config().max_pose_error_rad

    def _supervisor_config(self):
        """The session's configured :class:`~runtime.supervisor.SupervisorConfig` where it
        has one (the serial bed's), else the default one."""
        from .supervisor import SupervisorConfig

        cfg = getattr(self.session, "supervisor", None)
        return cfg if isinstance(cfg, SupervisorConfig) else SupervisorConfig()

    def _pace(self, wall0: float) -> None:
        if self.session is not None and self.session.time_scale_fixed is not None:
            return      # a real-time bed: pass_time has waited already
        ahead = (self._now() - self._offset) / self.time_scale - (time.monotonic() - wall0)
        if ahead > 0:
            time.sleep(min(ahead, 1.0))

    # ------------------------------------------------------------------ run
    def run(self) -> ScheduleReport:
        report = ScheduleReport()
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            earlier = move_earlier_logs(self.log_dir)
        except OSError as exc:
            raise DataError(f"cannot create the log folder {self.log_dir}: {exc}",
                            hint="choose a writable --log-dir") from None
        if earlier is not None:
            self.progress(f"{self.log_dir} held an earlier schedule's files: moved to {earlier}")
            point = self.resume
            if point is not None and Path(point.log).parent.resolve() == self.log_dir.resolve():
                # the log resumed from went with them (a resume into its own folder)
                self.resume = dataclasses.replace(point, log=str(earlier / Path(point.log).name))
        self.progress("planning every motion of the programme before anything moves")
        self.plan_programme()
        if self.session is None:
            self.session = VirtualSession(self.planner, self.patient, self.limits, self.scenario)
        session = self.session
        try:
            self.take_the_start()       # where the patient lies, before anything moves
        except BaseException:           # the watching ports closed (nothing has moved)
            session.close()
            raise
        resume = self.resume
        if resume is not None and session.time_scale_fixed is not None:
            # a real-time bed: programme time is the wall clock since the programme's first
            # start, now (the planning and the question took their time since the resume
            # point was read: it would otherwise run late by that much)
            elapsed = time.time() - resume.start_wall
            at = resume_step(self.schedule, elapsed)
            if at is None:
                session.close()
                raise DataError("the programme's duration passed while it was prepared: "
                                "there is nothing to resume", hint="start it anew")
            resume = self.resume = dataclasses.replace(resume, step=at[0], due_s=at[1],
                                                       elapsed_s=elapsed)
            self._offset = elapsed - session.now()
        report.bed = session.name
        if session.slip_mm() is None:    # the real bed: the slip is not measured (found by a
            report.max_slip_mm = None    # hostile test: 0.0 when the first motion was refused)
        events = self._events = FlightRecorder(self.log_dir / "schedule.jsonl")
        # who is on the bed and what the programme is (found by a hostile test: the
        # schedule's log named neither)
        # and, to resume it (runtime.schedule_resume), on which bed and when it started
        wall = time.time()
        resume = self.resume
        events.append({"t_h": self._now() / 3600, "patient_id": self.patient_id,
                       "patient_fingerprint": planfile.fingerprint(self.patient, self.planner.bed),
                       "patient": self.patient.to_dict(),
                       "programme": programme_record(self.schedule), "bed": session.name,
                       "wall_time": wall,
                       "programme_start_wall": wall if resume is None else resume.start_wall,
                       **({} if resume is None else {"resumed_from": resume.to_dict()})})
        report.resumed_at_step = None if resume is None else resume.step + 1
        report.steps_missed = None if resume is None else resume.steps_missed
        wall0 = time.monotonic()
        due = 0.0 if resume is None else resume.due_s
        k = 0 if resume is None else resume.step
        first = True
        try:
            while due < self.schedule.duration and not self.stop_requested:
                step = self.schedule.steps[k % len(self.schedule.steps)]
                report.turns_due += 1
                # a resumed step the patient already holds is not late: it was reached
                # before the programme was interrupted
                late = 0.0 if first and resume is not None and self._holds(step) \
                    else self._now() - due
                if late > OVERDUE_S:
                    report.overdue += 1
                if not self._holds(step):
                    try:
                        moved = self._transition(step, report)
                    except CradleError as exc:      # no measurement before the move
                        report.halted, report.halt_reason = True, exc.one_line()
                        moved = False
                    if not moved:
                        break
                    report.turns_done += 1
                else:
                    report.turns_done += 1  # nothing to move: the position is already held
                slip = session.slip_mm()
                events.append({"t_h": self._now() / 3600, "step": k, "position": step.position,
                               "angle_deg": step_angle_deg(step),
                               "late_s": max(late, 0.0), "slip_mm": slip, "wall_time": time.time()})
                if events.error:        # the programme does not go on unrecorded
                    self.request_stop(f"flight recorder: {events.error}")
                    break
                left = max(due + step.dwell - self._now(), 0.0)
                self.progress(f"{self._now() / 3600:6.2f} h: {step_label(step)} for "
                              + (f"{step.dwell / 60:.0f} min (step {k + 1})" if not (
                                  first and resume is not None) else
                                 f"{duration_text(left)}"
                                 + (f" of its {step.dwell / 60:.0f} min" if left <= step.dwell
                                    else " (begun before its due time)")
                                 + f" (step {k + 1}, resumed)"))
                first = False
                due += step.dwell
                # the programme ends at its duration, within a dwell too (before, the last
                # dwell always ran to its end: 6 h of a programme of 0.01 h)
                if not self._watch(min(due, self.schedule.duration), report, wall0):
                    break
                k += 1
        finally:
            session.close()
            report.stopped = self.stop_requested
            report.stop_reason = self.stop_reason
            report.bed_time_h = self._now() / 3600
            events.append({"t_h": report.bed_time_h, "end": True, **report.to_dict()})
            events.close()
            report.log_lines += events.lines
            if events.error and report.stop_reason is None:    # found at the end: said
                report.stopped, report.stop_reason = True, f"flight recorder: {events.error}"
        return report

"""The executor: tracks a plan at a fixed rate with a QP correction each tick.

Each tick (default 100 Hz): read the tracker and the encoders; recover the body's centre
from the chest sensor and estimate alpha (exact roller tangents); take the plan's reference
at the current time; compute the pose error, saturated as (3.17) (1 mm, 0.05 rad); solve the
tick QP (:mod:`runtime.qp`) for the increment of the joint correction; let the supervisor
check everything (:mod:`runtime.supervisor`); send plan + correction to the motors. A failed
QP is logged with its problem and answered by holding the correction (no increment). A tick
that starts more than one period late (the controller was held up) delays the rest of the
plan by its lateness: the missed ticks are not replayed back to back, which would advance
the commands by several ticks' steps at once, faster than the joint box's speed and
acceleration per tick mean and than the motors can follow (measured on the virtual bed,
demo scenario, 17 hold-ups of 100 ms: every run halted on a following or tracking error
before, none after); the lateness is logged as a fault of that tick.

Modes, for comparison on the same scenario: ``qp`` (this closed loop), ``open`` (the plan
fed forward, thesis 3.1.1), ``thesis`` (the thesis's closed loop: the inverse Jacobian
applied to the saturated error, no QP, no margin constraint, 3.1.2 C).
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from planner.constraints import CORRECTION_ACC_SHARE, JointBox, limits_vector
from planner.model.functions import BedModel
from planner.model.packed import PackedFunction
from planner.model.statics import friction_needed, no_slip_margin_of
from planner.params import Bed, Limits, Patient
from planner.plan import Plan, as_document
from planner.planfile import fingerprint, plan_objects
from planner.saturation import saturate
from planner.smoothing import CONTROL_RATE_HZ

from .interface import BedDevice, chest_to_centre
from .joint_history import JointHistory, history_length
from .qp import TickQP, brake_factor
from .recorder import FlightRecorder
from .replan import (
    ReliefMove,
    ReliefRequest,
    ReplanRefused,
    ReplanRequest,
    ReplanResult,
    ReplanWorker,
    as_tuple4,
)
from .run_result import ExecutionResult, max_slip_mm
from .sheet_on_rollers import SheetRunsOut, check_sheet_on_rollers, in_turns
from .slip_observer import SlipObserver, cached_observation, friction_for_the_model
from .slip_stop import SlipStop
from .supervisor import ControlledStop, Supervisor, SupervisorConfig, check_start, verify_plan
from .tick_model import cached_tick_function
from .torque_ratio import torque_log_ratio
from .tracker_watch import TrackerFollowWatch
from .weight_check import WeightCheck, check_at_rest, check_mass

CORRECTION_GAIN = 0.05
"""Fraction of the saturated error corrected per tick (an integral gain of 5/s at 100 Hz;
measured on the demo scenario: 0.15 and 0.4 ring against the acceleration limits)."""
SETTLE_S = 2.0
"""Time the executor keeps correcting at the plan's final pose [s]."""
MODES = ("qp", "open", "thesis")
LIMIT_TOLERANCE = 2e-6
"""A command counts as a limit violation when a joint row exceeds this fraction of its limit
(rounding of the commanded steps stays below it)."""
VELOCITY_WINDOW = 2
"""A controlled stop starts from the measured velocity: the encoders' difference over this
many readings (at 100 Hz and 16384 counts a turn: 20 ms, a quantisation of 1.1 deg/s)."""
STARTUP_WAIT_S = 1.0
"""How long the executor waits for the first tracker and encoder data [s]."""
MAX_SLIP_REPLANS = 1
"""How many times one run re-plans the rest of its task after a slip; a slip on the
re-planned motion is answered by the controlled stop alone."""
RELIEF_SETTLE_S = 0.5
"""Time the loop keeps correcting at the relief move's end before it holds [s]."""
HELD_BEFORE_RELIEF_S = 0.05
"""After a slip's stop, how long the bed holds before it asks for the relief move (from
the pose measured then) [s]: longer than the tracker's latency, and short, because a push
goes on meanwhile (the demo scenario at 35 % of the planned friction: asked 0.2 s after the
stop, the relief came 0.04 s too late to keep the push from starting the sheet again)."""
HELD_AFTER_STOP_S = 0.2
"""How long the bed holds at rest after any other stop before the run ends or, after the
relief move, before it asks for the re-plan from the pose measured then [s]."""
REPLAN_TIMEOUT_S = 60.0
"""How long the bed holds waiting for a re-plan before it gives up (stays stopped) [s]."""


@dataclasses.dataclass
class _RunState:
    """What one run of the control loop carries from tick to tick (:meth:`Executor._run`).
    Times [s] on the plan's clock unless said; joints [rad]."""

    t_start: float
    """The device's time of the plan's t = 0 (moved on by a late tick's lateness)."""
    beta: float
    """The last measured beta1 [rad]: the next measurement's guess."""
    corr: np.ndarray
    """The accumulated correction: the command is the plan's joints plus it."""
    offset0: np.ndarray
    """The encoders' frame minus the plan's at the start (gamma from the start)."""
    cmd_prev: np.ndarray
    v_prev: np.ndarray
    """The last command and its rate (a stop's: from its own start, the measured state)."""
    n_total: int
    """The tick the run ends at (moved on by a relief, a re-plan or a hold)."""
    joint_history: JointHistory
    tracker_watch: TrackerFollowWatch
    recorder: FlightRecorder | None
    last_progress: float
    mu_cfg: float
    """The friction the estimated margin is judged with (the configured one, then the
    onset's estimate) [-]."""
    held_window: deque
    """The last second's ticks: whether the QP's no-slip row held the correction back."""
    k: int = 0
    """The tick (1 is the first)."""
    c0: float = 0.0
    """When the tick's work began (wall clock, ``time.perf_counter``)."""
    t_plan0: float = 0.0
    """When the plan being tracked started (a re-plan or a relief starts later)."""
    slip_stop: bool = False
    """The controlled stop under way answers a detected slip."""
    slip_in_stop: bool = False
    """A slip was detected during a stop for another reason."""
    replan_wait: float | None = None
    """Since when the bed holds for the re-planning process."""
    p_held: np.ndarray | None = None
    """The measured pose at rest after a stop."""
    relief: str = "none"
    """After a slip's stop: "asked", "moving" while relieving, then "done"."""
    slip_reason: str | None = None
    stop: ControlledStop | None = None
    stop_t0: float = 0.0
    halt_reason: str | None = None
    margin_est: float | None = None
    n_dev_faults: int = 0
    tracker_lying: bool = False
    """A tracker found not following the body at some tick of this run."""
    violations: int = 0
    tick_times: list = dataclasses.field(default_factory=list)
    log: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class _TickValues:
    """What one tick measures and decides: the tracker record, the encoders' reading and
    the measurement :meth:`Executor.measure` made of them (None when missing); the plan's
    reference; the command; what the log records of it."""

    tr: object
    enc: object
    m: tuple | None
    # (set by every tick before they are read: the reference first, the command by the
    # tracking or the stop)
    p_ref: Any = None
    q_ref: Any = None
    qd_ref: Any = None
    q_cmd: Any = None
    qd_cmd: Any = None
    J_pq: np.ndarray | None = None
    slip_est: object = None
    torque: object = None
    qp_status: str = "-"
    qp_time: float = 0.0
    replan_note: str | None = None
    faults: list = dataclasses.field(default_factory=list)


class Executor:
    """Runs one plan on one bed device."""

    def __init__(self, plan: Plan | dict, device: BedDevice, patient: Patient | None = None,
                 bed: Bed | None = None, limits: Limits | None = None, mode: str = "qp",
                 rate_hz: float = CONTROL_RATE_HZ, supervisor: SupervisorConfig | None = None,
                 tracker_mount: tuple[float, float] | None = None,
                 model: BedModel | None = None, log_path: str | Path | None = None,
                 progress: Callable[[str], None] | None = None,
                 tick_hook: Callable[[Executor, float], None] | None = None,
                 watch_slip: bool = True, replan_on_slip: bool = True,
                 replan_worker: ReplanWorker | None = None, relieve_on_slip: bool = True,
                 weight_check: bool = True, roller_home=None):
        if mode not in MODES:
            from planner.errors import ParameterError

            raise ParameterError("mode", mode, f"must be one of {', '.join(MODES)}")
        doc = as_document(plan)
        plan_patient, plan_bed, plan_limits = plan_objects(doc)
        self.doc = doc
        self.device = device
        self.patient = patient or plan_patient
        self.bed = bed or plan_bed
        self.limits = limits or plan_limits
        self.mode = mode
        self.dt = 1.0 / rate_hz
        self.model = model if model is not None and model.bed == self.bed else BedModel(self.bed)
        self.tick_fn, self.row_names = cached_tick_function(self.bed)
        self._tick = PackedFunction(self.tick_fn)   # the same Function, one buffer a call
        self.qp = TickQP(self.row_names)
        self.supervisor = Supervisor(self.limits, supervisor)
        self.mount = tracker_mount or (0.0, self.patient.b)
        self._load_reference(doc)
        self.lim = limits_vector(self.limits)
        self.box = JointBox(self.limits)
        self.brake_acc = self._brake_acceleration()
        self.log_path = Path(log_path) if log_path else None
        self.progress = progress or (lambda m: None)
        self.failed_qp: list[dict] = []
        self.observer = (SlipObserver(self.bed, self.patient.vector(),
                                      observation=PackedFunction(cached_observation(self.bed)))
                         if watch_slip else None)
        """The slip observer (:mod:`runtime.slip_observer`): a detected slip is a controlled
        stop, with the friction estimated at the onset in the summary."""
        self.weight_check = weight_check
        """Before anything moves, measure where the patient's weight lies and refuse a plan
        that keeps too little of its factor of safety with it (:meth:`_check_weight`). Off
        only for studies of what the later checks do (the command line has no switch)."""
        self.weight = WeightCheck(None, None, "not measured yet")
        self.roller_home = None if roller_home is None else np.asarray(roller_home, float)
        """The encoders' roller angles at ``gamma = 0`` [rad] (``cradle home``'s record), or
        None: then the sheet on the rollers is known only relative to the plan's start. With
        it, a plan (and a re-plan) that would leave less than a turn of sheet on a roller is
        refused (:mod:`runtime.sheet_on_rollers`)."""
        self.sheet_turns: dict | None = None
        self.mass_measured: float | None = None
        """The patient's mass the roller torques at rest say [kg] (None: not measured), from
        :func:`runtime.weight_check.check_mass`."""
        self.slip_detected_at: float | None = None
        self.mu_estimate: float | None = None
        """The observer's friction estimate at the first explained onset [-] (the truth as
        the tracker's geometry sees it: :attr:`SlipEstimate.mu_low`)."""
        self.mu_for_model: float | None = None
        """The friction the bed answers a slip with from then on [-]: the relief, the
        re-plan, the tick QP's rows and the margin
        (:func:`runtime.slip_observer.friction_for_the_model`: the observer's estimate, or
        the model's own need at the held states where lower)."""
        self._model_need_held = 0.0
        """The largest ``|ln(T1/T2)| / (pi - alpha)`` of the model's tensions at the
        measured states before the present observer's alarm [-]."""
        self.slip_explained: bool | None = None
        """Whether the detected slip is the friction's limit reached as the model sees it
        (:attr:`runtime.slip_observer.SlipObserver.onset_explained`): then the stop turns
        towards more margin, the onset estimates mu and the rest is re-planned with it;
        when not (a push, a shifted weight: measured, the model's direction of more margin
        then slid the patient further, 67.8 against 48.3 mm), the plain stop, no estimate,
        no re-plan. None: no slip detected."""
        self.replan_on_slip = replan_on_slip and watch_slip
        """After a detected slip and its controlled stop, re-plan the rest of the task from
        the held state with the estimated friction (:mod:`runtime.replan`, in its own
        process) and go on with that plan (at most :data:`MAX_SLIP_REPLANS` times)."""
        self.relieve_on_slip = relieve_on_slip
        """The stop that answers a detected slip first turns the joints towards more no-slip
        margin (:class:`runtime.slip_stop.SlipStop`); False: the plain controlled stop (for
        comparison)."""
        self.replan_worker = replan_worker
        """The re-planning process (:class:`runtime.replan.ReplanWorker`): given (and then
        left running for the caller to close), or started at the first re-plan and closed
        at the end of the run."""
        self._own_worker = replan_worker is None
        self.replans: list[dict] = []
        """Each re-plan's ``note``, ``goal``, ``factor_of_safety``, ``wait_s`` (from the
        request to the answer, sim or wall time of the loop [s]) and ``solve_s``."""
        self.replan_refusal: str | None = None
        self.awaiting: str | None = None
        """What the bed holds for, beside the loop: ``"relief"`` (the relief move) or
        ``"re-plan"`` (the rest of the task); None before any."""
        self.tick_hook = tick_hook
        """Called as ``tick_hook(executor, t)`` at the start of every tick (fault injection,
        an operator's stop button: ``executor.supervisor.request_stop(reason)``)."""

    def _load_reference(self, doc: dict) -> None:
        """The plan ``doc``'s samples as the reference (and its sheet state)."""
        self.pose_offset = np.zeros(4)
        self.sheet = np.asarray(doc["sheet"], float)
        s = doc["samples"]
        self.t_ref, self.p_ref, self.q_ref, self.qd_ref = (np.asarray(s[k], float) for k in
                                                             ("t", "p", "q", "qdot"))

    def _brake_acceleration(self) -> np.ndarray:
        """Each joint's acceleration [rad/s^2] that the reference being tracked never uses:
        the box's less the reference's largest ``|qddot|`` (of its sampled rates), and at
        least the share every plan leaves (:data:`planner.constraints.CORRECTION_ACC_SHARE`):
        the tick QP's correction brakes with it (:func:`runtime.qp.brake_factor`)."""
        amax = self.box.amax
        if len(self.t_ref) < 2:
            return CORRECTION_ACC_SHARE * amax
        with np.errstate(over="ignore", invalid="ignore"):   # a file's 1e308: refused by
            peak = np.max(np.abs(np.gradient(self.qd_ref, self.t_ref, axis=0)), axis=0)
        return np.maximum(CORRECTION_ACC_SHARE * amax, amax - peak)   # the replay, quietly

    def _switch_to(self, res: ReplanResult, p_held: np.ndarray) -> None:
        """Track the re-planned rest of the task from now on: its document, patient (the
        estimated friction), limits (its factor of safety), a new supervisor (the stop
        request answered) and a new slip observer for the new motion. The re-plan starts at
        the model's pose for the held joints (:func:`planner.tasks.start_of_measured`),
        which differs from the measured ``p_held`` by the model's mismatch (a patient larger
        than entered, the sheet's stretch: millimetres); the reference carries that
        difference at the start and lets it fade out linearly over the new plan
        (:attr:`pose_offset`), so tracking starts without a jump and ends at the goal."""
        self.doc = res.doc
        self.patient, _, self.limits = plan_objects(res.doc)
        self._load_reference(res.doc)
        self.pose_offset = np.asarray(p_held, float) - self.p_ref[0]
        self.lim = limits_vector(self.limits)
        self.box = JointBox(self.limits)
        self.brake_acc = self._brake_acceleration()
        self.supervisor = Supervisor(self.limits, self.supervisor.cfg)
        if self.observer is not None:
            self.observer = SlipObserver(self.bed, self.patient.vector(),
                                         observation=self.observer.observe)
        self._model_need_held = 0.0

    def _start_relief(self, move: ReliefMove, q_hold: np.ndarray) -> None:
        """A relief move after a slip's stop (:func:`runtime.replan.relief_move`, worked out
        in the worker: less tilt, more wrap). The joints are fed forward, not corrected: from
        the held command ``q_hold`` they move by the model's joint increments along the
        relief path, and the tick QP's pose correction is off until the move ends. A
        pose-tracking relief wound the sheet against a push the model does not know and so
        made the slip it answers worse (measured on the demo scenario at 35 % of the planned
        friction: a second onset, 19 mm more slip; fed forward, none). The supervisor
        watches the move as any other (the margin apart, which the move itself answers)."""
        self.t_ref = np.asarray(move.t, float)
        self.p_ref = np.asarray(move.p, float)
        self.q_ref = np.asarray(q_hold, float) + np.asarray(move.dq, float)
        self.qd_ref = np.gradient(self.q_ref, self.t_ref, axis=0)
        self.qd_ref[-1] = 0.0
        self.brake_acc = self._brake_acceleration()
        self.pose_offset = np.zeros(4)
        self.supervisor = Supervisor(self.limits, self.supervisor.cfg)

    def _may_replan(self) -> bool:
        """A slip may still be answered by a relief move and a re-plan: not yet
        :data:`MAX_SLIP_REPLANS` of them, and none refused."""
        return (self.replan_on_slip and len(self.replans) < MAX_SLIP_REPLANS
                and self.replan_refusal is None)

    def _plan_ticks(self) -> int:
        """Ticks to track the reference to its end and settle :data:`SETTLE_S` there."""
        return int(round(self.t_ref[-1] / self.dt)) + int(round(SETTLE_S / self.dt))

    def reference(self, t: float):
        """Plan reference ``(p, q, qdot)`` at ``t`` (linear between samples, held at the end;
        ``p`` plus the fading :attr:`pose_offset` of a re-plan)."""
        t = min(max(t, 0.0), self.t_ref[-1])
        i = min(int(np.searchsorted(self.t_ref, t, side="right")) - 1, len(self.t_ref) - 2)
        w = (t - self.t_ref[i]) / max(self.t_ref[i + 1] - self.t_ref[i], 1e-12)
        lerp = lambda a: (1 - w) * a[i] + w * a[i + 1]  # noqa: E731
        qd = lerp(self.qd_ref) if t < self.t_ref[-1] else np.zeros(4)
        p = lerp(self.p_ref) + (1.0 - t / max(self.t_ref[-1], 1e-9)) * self.pose_offset
        return p, lerp(self.q_ref), qd

    def measure(self, beta_guess: float):
        """The latest sensor data ``(tracker, encoders, m)`` with ``m = (p, beta1, J = dq/dp,
        g, G, log_ratio, edge_distance)`` (None without data): the measured pose, the QP rows
        and their derivative, ``ln(T1/T2)`` and the distance to the nearer bed edge [m]."""
        tr = self.device.read_tracker()
        enc = self.device.read_encoders()
        if tr is None or enc is None:
            return tr, enc, None
        meas = chest_to_centre(tr, self.mount)
        alpha, beta, J, g, G, log_ratio, edges = self._tick(
            meas, enc.q, beta_guess, self.patient.vector(),
            self.patient.mu / self.limits.factor_of_safety, self.sheet, self.lim)
        p = np.array([meas[0], meas[1], meas[2], alpha])
        return tr, enc, (p, beta, J, g, G, log_ratio, float(edges.min()))

    def _note_sheet(self, w: dict) -> None:
        """Keep the sheet on the rollers over the plan being started
        (:func:`runtime.sheet_on_rollers.check_sheet_on_rollers`), in turns, for the
        summary."""
        self.sheet_turns = in_turns(w)

    def _sheet_refusal(self, doc: dict, q_now: np.ndarray) -> str | None:
        """Why the re-planned ``doc``, started at the joints ``q_now`` [rad], may not run
        (it would leave less than a turn of sheet on a roller), or None; nothing is judged
        when the rollers' zero is not known."""
        if self.roller_home is None:
            return None
        try:
            self._note_sheet(check_sheet_on_rollers(doc, self.model, self.patient, q_now,
                                                    self.roller_home))
        except SheetRunsOut as exc:
            return exc.reason
        return None

    def _check_weight(self, tr, enc, m) -> WeightCheck:
        """How much the patient weighs, where the bed measures the roller torques
        (:func:`runtime.weight_check.check_mass`: raises
        :class:`~runtime.weight_check.MassOffThePlan` beyond 1.5 times the plan's either
        way), and where the weight lies, from the sheet's tensions at rest, with the factor
        of safety the plan keeps with it (:mod:`runtime.weight_check`: raises
        :class:`~runtime.weight_check.WeightOffThePlan` below the least a plan that moves a
        patient needs): the geometry's ``ln(T1/T2)`` at the first measurement against the
        tick model's for the patient with its centre of mass moved along x'."""
        if not self.weight_check:
            return WeightCheck(None, None, "not checked (weight_check off)")
        # how much the patient weighs, from the roller torques when the bed measures them
        # (MassOffThePlan: refused, exit 4): found by an audit, a profile of 55 kg left
        # configured for a patient of 110 kg was run without a word
        self.mass_measured = check_mass(self.bed, m[0][:3], enc.q, self.patient, enc.tau)
        if self.mass_measured is not None:
            self.progress(f"the sheet's tensions at rest weigh the patient at about "
                          f"{self.mass_measured:.0f} kg (the plan: {self.patient.mass:.0f} kg)")
        elif enc.tau is not None:     # (a sensor that reads no load on a side: said)
            self.progress("the roller torques could not weigh the patient (a side reads no "
                          "clear load)")
        observe = self.observer.observe if self.observer is not None else \
            cached_observation(self.bed)
        found = check_at_rest(self.model, self._tick, observe, self.p_ref, self.patient,
                              self.limits, self.sheet, self.lim, m[0][:3], enc.q, float(m[1]))
        if found.offset_m is not None:
            self.progress(f"the patient's weight lies {100 * found.offset_m:+.1f} cm along the "
                          f"chest from where the plan puts it (the sheet's tensions at rest); "
                          f"the plan keeps a factor of safety of {found.fos:.2f} with it")
        else:
            self.progress(f"where the patient's weight lies was not measured: {found.why}")
        return found

    def run(self) -> ExecutionResult:
        """Run the plan to its end (plus :data:`SETTLE_S`) or to a controlled stop. First,
        before waiting for sensor data and before anything moves, the plan is replayed
        through the forward model with its own limits (:func:`~runtime.supervisor.verify_plan`:
        :class:`~runtime.supervisor.PlanRefused` if anything fails, whatever the file's
        flags say). The cyclic garbage collector is paused during the loop (a full
        collection of the model's symbolic objects takes milliseconds: a missed tick); it
        runs again afterwards."""
        self.progress("replaying the plan through the forward model")
        verify_plan(self.doc, self.model)
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            return self._run()
        finally:
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()

    def _run(self) -> ExecutionResult:
        """The control loop (the module docstring): :meth:`_begin` checks the start and sets
        up the run's state (:class:`_RunState`), then each tick :meth:`_step`, until the
        plan (or a re-plan, a relief, the hold of a stop) ends."""
        dev = self.device
        wall0 = time.perf_counter()
        plant0 = getattr(dev, "plant_time_s", None)
        r = self._begin(wall0)
        try:
            r.c0 = time.perf_counter()
            while r.k < r.n_total:
                r.k += 1
                if self._step(r):
                    break
        finally:
            dev.hold()
            if r.recorder:
                r.recorder.close()
            if self.replan_worker is not None and self._own_worker:
                self.replan_worker.close()
        wall = time.perf_counter() - wall0
        plant = getattr(dev, "plant_time_s", None)
        plant_s = None if plant is None or plant0 is None else float(plant) - float(plant0)
        return ExecutionResult(self._summary(r.log, r.tick_times, r.violations, r.halt_reason,
                                             wall, plant_s), r.log)

    def _begin(self, wall0: float) -> _RunState:
        """Before anything moves: wait for the first measurement (a device that gives none
        within :data:`STARTUP_WAIT_S` raises :class:`runtime.bed_faults.BedRequestError`),
        check the plan's start against it (:func:`~runtime.supervisor.check_start`), where
        the patient's weight lies and how much it is (:meth:`_check_weight`) and, with the
        rollers' zero, the sheet on the rollers (:mod:`runtime.sheet_on_rollers`); then the
        run's state, its first command where the joints are."""
        dev = self.device
        dt = self.dt
        beta = float(self.model.solve_beta1(self.p_ref[0][2], self.p_ref[0][3], self.patient))
        t_start = dev.now()
        tr, enc, m = self.measure(beta)
        while m is None and dev.now() - t_start < STARTUP_WAIT_S:   # wait for first data
            dev.wait_until(dev.now() + dt)
            tr, enc, m = self.measure(beta)
        t_start = dev.now()
        if m is None:
            # a device that does not answer, not the plan (found by a hostile test: an echoing
            # tracker port was "plan refused ...; plan again for this patient", exit 4)
            from .bed_faults import BedRequestError

            missing = " and ".join(n for n, v in (("tracker record", tr), ("encoder reading", enc))
                                   if v is None) or "usable measurement"
            raise BedRequestError(f"no {missing} within {STARTUP_WAIT_S:g} s of the start: "
                                  "nothing moved",
                                  hint="check the device (its cable, power and port); "
                                       "cradle status")
        check_start(self.doc, fingerprint(self.patient, self.bed), m[0], self.supervisor.cfg)
        self.weight = self._check_weight(tr, enc, m)
        q_meas0 = enc.q.copy()
        if self.roller_home is not None:     # SheetRunsOut: refused before anything moves
            self._note_sheet(check_sheet_on_rollers(self.doc, self.model, self.patient,
                                                    q_meas0, self.roller_home))
        # bumpless start: the first command is where the joints are; the plan's gamma are
        # relative to the start anyway (the sheet's state on the bed is not known absolutely)
        corr = q_meas0 - self.q_ref[0]
        r = _RunState(
            t_start=t_start, beta=beta, corr=corr,
            offset0=corr.copy(),    # the encoders' frame minus the plan's (gamma from the start)
            cmd_prev=q_meas0.copy(), v_prev=np.zeros(4), n_total=self._plan_ticks(),
            # the encoders' readings: the joints at a tracker record's time (as far back as
            # the supervisor lets a record be old) and the measured velocity
            joint_history=JointHistory(history_length(self.supervisor.cfg.tracker_timeout_s, dt)),
            tracker_watch=TrackerFollowWatch(),   # a tracker that no longer follows the body
            recorder=FlightRecorder(self.log_path) if self.log_path else None,
            last_progress=wall0, mu_cfg=self.patient.mu,
            # the last second's ticks: whether the QP's no-slip row held the correction back
            held_window=deque(maxlen=max(1, int(round(1.0 / dt)))))
        r.joint_history.add(enc.t, q_meas0)
        return r

    def _step(self, r: _RunState) -> bool:
        """Tick ``r.k`` of the run: wait for its time, measure, watch for slip, track (or
        stop), take the re-planning process's answer, command, record; after a stop's hold
        end the run (returns True) or ask for the relief or the re-plan."""
        dev, dt = self.device, self.dt
        t = r.k * dt
        if r.replan_wait is not None and getattr(dev, "p_true", None) is not None:
            # a simulated bed waits as long as the re-plan really takes (wall time),
            # so the log holds the honest hold
            time.sleep(max(0.0, dt - (time.perf_counter() - r.c0)))
        dev.wait_until(r.t_start + t)
        late = dev.now() - (r.t_start + t)
        if late > dt:   # held up (a tick missed): delay the plan rather than
            r.t_start += late   # replay the missed ticks back to back
        if self.tick_hook is not None:
            self.tick_hook(self, t)
        r.c0 = time.perf_counter()
        k = _TickValues(*self.measure(r.beta))
        if k.enc is not None:
            r.joint_history.add(k.enc.t, k.enc.q)
        k.p_ref, k.q_ref, k.qd_ref = self.reference(t - r.t_plan0)
        dev_faults = getattr(dev, "faults", None)   # a serial bed's port faults,
        if dev_faults is not None and len(dev_faults) > r.n_dev_faults:   # the sim's
            k.faults += [str(f) for f in dev_faults[r.n_dev_faults:]]
            r.n_dev_faults = len(dev_faults)
            reason = getattr(dev, "fault_reason", None)
            if reason and not self.supervisor.stop_requested:   # a device fault stops
                self.supervisor.request_stop(reason)
        if late > dt:
            k.faults.append(f"tick {1e3 * late:.0f} ms late: the plan delayed by as much")
        if k.tr is None or k.enc is None:
            k.faults.append("no tracker data" if k.tr is None else "no encoder data")
        if k.m is not None:
            self._watch(r, k, t)
        if k.enc is not None and k.enc.tau is not None:   # ln(T1/T2) from the roller torques
            v_meas = r.joint_history.velocity(VELOCITY_WINDOW)
            gd = None if v_meas is None else v_meas[2:4]
            k.torque = torque_log_ratio(k.enc.tau, gd, self.bed)
        if r.stop is None:
            self._track(r, k, t)
        if r.stop is not None:
            self._follow_stop(r, k, t)
        if r.replan_wait is not None and self.replan_worker is not None:
            self._take_answer(r, k, t)
        v_cmd = (k.q_cmd - r.cmd_prev) / dt
        a_cmd = (v_cmd - r.v_prev) / dt
        if self._violates(k.q_cmd, v_cmd, a_cmd):
            r.violations += 1
        dev.command(k.q_cmd, k.qd_cmd)
        r.tick_times.append(time.perf_counter() - r.c0)
        # at rest after a stop: a slip's asks for the relief soon, anything else
        # holds a while (and ends the run or asks for the re-plan)
        held_for = (HELD_BEFORE_RELIEF_S if r.relief == "none" and r.slip_stop
                    and self._may_replan() else HELD_AFTER_STOP_S)
        held_out = (r.stop is not None and t - r.stop_t0 > r.stop.duration + held_for
                    and r.replan_wait is None)
        stop_ends_run = held_out and not (r.slip_stop and self._may_replan()
                                          and r.p_held is not None and k.enc is not None)
        self._record(r, k, t, stop_ends_run)
        r.cmd_prev, r.v_prev = k.q_cmd, v_cmd
        if time.perf_counter() - r.last_progress > 2.0:
            r.last_progress = time.perf_counter()
            self.progress(f"t = {t:5.2f} s of {r.n_total * dt:.2f} s")
        if held_out:
            if stop_ends_run:
                return True
            self._ask_worker(r, k, t)
        return False

    def _watch(self, r: _RunState, k: _TickValues, t: float) -> None:
        """With this tick's measurement: the estimated margin (the configured friction, no
        factor of safety), the model's need while held, ``dp/dq``, the tracker watch (a
        tracker that does not follow the body stops the run) and the slip observer; a
        detected slip is a controlled stop (:meth:`_slip_detected`)."""
        p_meas, r.beta, J, _, _, log_ratio, _ = k.m
        # judged with the configured mu (no factor of safety)
        r.margin_est = float(no_slip_margin_of(p_meas[3], log_ratio, r.mu_cfg))
        if self.observer is not None and self.observer.detected_at is None \
                and r.stop is None:     # held by the sheet, as far as known
            self._model_need_held = max(
                self._model_need_held,
                float(friction_needed(float(p_meas[3]), float(log_ratio))))
        try:          # dp/dq: the QP's and the tracker watch's
            k.J_pq = np.linalg.inv(J)
        except np.linalg.LinAlgError:
            k.J_pq = None
        frozen = None if k.J_pq is None else r.tracker_watch.update(
            k.tr, r.joint_history.at(k.tr.t), k.J_pq)
        if frozen and not self.supervisor.stop_requested:
            self.supervisor.request_stop(frozen)
        # a tracker found not following the body reads no slip for the rest of
        # the run (found in session 24: the long slide test's window still held
        # the frozen reading's drift once the stop had slowed the joints, and
        # took it for a slip during the stop)
        r.tracker_lying = r.tracker_lying or bool(frozen)
        if self.observer is not None and not r.tracker_lying:
            # the joints of the tracker record's own time (it is older than
            # this tick's encoders by the tracker's latency)
            k.slip_est = self.observer.update(t - r.t_plan0, p_meas,
                                              r.joint_history.at(k.tr.t), sample_t=k.tr.t)
            # (not while the tracker's reading stands still as the joints
            # move the body: a tracker off the chest reads as slip)
            # (during a stop for something else too: found by a hostile test,
            # an operator's stop just before the onset let the sheet slide 32-46
            # mm unseen, the log reading no slip, at half the planned friction)
            if k.slip_est.detected and not r.slip_stop and not r.slip_in_stop \
                    and not isinstance(r.stop, SlipStop) \
                    and not r.tracker_watch.doubtful:
                self._slip_detected(r, k, t)

    def _slip_detected(self, r: _RunState, k: _TickValues, t: float) -> None:
        """The observer's alarm at tick time ``t``: the onset's friction estimated (when the
        model's tensions explain it), the reason named, and the stop asked for (or the stop
        under way for another reason turned towards margin, :meth:`_slip_during_stop`); the
        re-planning process gets ready for the relief."""
        slip_est = k.slip_est
        during = r.stop is not None    # a stop for another reason
        explained = self.observer.onset_explained is not False
        mu_model = friction_for_the_model(slip_est.mu_low, self._model_need_held)
        if self.slip_detected_at is None:
            self.slip_detected_at = t
            self.slip_explained = explained
            if explained:
                self.mu_estimate = slip_est.mu_low
                self.mu_for_model = mu_model
        elif explained and self.mu_for_model is not None:
            self.mu_for_model = min(self.mu_for_model, mu_model)
        r.slip_stop = not during    # (then no relief move nor re-plan)
        r.mu_cfg = min(r.mu_cfg, mu_model)   # the margin judged with it
        # what alarmed: the residual, or the raw slip's step within 30 ms
        # (the fit may have absorbed the slip: the residual read 0.1 mm
        # at a 10.6 mm step)
        seen_mm = 1e3 * max(abs(slip_est.slip_m), self.observer.raw_step,
                            self.observer.step)
        if explained:
            r.slip_reason = (
                f"slip detected: {seen_mm:.1f} mm "
                f"(friction estimated at the onset: mu = "
                f"{slip_est.mu_low:.3f}, configured {self.patient.mu:g}"
                + (f"; the model's tensions needed {mu_model:.3f} there"
                   if mu_model < slip_est.mu_low else "") + ")")
        else:
            # the model's direction of more margin is not to be trusted
            # under what it does not know: the plain stop, no re-plan
            r.slip_reason = (
                f"slip detected: {seen_mm:.1f} mm, not "
                f"explained by the model's tensions "
                f"({self.observer.unexplained_text()}): a push or a "
                f"shifted weight?")
            if self.replan_refusal is None:
                self.replan_refusal = (
                    "a slip the model's tensions do not explain is not "
                    "re-planned with the model: check the patient, then "
                    "plan from where they lie")
        if during:     # answered once (the alarm stays raised)
            r.slip_in_stop = True
            r.stop, r.stop_t0, r.cmd_prev, r.v_prev, r.halt_reason = \
                self._slip_during_stop(r.stop, r.stop_t0, r.halt_reason,
                                       r.slip_reason, k.enc, r.joint_history,
                                       r.cmd_prev, r.v_prev, k.m, r.t_start + t, t)
        else:
            self.supervisor.request_stop(r.slip_reason)
        if self._may_replan() and not during:
            # the worker gets ready for the relief during the stop
            if self.replan_worker is None:
                self.replan_worker = ReplanWorker()
            self.replan_worker.prepare_relief(self.bed)

    def _track(self, r: _RunState, k: _TickValues, t: float) -> None:
        """Not stopping: the command is the plan plus the correction (the tick QP's
        increment, or the thesis's inverse Jacobian; none fed forward, nor while relieving:
        :meth:`_start_relief`), then the supervisor's checks; a reason to stop starts the
        controlled stop (or, at a relief's end, the hold for the re-plan) from the measured
        joints."""
        dt = self.dt
        m, enc = k.m, k.enc
        correction_step = np.zeros(4)
        if m is not None and self.mode != "open" and r.relief != "moving":
            p_meas, _, J, g0, G, _, _ = m
            e_sat = saturate(k.p_ref - p_meas)
            if k.J_pq is None:
                k.J_pq = np.linalg.inv(J)     # singular: raises, as it did
            if self.mode == "qp":
                # no joint corrected faster than it can brake with what the plan
                # leaves free of its acceleration
                gain = CORRECTION_GAIN * brake_factor(J @ e_sat, CORRECTION_GAIN, dt,
                                                      self.brake_acc)
                sol = self.qp.solve(k.J_pq, e_sat, gain, k.q_ref + r.corr, enc.q,
                                    r.cmd_prev, r.v_prev, dt, self.box, g0, G)
                k.qp_status, k.qp_time = sol.status, sol.solve_time_s
                correction_step = sol.dq   # on failure: the hold, inside the box
                r.held_window.append(sol.found and self.qp.no_slip_held(sol.dq))
                if not sol.found:
                    k.faults.append(f"qp {sol.status}: correction held")
                    problem = {k2: v.tolist() for k2, v in self.qp.problem().items()}
                    self.failed_qp.append({"t": t, "status": sol.status, "problem": problem})
            else:  # thesis: dq = J^-1 sat(e), no limits, no margin
                correction_step = CORRECTION_GAIN * (J @ e_sat)
        r.corr = r.corr + correction_step
        k.q_cmd = k.q_ref + r.corr
        k.qd_cmd = k.qd_ref
        # while relieving the margin is known to be at its limit: the move is
        # what answers it (the observer, the pose and every other check watch)
        reason = self.supervisor.check(
            r.t_start + t, k.tr.t if k.tr else None, enc.t if enc else None, r.cmd_prev,
            enc.q if enc else None, None if r.relief == "moving" else r.margin_est,
            (k.p_ref - m[0]) if m is not None else None,
            m[6] if m is not None else None,
            sum(r.held_window) / r.held_window.maxlen)
        if not reason and r.relief == "moving" and \
                t - r.t_plan0 > self.t_ref[-1] + RELIEF_SETTLE_S:
            r.relief = "done"
            reason = "holding for the re-plan"
        elif reason and r.relief == "moving":
            # the patient sliding on under a push while relieving still ends in
            # the re-plan (no second relief); a stop for anything else is final
            r.slip_stop = reason.startswith("tracking error")
            r.relief = "done"
        if reason:
            r.halt_reason = r.slip_reason if reason == "holding for the re-plan" else reason
            q0, v0 = self._stop_start(enc, r.joint_history, r.cmd_prev, r.v_prev,
                                      r.t_start + t)
            r.stop = self._stop_for(reason, r.slip_reason, q0, v0, m)
            r.stop_t0 = t - dt   # this tick is the stop's first step
            # the stop's commands are judged (limits, logged rate) from its own
            # start, the measured state: the set point's move from the last
            # command back onto the measured joints is not a motion of the joints
            r.cmd_prev, r.v_prev = q0, v0
            self.progress(f"controlled stop at t = {t:.2f} s: {reason}")
            if isinstance(r.stop, SlipStop) and r.stop.relief is not None:
                self.progress("the stop turns the joints towards more no-slip "
                              "margin first (less tilt, more wrap)")

    def _follow_stop(self, r: _RunState, k: _TickValues, t: float) -> None:
        """Stopping: the stop's command at its own time; the slip's stop towards margin
        ends its turn where the measured tension ratio changes sign; at rest, the measured
        pose is the held one."""
        dt = self.dt
        if isinstance(r.stop, SlipStop) and k.m is not None:
            # the relief ends where the measured tension ratio changes sign; not
            # when another stop is asked for meanwhile: it is what keeps the
            # patient from sliding on during the hold (measured, the operator's
            # stop 0.1 s into it ending it: 41.4 mm of slip after 3 s of hold
            # at 35 % of the planned friction, against 22.6 mm relieved)
            follow = r.stop.after_measuring(t - r.stop_t0 - dt, float(k.m[5]))
            if follow is not r.stop:
                r.stop, r.stop_t0 = follow, t - dt
        k.q_cmd, k.qd_cmd = r.stop.at(t - r.stop_t0)
        if k.m is not None and t - r.stop_t0 > r.stop.duration:
            r.p_held = k.m[0]

    def _take_answer(self, r: _RunState, k: _TickValues, t: float) -> None:
        """Holding for the re-planning process: its answer, if there is one (a relief
        move to start, a refusal that leaves the bed stopped, or a re-planned motion to
        switch to without a jump in the command); no answer within
        :data:`REPLAN_TIMEOUT_S`, or an operator's stop meanwhile, is a refusal."""
        dt = self.dt
        answer = self.replan_worker.poll()
        if answer is None and t - r.replan_wait > REPLAN_TIMEOUT_S:
            answer = ReplanRefused(f"no re-plan within {REPLAN_TIMEOUT_S:g} s")
        other = self.supervisor.stop_requested
        if other is not None and other not in (r.slip_reason, r.halt_reason):
            # an operator's stop while holding is final: no re-planned motion
            answer = ReplanRefused(f"stopped while re-planning: {other}")
        if isinstance(answer, ReliefMove):
            r.replan_wait = None
            if answer.moves:
                # the relief: with the estimated friction from now on
                self.patient = dataclasses.replace(self.patient,
                                                   mu=float(self.mu_for_model))
                self._start_relief(answer, r.cmd_prev)
                pf, pt = answer.p[0], answer.p[-1]
                self.progress(
                    f"relief move: inclination {math.degrees(pf[2]):.1f} -> "
                    f"{math.degrees(pt[2]):.1f} deg, sheet angle "
                    f"{math.degrees(pf[3]):.1f} -> {math.degrees(pt[3]):.1f} deg")
                r.t_plan0, r.corr = t, np.zeros(4)
                r.stop, r.halt_reason, r.relief = None, None, "moving"
                r.n_total = r.k + int(round((self.t_ref[-1] + RELIEF_SETTLE_S + 2.0) / dt))
            else:          # the next tick asks for the re-plan
                self.progress(answer.note)
                r.relief = "done"
        elif isinstance(answer, ReplanRefused):
            self._refuse_replan(r, answer.reason, answer.one_line())
        elif answer is not None and (why := self._sheet_refusal(answer.doc, r.cmd_prev)):
            self._refuse_replan(r, why, f"re-plan refused: {why}")
        elif answer is not None:
            self.replans.append({"note": answer.note, "goal": answer.goal,
                                 "factor_of_safety": answer.factor_of_safety,
                                 "wait_s": t - r.replan_wait, "solve_s": answer.solve_s,
                                 "timings": answer.timings, "at_s": t})
            self.progress(answer.note)
            k.replan_note = answer.note
            self._switch_to(answer, r.p_held)
            r.mu_cfg = self.patient.mu
            r.t_plan0 = t
            # bumpless: the new plan starts at the held command
            r.corr = r.cmd_prev - self.q_ref[0]
            r.stop, r.halt_reason, r.slip_stop, r.replan_wait = None, None, False, None
            r.n_total = r.k + self._plan_ticks()

    def _refuse_replan(self, r: _RunState, reason: str, said: str) -> None:
        """No re-planned motion (``reason``, said as ``said``): this tick is the run's last,
        the bed stays stopped."""
        self.replan_refusal = reason
        r.halt_reason = f"{r.halt_reason}; {said}"
        self.progress(said)
        r.replan_wait = None
        r.n_total = r.k     # this tick is the last: the bed stays stopped

    def _ask_worker(self, r: _RunState, k: _TickValues, t: float) -> None:
        """Held at rest after a slip's stop: ask the re-planning process for the relief
        move, or (after it) for the re-plan of the rest, and hold meanwhile."""
        if self.replan_worker is None:
            self.replan_worker = ReplanWorker()
        held = (self.doc, as_tuple4(r.p_held), as_tuple4(k.enc.q - r.offset0),
                float(self.mu_for_model), self.mu_estimate)
        if r.relief == "none":
            # held after a slip: first where to move so that the estimated
            # friction holds with the plan's factor of safety (less tilt, more
            # wrap), worked out beside the loop, holding meanwhile
            r.relief, self.awaiting = "asked", "relief"
            self.replan_worker.submit(ReliefRequest(*held))
            self.progress("holding; working out the relief move")
        else:
            # then the re-plan of the rest, beside the loop, holding meanwhile
            self.awaiting = "re-plan"
            self.replan_worker.submit(ReplanRequest(*held))
            self.progress(f"holding; re-planning the rest of the "
                          f"{self.doc['task']['kind']} with mu = {self.mu_for_model:.3f}")
        r.replan_wait = t
        r.n_total = r.k + int(round((REPLAN_TIMEOUT_S + 1.0) / self.dt))

    def _record(self, r: _RunState, k: _TickValues, t: float, stop_ends_run: bool) -> None:
        """The tick's record in the run's log and the flight recorder (a recorder that
        cannot write stops the bed: the run is not continued unrecorded)."""
        dev, m, enc, torque, slip_est = self.device, k.m, k.enc, k.torque, k.slip_est
        tracker_fresh, encoders_fresh = self.supervisor.fresh(
            r.t_start + t, k.tr.t if k.tr else None, enc.t if enc else None)
        rec = {"t": round(t, 6), "wall": time.time(),
               "p_meas": None if m is None else m[0].tolist(),
               "alpha_est": None if m is None else float(m[0][3]),
               "p_ref": k.p_ref.tolist(), "q_ref": k.q_ref.tolist(), "q_cmd": k.q_cmd.tolist(),
               "q_meas": None if enc is None else enc.q.tolist(),
               # whether the readings are of this tick (the supervisor's timeouts):
               # after a controller fault a serial bed repeats its last good joints
               "q_meas_fresh": encoders_fresh,
               "p_meas_fresh": m is not None and tracker_fresh,
               "correction": r.corr.tolist(), "qp": k.qp_status, "qp_time_ms": 1e3 * k.qp_time,
               "margin_est": r.margin_est,
               "slip_est_mm": None if slip_est is None else 1e3 * slip_est.slip_m,
               "slip_sigma_mm": None if slip_est is None else 1e3 * slip_est.sigma_m,
               "slip_detected": self.slip_detected_at is not None,
               "slip_explained": self.slip_explained,
               "friction_needed": None if slip_est is None else slip_est.ratio,
               "log_ratio_model": None if m is None else float(m[5]),
               "log_ratio_torque": None if torque is None else torque.log_ratio,
               "log_ratio_torque_unc": None if torque is None else torque.uncertainty,
               "log_ratio_torque_sigma": None if torque is None else torque.sigma,
               "margin_torque": None if torque is None or m is None else
               float(no_slip_margin_of(m[0][3], torque.log_ratio, r.mu_cfg)),
               "state": (f"holding ({'relief' if self.awaiting == 'relief' else 're-planning'})"
                         if r.replan_wait is not None else
                         "stopping" if r.stop is not None else
                         "relieving" if r.relief == "moving" else "tracking"),
               "halt_reason": r.halt_reason, "faults": k.faults}
        if k.replan_note is not None:
            rec["replan"] = k.replan_note
        if r.k >= r.n_total or stop_ends_run:   # the run's own last record: a log
            rec["run_ended"] = True   # without one was cut (killed, the power lost)
        if r.k == 1:    # who and what this run is (cradle calibrate-mu groups by it)
            rec["run"] = {"patient_fingerprint": fingerprint(self.patient, self.bed),
                          "patient_id": self.doc.get("patient_id"),
                          "mu_configured": self.patient.mu,
                          "plan_sha256": self.doc.get("sha256"),
                          "end_flagged": True}   # its last record says run_ended
        p_true = getattr(dev, "p_true", None)
        if p_true is not None:
            rec["p_true"] = np.asarray(p_true).tolist()
            rec["slip_total"] = float(getattr(dev, "slip_total", 0.0))
            rec["margin_true"] = float(getattr(dev, "margin_true", float("nan")))
            if hasattr(dev, "log_ratio_true"):
                rec["log_ratio_true"] = float(dev.log_ratio_true)
        r.log.append(rec)
        if r.recorder:
            r.recorder.append(rec)
            if r.recorder.error and not self.supervisor.stop_requested:
                # the run is not continued unrecorded: a controlled stop, now
                self.supervisor.request_stop(f"flight recorder: {r.recorder.error}")
                self.progress(f"flight recorder: {r.recorder.error}; stopping the bed")

    def _stop_for(self, reason: str, slip_reason: str | None, q0: np.ndarray, v0: np.ndarray,
                  m) -> ControlledStop | SlipStop:
        """The stop for ``reason`` from the measured joints ``q0`` and velocity ``v0``: for
        the slip the observer detected (``reason`` is ``slip_reason``, with this tick's
        measurement ``m``), with :attr:`relieve_on_slip`, the stop that first turns the joints
        towards more no-slip margin (:class:`runtime.slip_stop.SlipStop`, along the violated
        no-slip row's gradient ``dg/dq = dg/dp (dq/dp)^-1`` at the measured state); for
        anything else the plain controlled stop."""
        if self.relieve_on_slip and m is not None and reason == slip_reason \
                and self.slip_explained is not False:
            _, _, J, _, G, log_ratio, _ = m
            row = self.row_names.index("no_slip_+" if log_ratio >= 0.0 else "no_slip_-")
            try:
                dg_dq = G[row] @ np.linalg.inv(J)
            except np.linalg.LinAlgError:
                dg_dq = np.full(4, np.nan)          # no direction: the plain stop
            return SlipStop(self.limits, q0, v0, dg_dq, reason,
                            side=1.0 if log_ratio >= 0.0 else -1.0)
        return ControlledStop(self.limits, q0, v0, np.zeros(4), reason)

    def _slip_during_stop(self, stop, stop_t0: float, halt_reason: str | None,
                          slip_reason: str, enc, joint_history: JointHistory, cmd_prev, v_prev,
                          m, now: float, t: float):
        """A slip detected while a stop for another reason (the operator's, the pose
        check's, a fault's) is under way: the reason names both, and the stop becomes the
        slip's stop towards more margin from the measured state (:meth:`_stop_for`) where
        that turns the joints at all (else the stop under way goes on). The first reason
        stands: nothing is relieved or re-planned after it (:attr:`replan_refusal` says
        so). Returns ``(stop, stop_t0, cmd_prev, v_prev, halt_reason)``."""
        first = halt_reason or stop.reason
        halt_reason = f"{first}; during the stop, {slip_reason}"
        if self.replan_refusal is None:
            self.replan_refusal = (f"the slip began during a stop for another reason "
                                   f"({first}): nothing is re-planned after it")
        q0, v0 = self._stop_start(enc, joint_history, cmd_prev, v_prev, now)
        turned = self._stop_for(slip_reason, slip_reason, q0, v0, m)
        towards_margin = isinstance(turned, SlipStop) and turned.relief is not None
        self.progress(f"slip during the stop at t = {t:.2f} s: {slip_reason}"
                      + ("; the stop turns the joints towards more no-slip margin"
                         if towards_margin else ""))
        if not towards_margin:
            return stop, stop_t0, cmd_prev, v_prev, halt_reason
        # the stop's commands judged from its own start, the measured state (as a stop's)
        return turned, t - self.dt, q0, v0, halt_reason

    def _stop_start(self, enc, joint_history: JointHistory, cmd_prev, v_prev, now: float):
        """Where a controlled stop starts: the measured joints and their measured velocity
        (the encoders' difference over the last :data:`VELOCITY_WINDOW` readings), so that
        a stop after a following error does not first drive the joints back towards a far
        command. Without a fresh encoder reading (stale encoders: younger than the
        supervisor's ``encoder_timeout_s``, and two readings to difference) the joints'
        state is not known and the stop starts from the last command, as commanded."""
        v = joint_history.velocity(VELOCITY_WINDOW)
        fresh = (enc is not None and v is not None
                 and now - enc.t <= self.supervisor.cfg.encoder_timeout_s)
        if not fresh:
            return cmd_prev.copy(), v_prev.copy()
        return enc.q.copy(), np.clip(v, -self.box.vmax, self.box.vmax)

    def _violates(self, q, v, a) -> bool:
        """The command breaks the joint box by more than :data:`LIMIT_TOLERANCE`."""
        return self.box.violated(q, v, a, tolerance=LIMIT_TOLERANCE)

    def _summary(self, log, tick_times, violations, halt_reason, wall,
                 plant_s: float | None = None) -> dict:
        """The run's figures. ``tick_*`` and ``controller_tick_*`` [ms] are the controller's
        own work per tick (measurement, QP, supervisor, command: not the wait for the next
        tick); ``plant_time_per_tick_ms`` (a simulated device only: its ``plant_time_s``)
        the time the plant took inside ``wait_until`` per tick."""
        last = log[-1]
        p_end = np.asarray(last.get("p_true") or last["p_meas"])
        p_goal = np.asarray(self.p_ref[-1])
        err = p_end - p_goal
        ticks = len(log)
        tt = np.asarray(tick_times) * 1e3
        return {
            "mode": self.mode,
            "final_error_mm": float(1e3 * math.hypot(err[0], err[1])),
            "final_error_deg": float(math.degrees(abs(err[2]))),
            "max_slip_mm": max_slip_mm(log),
            "min_true_margin": float(min((r.get("margin_true", np.nan) for r in log), default=np.nan)),
            "limit_violations": int(violations),
            "halted": halt_reason is not None,
            "halt_reason": halt_reason,
            "ticks": ticks,
            "tick_p50_ms": float(np.percentile(tt, 50)),
            "tick_p99_ms": float(np.percentile(tt, 99)),
            "controller_tick_p50_ms": float(np.percentile(tt, 50)),
            "controller_tick_p99_ms": float(np.percentile(tt, 99)),
            "realtime_factor": float(ticks * self.dt / wall) if wall > 0 else float("inf"),
            "qp_failures": len(self.failed_qp),
            "qp_failures_by_status": dict(Counter(str(f["status"]) for f in self.failed_qp)),
            "tracker_records_lost": int(getattr(self.device, "tracker_records_lost", 0)),
            "slip_detected": self.slip_detected_at is not None,
            "slip_detected_at_s": self.slip_detected_at,
            "weight_offset_cm": (None if self.weight.offset_m is None
                                 else 100 * self.weight.offset_m),
            "weight_fos": self.weight.fos,
            # the sheet on each roller [turns] now and the least over the plan (the last one
            # started), judged from cradle home's zero; None where that is not known
            "sheet_on_rollers_turns": self.sheet_turns,
            "mass_measured_kg": self.mass_measured,
            "mu_estimate": self.mu_estimate,
            "mu_replanned_with": self.mu_for_model,
            "slip_explained": self.slip_explained,
            "replans": len(self.replans),
            "replan_notes": [r["note"] for r in self.replans],
            "replan_wait_s": [r["wait_s"] for r in self.replans],
            "replan_solve_s": [r["solve_s"] for r in self.replans],
            "replan_refused": self.replan_refusal,
            "outcome": ("stopped" if halt_reason is not None else
                        "replanned" if self.replans else "completed"),
            **({} if plant_s is None else
               {"plant_time_per_tick_ms": 1e3 * plant_s / max(ticks, 1)}),
        }


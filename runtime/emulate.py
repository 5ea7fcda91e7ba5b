"""The whole bed emulated behind its two serial protocols (``cradle emulate``).

:class:`BedEmulator` runs the virtual bed's physics in real time and serves it on two
pseudo-terminals, so that ``cradle execute plan.json --tracker /dev/pts/N --motors
/dev/pts/M`` (:class:`~runtime.serial_bed.SerialBed`) drives it through the operating
system's serial layer exactly as it would drive the real bed:

* motors: a :class:`~runtime.emulators.motor_emulator.MotorControllerEmulator` (the
  protocol of ``docs/protocol.md``, 100 ms watchdog) drives the virtual bed's
  :class:`~runtime.sim.motors.ServoMotors`, stepped at 1 kHz on the wall clock in the
  emulator's own thread;
* body: a thread settles the body with the planner's forward model
  (:class:`planner.model.forward.ForwardModel`, slip included) for the present joints at
  :data:`PHYSICS_HZ`, with the scenario's true patient and disturbances (as
  :class:`~runtime.sim.virtual_bed.VirtualBed` does);
* tracker: a :class:`~runtime.emulators.tracker_emulator.TrackerEmulator` (Flock of Birds,
  POSITION/ANGLES) streams the true sensor pose at the scenario's tracker rate, with its
  latency (the pose of ``latency_s`` ago) and noise.

The scenario's clock (disturbance times) starts at the controller's first ENABLE: the
executor's first command. Before anything moves the patient hangs at ``p_start`` (by
default the start of the default turn plan: :func:`planner.tasks.task_spec` of
``Task("turn")`` for the default patient, bed and limits).

:func:`serve` is ``cradle emulate``: it prints ``tracker=<path> motors=<path>`` as its first
line and serves until SIGINT or SIGTERM. Fault injection from outside: SIGUSR1 pulls the
tracker's cable (the pty is hung up), SIGUSR2 makes the controller go silent.

SIGINT and SIGTERM are the operator's stop in the emulator's terms (the stop button of the
emulated bed, :meth:`BedEmulator.operator_stop`): the emulated controller does what a STOP
request does (the motors decelerate within their limits and hold; rollers braked, the sheet
never released; STOPPED set, so a connected host's SET_TARGETS is refused), the emulator
keeps serving both ports and the body until the joints are at rest (every joint slower
than :data:`REST_SPEED` for :data:`REST_HOLD_S`, at most :data:`STOP_TIMEOUT_S`), and only
then ends. The reason,
the speed at the signal and the travel and time to rest go to stderr and to the final
JSON line (``operator_stop``). Exit 5 when the motors were moving at the signal (a motion
was stopped), 0 when they were at rest. Further SIGINT/SIGTERM during the stop are counted
and do not cut it short; SIGKILL is left to the host side (the emulator simply vanishes,
its ports hang up). SIGHUP (the terminal the emulator runs in closed) is the same stop:
before, it ended the emulator at once, its motors mid-motion, the ports hung up, no final
line; started with SIGHUP ignored (``nohup``) it keeps it ignored. Output to a closed
terminal is dropped, so that the stop is not cut short by a failed write.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from collections import deque

import numpy as np

from planner import commandline
from planner.model.forward import ForwardModel
from planner.model.functions import BedModel
from planner.params import Bed, Limits, Patient

from .drivers.bird_calibration import Calibration
from .emulators.motor_emulator import FaultInjection, MotorControllerEmulator
from .emulators.tracker_emulator import TrackerEmulator
from .serial_bed import REST_TOLERANCE, REST_WINDOW_S
from .sim.scenario import Scenario
from .sim.virtual_bed import VirtualBed

PHYSICS_HZ = 100.0
"""Rate at which the body is settled for the present joints [Hz]."""
MOTOR_HZ = 1000.0
"""Rate at which the motor emulator steps the servo motors [Hz]."""
HISTORY_S = 2.0
"""How much pose history is kept for the tracker's latency [s]."""
REST_SPEED = REST_TOLERANCE / REST_WINDOW_S
"""A joint slower than this is at rest [rad/s] (2e-3: 0.11 deg/s): the executor's own test
of rest before it disables the drives (:meth:`runtime.serial_bed.SerialBed.wait_at_rest`,
1e-4 rad in 0.05 s), so that a bed it parked as at rest is at rest here too (before, 1e-3:
a joint creeping at 0.001 rad/s after the executor had parked the bed made ``cradle
emulate`` end with exit 5, "motors were moving", in one of six runs of the serial slip
test)..."""
REST_HOLD_S = 0.1
"""... when every joint has stayed so for this long [s] (not a turning point of the
servo's overshoot)."""
STOP_TIMEOUT_S = 5.0
"""Longest wait for the joints to come to rest after an operator's stop [s] (from the
planning limits' speeds a stop takes well under a second)."""
EXIT_STOPPED = 5
"""``cradle emulate``'s exit code when a signal stopped moving motors (the operator's stop)."""


def default_start(patient: Patient | None = None, bed: Bed | None = None,
                  limits: Limits | None = None) -> np.ndarray:
    """The start pose of the default turn (``task_spec(Task('turn'), ...).p_start``)."""
    from planner.tasks import Task, task_spec

    return np.asarray(task_spec(Task("turn"), patient or Patient(), bed or Bed(),
                                limits or Limits()).p_start, float)


class BedEmulator:
    """The virtual bed served on two pseudo-terminals; see the module docstring.

    ``patient``, ``bed``, ``limits`` are the planned ones (the scenario derives the true
    patient from them); ``p_start`` the pose the patient hangs at; ``calibration`` the
    tracker calibration the driver will use (default: the identity). :meth:`start` opens
    the ptys and starts the threads; :attr:`tracker_path` and :attr:`motors_path` are
    then the ports to open; :meth:`stop` ends everything. Also a context manager.
    """

    def __init__(self, scenario: Scenario | None = None, p_start=None,
                 patient: Patient | None = None, bed: Bed | None = None,
                 limits: Limits | None = None, calibration: Calibration | None = None,
                 model: BedModel | None = None, forward: ForwardModel | None = None,
                 physics_hz: float = PHYSICS_HZ, motor_hz: float = MOTOR_HZ):
        self.planned_patient = patient or Patient()
        self.bed_params = bed or Bed()
        self.limits = limits or Limits()
        self.scenario = scenario or Scenario()
        self.p_start = (default_start(self.planned_patient, self.bed_params, self.limits)
                        if p_start is None else np.asarray(p_start, float).copy())
        if model is None or model.bed != self.bed_params:
            model = BedModel(self.bed_params)
        self.plant = VirtualBed(model, self.planned_patient, self.limits, self.scenario,
                                self.p_start, forward=forward)
        """The virtual bed whose motors, forward model, true patient and sheet are used
        (its own clock and simulated tracker are not)."""
        self.physics_period = 1.0 / float(physics_hz)
        self.controller = MotorControllerEmulator(self.plant.motors, step_hz=motor_hz,
                                                  torques=self.plant.measured_roller_torques)
        self.tracker = TrackerEmulator(self._tracker_pose, calibration or Calibration(),
                                       rate_hz=self.scenario.tracker_rate_hz)
        self._body_lock = threading.Lock()
        self._history: deque[tuple[float, tuple[float, float, float]]] = deque(
            maxlen=int(HISTORY_S * physics_hz) + 2)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = None
        """:func:`time.monotonic` of the controller's first ENABLE (the scenario's t = 0)."""
        self.physics_steps = 0
        self.physics_overruns = 0
        """Physics steps started more than one period late (the body lagged the motors)."""
        self.physics_errors: list[str] = []
        self.tracker_hung_up_at: float | None = None
        self._frozen_pose: tuple[float, float, float] | None = None
        """The pose a frozen tracker sends (the scenario's ``tracker_freeze_at_s``)."""
        self.controller_silenced_at: float | None = None
        self._record_pose(time.monotonic())

    # ------------------------------------------------------------------ life cycle
    def start(self) -> BedEmulator:
        if self._thread is not None:
            return self
        self.controller.start()
        self.tracker.start()
        self._thread = threading.Thread(target=self._physics, name="bed-emulator-physics",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the physics, the tracker and the controller (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.tracker.stop()
        self.controller.stop()

    def __enter__(self) -> BedEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def tracker_path(self) -> str:
        return self.tracker.slave_path

    @property
    def motors_path(self) -> str:
        return self.controller.slave_path

    # ------------------------------------------------------------------ faults
    def pull_tracker_cable(self) -> None:
        """Hang up the tracker's pty: the driver's next read raises ``TrackerLost``."""
        self.tracker_hung_up_at = time.monotonic()
        self.tracker.hang_up()

    def silence_controller(self) -> None:
        """The controller stops answering (it still runs its watchdog)."""
        self.controller_silenced_at = time.monotonic()
        self.controller.faults = FaultInjection(silent=True)

    def operator_stop(self, reason: str, timeout_s: float = STOP_TIMEOUT_S,
                      poll_s: float = 0.005) -> dict:
        """The operator's stop: the controller stops the motion
        (:meth:`~runtime.emulators.motor_emulator.MotorControllerEmulator.stop_motion`)
        and this waits, serving on, until every joint has stayed slower than
        :data:`REST_SPEED` for :data:`REST_HOLD_S` (or ``timeout_s`` [s] passed). Returns
        ``{reason, moving, speed_at_stop_rad_s, travel_rad, peak_travel_rad, rest_after_s,
        at_rest, q_at_stop, q_at_rest}``: ``moving``, a joint was faster than
        :data:`REST_SPEED` at the stop; ``travel_rad`` per joint from the stop to rest,
        ``peak_travel_rad`` the largest excursion from where the stop began (the servo
        overshoots and comes back) [rad]; ``rest_after_s`` from the stop to the start of the
        quiet interval."""
        c = self.controller
        with c.lock:
            q0 = self.plant.motors.q.copy()
            speed = c.stop_motion()
        t0 = time.monotonic()
        peak = np.zeros(4)
        quiet_since: float | None = t0 if speed <= REST_SPEED else None
        while True:
            now = time.monotonic()
            if quiet_since is not None and now - quiet_since >= REST_HOLD_S:
                break
            if now - t0 >= timeout_s:
                break
            time.sleep(poll_s)
            with c.lock:
                v = float(np.max(np.abs(self.plant.motors.v)))
                peak = np.maximum(peak, np.abs(self.plant.motors.q - q0))
            if v > REST_SPEED:
                quiet_since = None
            elif quiet_since is None:
                quiet_since = time.monotonic()
        with c.lock:
            q1 = self.plant.motors.q.copy()
        at_rest = quiet_since is not None and time.monotonic() - quiet_since >= REST_HOLD_S
        return {"reason": reason, "moving": speed > REST_SPEED, "speed_at_stop_rad_s": speed,
                "travel_rad": np.abs(q1 - q0).tolist(), "peak_travel_rad": peak.tolist(),
                "rest_after_s": (quiet_since if at_rest else time.monotonic()) - t0,
                "at_rest": at_rest, "q_at_stop": q0.tolist(), "q_at_rest": q1.tolist()}

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """The scenario's clock [s]: 0 until the first ENABLE, then the time since it."""
        return 0.0 if self.t0 is None else time.monotonic() - self.t0

    @property
    def p_true(self) -> np.ndarray:
        with self._body_lock:
            return self.plant.p_true.copy()

    def snapshot(self) -> dict:
        """The true state now: pose, slip, margin, joints and their rates, controller."""
        with self.controller.lock:
            q, v = self.plant.motors.q.copy(), self.plant.motors.v.copy()
        with self._body_lock:
            p = self.plant.p_true.copy()
            slip, margin = self.plant.slip_total, self.plant.margin_true
        c = self.controller
        return {"t": self.time, "p_true": p.tolist(), "slip_total_m": float(slip),
                "margin_true": float(margin), "q": q.tolist(), "v": v.tolist(),
                "enabled": c.enabled, "holding": c.holding, "stopped": c.stopped,
                "watchdog_tripped": c.watchdog_tripped, "watchdog_trips": c.stats.watchdog_trips,
                "requests": dict(c.stats.requests), "tracker_records": self.tracker.records_sent,
                "physics_steps": self.physics_steps, "physics_overruns": self.physics_overruns,
                "physics_errors": len(self.physics_errors)}

    # ------------------------------------------------------------------ threads
    def _record_pose(self, now: float) -> None:
        self._history.append((now, self.plant.tracker.sensor_pose(self.plant.p_true)))

    def _tracker_pose(self) -> tuple[float, float, float]:
        """The sensor pose of ``latency_s`` ago with the scenario's noise (tracker thread)."""
        sc = self.scenario
        when = time.monotonic() - sc.tracker_latency_s
        with self._body_lock:
            pose = self._history[0][1]
            for t, ps in reversed(self._history):
                if t <= when:
                    pose = ps
                    break
            freeze = sc.tracker_freeze_at_s
            if freeze is not None and self.t0 is not None and when - self.t0 >= freeze:
                # a sensor that lies (the scenario's freeze_at_s): the pose of that instant
                if self._frozen_pose is None:
                    self._frozen_pose = pose
                pose = self._frozen_pose
        x, y, phi = pose
        if sc.tracker_noise_pos_m or sc.tracker_noise_phi:
            n = self.plant.rng.normal(size=3)
            x, y = x + sc.tracker_noise_pos_m * n[0], y + sc.tracker_noise_pos_m * n[1]
            phi = phi + sc.tracker_noise_phi * n[2]
        return x, y, phi

    def _physics(self) -> None:
        period = self.physics_period
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            now = time.monotonic()
            if now - next_t > period:
                self.physics_overruns += 1
                next_t = now
            next_t += period
            self._settle(now)

    def _settle(self, now: float) -> None:
        """One physics step at :func:`time.monotonic` ``now`` [s]: the virtual bed settles
        the body for the joints the motors have now (:meth:`VirtualBed.settle`)."""
        with self.controller.lock:
            q = self.plant.motors.q.copy()
            if self.t0 is None and self.controller.enabled:
                self.t0 = now
            if self.t0 is not None:      # the scenario's stalled motor, when due
                self.plant.stall_if_due(now - self.t0)
        t = 0.0 if self.t0 is None else now - self.t0
        with self._body_lock:
            try:
                self.plant.settle(t, q)
            except Exception as exc:  # the body stays where it was; counted, reported
                if len(self.physics_errors) < 100:
                    self.physics_errors.append(f"t = {t:.3f} s: {type(exc).__name__}: {exc}")
                return
            self._record_pose(now)
            self.physics_steps += 1


def serve(scenario_path: str | None = None, plan_path: str | None = None,
          out=None, err=None) -> int:
    """``cradle emulate``: build the emulator (the patient at the plan's start, or at the
    default turn's), print ``tracker=<path> motors=<path>`` (flushed), serve until SIGINT or
    SIGTERM; then the operator's stop (:meth:`BedEmulator.operator_stop`: the motors brought
    to rest within their limits while the ports are still served), stop, and print the final
    true state and the stop as one JSON line ``{"stopped": {...}, "operator_stop": {...}}``.
    Returns 5 (:data:`EXIT_STOPPED`) if the motors were moving at the signal, else 0.
    SIGUSR1 pulls the tracker's cable, SIGUSR2 silences the controller."""
    out = out or sys.stdout
    err = err or sys.stderr
    scenario = Scenario.from_toml(scenario_path) if scenario_path else Scenario()
    kw: dict = {}
    if plan_path:
        from planner import planfile
        from planner.planfile import plan_objects

        doc = planfile.load(plan_path)
        kw["patient"], kw["bed"], kw["limits"] = plan_objects(doc)
        kw["p_start"] = np.asarray(doc["samples"]["p"][0], float)
    emu = BedEmulator(scenario, **kw)
    stop = threading.Event()
    wake = threading.Event()
    pending: list[str] = []
    signals: list[str] = []

    def on_stop(signum, frame):
        signals.append(signal.Signals(signum).name)
        stop.set()
        wake.set()

    def on_fault(signum, frame):
        pending.append("tracker" if signum == signal.SIGUSR1 else "controller")
        wake.set()

    handlers = {signal.SIGINT: on_stop, signal.SIGTERM: on_stop,
                signal.SIGUSR1: on_fault, signal.SIGUSR2: on_fault}
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:       # not under nohup
        handlers[signal.SIGHUP] = on_stop
    previous = {s: signal.signal(s, h) for s, h in handlers.items()}

    def say(msg: str) -> None:      # dropped once err cannot be written (a closed terminal)
        commandline.say(msg, err)
    report: dict | None = None
    try:
        emu.start()
        p = emu.p_start
        print(f"tracker={emu.tracker_path} motors={emu.motors_path}", file=out, flush=True)
        say(f"cradle emulate: patient at x_c = {p[0]:.3f} m, y_c = {p[1]:.3f} m, "
            f"phi = {math.degrees(p[2]):.1f} deg, alpha = {math.degrees(p[3]):.1f} deg; "
            "SIGINT/SIGTERM/SIGHUP: the operator's stop (motors to rest, then end), SIGUSR1 "
            "pulls the tracker cable, SIGUSR2 silences the controller")
        while not stop.is_set():
            wake.wait(1.0)
            wake.clear()
            while pending and not stop.is_set():
                what = pending.pop(0)
                if what == "tracker":
                    emu.pull_tracker_cable()
                else:
                    emu.silence_controller()
                say(f"cradle emulate: {what} fault injected at t = {emu.time:.3f} s")
        reason = f"operator stop ({signals[0]})"
        n_signals = len(signals)
        report = emu.operator_stop(reason)
        report["signals_during_stop"] = len(signals) - n_signals
        travel = math.degrees(max(report["peak_travel_rad"]))
        say(f"cradle emulate: {reason} at t = {emu.time:.3f} s: "
            + (f"motors stopped from {report['speed_at_stop_rad_s']:.3f} rad/s, "
               f"{'at rest' if report['at_rest'] else 'NOT at rest'} after "
               f"{report['rest_after_s']:.2f} s, travel {travel:.2f} deg"
               if report["moving"] else "motors at rest"))
    finally:
        emu.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    try:
        print(json.dumps({"stopped": emu.snapshot(), "operator_stop": report}), file=out,
              flush=True)
    except (BrokenPipeError, ValueError, OSError):
        pass
    return EXIT_STOPPED if report is not None and report["moving"] else 0

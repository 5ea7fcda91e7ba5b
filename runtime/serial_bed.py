"""The real bed behind the executor's :class:`~runtime.interface.BedDevice` interface: the
magnetic tracker (:class:`~runtime.drivers.flock_of_birds.FlockOfBirdsDriver`) and the
motor controller (:class:`~runtime.drivers.motor_controller.MotorControllerDriver`) on
their serial ports (``cradle execute --tracker PATH --motors PATH``; ``cradle emulate``
serves both on pseudo-terminals).

Clock: :func:`time.monotonic` (:meth:`SerialBed.now`); :meth:`SerialBed.wait_until`
sleeps, reading the tracker's stream meanwhile so that every record is stamped when it
arrives. The tracker runs in STREAM mode (started at the first :meth:`~SerialBed.read_tracker`,
so that nothing stale sits in the port's buffer); a record is mapped to the bed frame by
the driver's calibration. Encoders (and the roller torques from a version-2 controller
that measures them) are read each tick (one READ_SENSORS or READ_ENCODERS transaction)
and stamped on the host's clock (the middle of the transaction), so that the supervisor
compares like with like. The drives are enabled at the first :meth:`~SerialBed.command`
(before that no watchdog runs: building the executor may take seconds); a command is one
SET_TARGETS (the driver's bounded retries: at most ``(retries + 1) * timeout_s``);
:meth:`~SerialBed.hold` is STOP (decelerate and hold, rollers braked).

Faults never escape as exceptions: a lost tracker (``TrackerLost``: the port hung up, the
cable pulled), an unavailable controller (``ControllerUnavailable``: no answer after the
retries, or the port failed) or a refused command (``CommandRejected``) is recorded in
:attr:`SerialBed.faults`, and the device goes on answering: :meth:`~SerialBed.read_tracker`
and :meth:`~SerialBed.read_encoders` return the last good sample (which the supervisor
sees getting stale: ``tracker_timeout_s``, ``encoder_timeout_s``). Pass
:meth:`SerialBed.tick_hook` to the executor (``Executor(..., tick_hook=bed.tick_hook)``, as
:func:`execute_on_serial` does) and the first fault also requests a controlled stop from
the executor's supervisor at once, with the fault as the halt reason (in the log): the
stop starts in the tick the fault is seen in, or the next one. A controller that failed
(unavailable, or refused for any reason but OUT_OF_RANGE: watchdog tripped, stopped,
fault) is not commanded again in this run: it
holds the joints by itself (its watchdog at the latest 100 ms after the last accepted
request); :meth:`~SerialBed.hold` still tries one STOP.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import serial

from planner.errors import CradleError, ParameterError

from .drivers.bird_calibration import Calibration
from .drivers.flock_of_birds import FlockOfBirdsDriver, TrackerError
from .drivers.motor_controller import (
    DEFAULT_RETRIES,
    DEFAULT_TIMEOUT_S,
    CommandRejected,
    ControllerUnavailable,
    MotorControllerDriver,
)
from .drivers.motor_protocol import LINE_RATE_BAUD, NackReason
from .interface import EncoderSample, TrackerSample, first_fault_reason

_IO = (CradleError, serial.SerialException, OSError, ValueError)
"""What a driver call may raise (its own errors; the rest only defensively)."""
MAX_WAKEUPS_PER_WAIT = 200
"""A guard in :meth:`SerialBed.wait_until`: after this many wake-ups of the tracker's
port within one wait (a port that keeps reporting readiness without data), sleep."""

REST_TOLERANCE = 1e-4
"""The joints count as at rest when none moved more than this [rad] ..."""
REST_WINDOW_S = 0.05
"""... over this long [s]."""
REST_TIMEOUT_S = 3.0
"""Longest wait for the joints to come to rest before the drives are disabled [s]."""


class BedPortError(CradleError):
    """A port of the bed cannot be opened (nothing has moved): a bad ``--tracker`` or
    ``--motors``, exit code 2 like any bad argument."""

    exit_code = 2


class SerialBed:
    """The bed on two serial ports; see the module docstring.

    ``tracker_port``, ``motors_port``: device paths. ``calibration``: the tracker's
    sensor-to-bed transform (a :class:`~runtime.drivers.bird_calibration.Calibration` or
    its dict; default the identity). ``tracker_latency_s`` is subtracted from the records'
    arrival times. ``motor_timeout_s`` and ``motor_retries``: the controller driver's
    reply timeout and resends. ``progress`` is told about faults as they happen.

    :attr:`faults`: the faults seen, oldest first, each ``{"t", "device", "error",
    "message"}`` (``t`` on :meth:`now`'s clock). A port that cannot be opened raises
    :class:`BedPortError` (nothing has moved).
    """

    def __init__(self, tracker_port: str, motors_port: str,
                 calibration: Calibration | Mapping | None = None, *,
                 full_scale_in: float = 36, tracker_baudrate: int = 115200,
                 tracker_latency_s: float = 0.0, motor_timeout_s: float = DEFAULT_TIMEOUT_S,
                 motor_retries: int = DEFAULT_RETRIES, motor_baudrate: int = LINE_RATE_BAUD,
                 progress: Callable[[str], None] | None = None):
        self.progress = progress or (lambda m: None)
        self.faults: list[dict] = []
        if isinstance(tracker_port, str) and isinstance(motors_port, str) and \
                os.path.realpath(tracker_port) == os.path.realpath(motors_port):
            raise ParameterError("--motors", motors_port, f"is the tracker's port too "
                                 f"({tracker_port}): the tracker and the motor controller "
                                 "are on two ports (cradle emulate prints both)")
        try:
            self.tracker = FlockOfBirdsDriver(tracker_port, full_scale_in, calibration,
                                              baudrate=tracker_baudrate,
                                              latency_s=tracker_latency_s)
        except (TrackerError, ControllerUnavailable) as exc:
            raise BedPortError(exc.message, exc.hint) from None
        try:
            self.motors = MotorControllerDriver(motors_port, motor_timeout_s, motor_retries,
                                                baudrate=motor_baudrate)
        except BaseException as exc:
            self.tracker.close()
            if isinstance(exc, ControllerUnavailable):
                raise BedPortError(exc.message, "check the port name and the cable") from None
            raise
        try:       # a first exchange, before anything moves: is a controller there at all?
            self.motors.identify()
        except BaseException as exc:
            self.tracker.close()
            self.motors.close()
            if isinstance(exc, ControllerUnavailable):
                raise BedPortError(
                    f"no motor controller answers on {motors_port} ({exc.command}: "
                    f"{exc.cause})", "check the controller's cable and power, and that "
                    "--motors names the controller's port and --tracker the tracker's (not "
                    "swapped)") from None
            raise
        self._fd = getattr(self.tracker, "_fd", None)   # the tracker port, for select()
        self.tracker_ok = True
        self.motors_ok = True
        self.enabled = False
        self.streaming = False
        self.closed = False
        self._last_tracker: TrackerSample | None = None
        self._last_encoders: EncoderSample | None = None
        self.controller_t: float | None = None
        """The controller's clock at the last encoder reading [s]."""
        self.commands_sent = 0
        self._supervisor = None
        self._stop_requested = False

    # ------------------------------------------------------------------ faults
    def _fault(self, device: str, exc: BaseException) -> None:
        msg = exc.message if isinstance(exc, CradleError) else f"{type(exc).__name__}: {exc}"
        self.faults.append({"t": self.now(), "device": device, "error": type(exc).__name__,
                            "message": msg})
        self.progress(f"{device} fault: {msg}")
        self._request_stop()

    def _request_stop(self) -> None:
        if self._supervisor is not None and self.faults and not self._stop_requested:
            self._stop_requested = True
            self._supervisor.request_stop(self.fault_reason)

    @property
    def fault_reason(self) -> str | None:
        """The first fault, as a halt reason (None if none)."""
        return first_fault_reason(self.faults)

    @property
    def tracker_records_lost(self) -> int:
        """Tracker records lost so far: the decoder's losses of phase (a dropped, doubled
        or flipped byte costs the record it was in) plus the records the plausibility gate
        dropped."""
        return int(self.tracker.decoder.resyncs) + int(self.tracker.implausible)

    def tick_hook(self, executor, t: float) -> None:
        """For ``Executor(tick_hook=...)``: binds the executor's supervisor, whose stop is
        then requested as soon as a fault is seen (a fault before the first tick: now).
        The supervisor checks after the tick's measurement, so a fault seen while waiting
        for the tick or while measuring stops the run in this tick; one seen while
        commanding, in the next."""
        self._supervisor = executor.supervisor
        self._request_stop()

    # ------------------------------------------------------------------ BedDevice
    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t: float) -> None:
        """Sleep until ``t`` (:func:`time.monotonic`), reading the tracker's records as
        they arrive (and confirming a record once the line has been quiet after it)."""
        wakeups = 0
        while True:
            now = time.monotonic()
            remaining = t - now
            if remaining <= 0:
                return
            if not (self.streaming and self.tracker_ok and self._fd is not None) \
                    or wakeups >= MAX_WAKEUPS_PER_WAIT:
                time.sleep(remaining)
                continue
            pending_t = self.tracker.decoder.pending_t
            wait = remaining
            if pending_t is not None:   # the driver accepts it after guard_s of quiet
                wait = min(remaining, max(0.0, pending_t + self.tracker.guard_s - now) + 1e-4)
            try:
                select.select([self._fd], [], [], wait)
            except (OSError, ValueError):
                time.sleep(min(remaining, 0.001))
            wakeups += 1
            self._poll_tracker()

    def _poll_tracker(self) -> None:
        if not self.tracker_ok:
            return
        try:
            s = self.tracker.read_latest()
        except _IO as exc:
            self.tracker_ok = False
            self._fault("tracker", exc)
            return
        if s is not None:
            self._last_tracker = s

    def read_tracker(self) -> TrackerSample | None:
        """The newest record (bed frame); after a tracker fault the last good one."""
        if self.tracker_ok and not self.streaming:
            try:
                self.tracker.select_position_angles()
                self.tracker.start_stream()
                self.streaming = True
            except _IO as exc:
                self.tracker_ok = False
                self._fault("tracker", exc)
        if self.streaming:
            self._poll_tracker()
        return self._last_tracker

    def read_encoders(self) -> EncoderSample | None:
        """The joints now, and the roller torques from a controller that measures them
        (one READ_SENSORS; from a version-1 controller one READ_ENCODERS and ``tau`` None),
        stamped on the host's clock; after a controller fault the last good reading. The
        controller's version (HELLO, ``docs/protocol.md`` section 7) was asked when the
        ports opened."""
        if not self.motors_ok:
            return self._last_encoders
        try:
            t0 = time.monotonic()
            r = self.motors.read_sensors()
        except _IO as exc:
            self.motors_ok = False
            self._fault("motors", exc)
            return self._last_encoders
        t1 = time.monotonic()
        self.controller_t = r.t
        self._last_encoders = EncoderSample(0.5 * (t0 + t1), np.asarray(r.q, float),
                                            None if r.tau is None else np.asarray(r.tau, float))
        return self._last_encoders

    def command(self, q: np.ndarray, qdot_ff: np.ndarray) -> None:
        """SET_TARGETS (ENABLE first, once); not sent after a controller fault."""
        if not self.motors_ok:
            return
        try:
            if not self.enabled:
                self.motors.enable()
                self.enabled = True
            self.motors.set_targets(q, qdot_ff)
            self.commands_sent += 1
        except CommandRejected as exc:
            if exc.reason != NackReason.OUT_OF_RANGE:   # the controller holds by itself
                self.motors_ok = False
            self._fault("motors", exc)
        except _IO as exc:
            self.motors_ok = False
            self._fault("motors", exc)

    def hold(self) -> None:
        """STOP: decelerate and hold (one attempt, bounded by the driver's retries, also
        after a controller fault); then, the controller still answering, the drives are
        disabled once the joints are at rest (:meth:`park`). The executor holds at the end
        of every run: before, the drives stayed enabled and unfed while the executor closed
        its log and wrote its summary, and the controller's 100 ms watchdog tripped when that
        took longer (1 of 4 runs of ``tests/runtime/test_serial_bed.py``)."""
        if not self.enabled or self.closed:
            return
        try:
            self.motors.stop()
        except _IO as exc:
            if self.motors_ok:
                self.motors_ok = False
                self._fault("motors", exc)
        self.park()

    def park(self) -> None:
        """Disable the drives (brakes on, the sheet held) once the joints are at rest
        (:meth:`wait_at_rest`; after :data:`REST_TIMEOUT_S` at the latest: the controller's
        STOP has been decelerating them meanwhile), if they are enabled and the controller
        answers; the encoders are read every 5 ms meanwhile, which feeds the watchdog."""
        if not (self.enabled and self.motors_ok) or self.closed:
            return
        if not self.wait_at_rest():
            self.progress("the joints did not come to rest before the drives were disabled")
        try:
            self.motors.disable()
        except _IO:
            pass
        self.enabled = False

    def wait_at_rest(self, timeout_s: float = REST_TIMEOUT_S) -> bool:
        """Read the encoders until the joints have moved less than :data:`REST_TOLERANCE`
        over :data:`REST_WINDOW_S` (True), or ``timeout_s`` passed / the controller fails
        (False)."""
        end = time.monotonic() + timeout_s
        ref = None
        while time.monotonic() < end and self.motors_ok:
            try:
                q = np.asarray(self.motors.read_encoders().q, float)
            except _IO:
                return False
            now = time.monotonic()
            if ref is None or np.max(np.abs(q - ref[1])) > REST_TOLERANCE:
                ref = (now, q)
            elif now - ref[0] >= REST_WINDOW_S:
                return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        """End the tracker's stream and close both ports; the drives are disabled (brakes
        on, the sheet held) if they were enabled and still answer, only once the joints are
        at rest (:meth:`wait_at_rest`; after :data:`REST_TIMEOUT_S` at the latest: the
        controller's STOP has been decelerating them meanwhile). Idempotent, never
        raises."""
        if self.closed:
            return
        self.park()
        self.closed = True
        if self.streaming and self.tracker_ok:
            try:
                self.tracker.select_position_angles()   # any command ends STREAM
            except _IO:
                pass
        self.tracker.close()
        self.motors.close()

    def __enter__(self) -> SerialBed:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def execute_on_serial(doc: dict, tracker_port: str, motors_port: str, mode: str = "qp",
                      log_path: str | Path | None = None,
                      progress: Callable[[str], None] | None = None,
                      tick_hook: Callable | None = None, *, patient=None, supervisor=None,
                      tracker_mount: tuple[float, float] | None = None, roller_home=None,
                      **bed_kwargs):
    """Run ``doc`` on the bed at ``tracker_port`` and ``motors_port`` (the real bed, or
    ``cradle emulate``); returns the ExecutionResult (``summary["device_faults"]``: the
    faults :class:`SerialBed` saw). ``tick_hook`` is called after the bed's own (an
    operator's stop: :mod:`runtime.operator_stop`). ``patient`` (the patient on the bed,
    default the plan's), ``supervisor`` (a :class:`~runtime.supervisor.SupervisorConfig`),
    ``tracker_mount`` [m] and ``roller_home`` (the encoders' roller angles at ``gamma = 0``
    [rad], ``cradle home``'s record: the plan is then refused if it would leave less than a
    turn of sheet on a roller, :mod:`runtime.sheet_on_rollers`) go to the executor,
    ``bed_kwargs`` to :class:`SerialBed`. The ports
    are closed at the end, whatever happens. The re-planning process that answers a slip
    (:class:`runtime.replan.ReplanWorker`) is started at once with its planner built, so
    that the bed holds no longer than the re-plan itself takes."""
    from planner.model.functions import BedModel
    from planner.planfile import plan_objects

    from .console import BackgroundLines
    from .executor import Executor
    from .operator_stop import chain
    from .replan import WORKER_NICENESS, ReplanWorker, compile_ahead

    _, bed, _ = plan_objects(doc)
    model = BedModel(bed)
    compile_ahead(bed, progress)     # before the ports are opened: nothing moves meanwhile
    # from here on the progress lines are written by a thread: a terminal that does not take
    # them (Ctrl-S) must not hold a tick (runtime.console)
    lines = BackgroundLines(progress) if progress is not None else None
    say = lines.put if lines is not None else None
    try:
        device = SerialBed(tracker_port, motors_port, progress=say, **bed_kwargs)
    except BaseException:
        if lines is not None:
            lines.close()
        raise
    try:
        # a fault latched at the controller refuses the run before the drives are enabled,
        # as home and jog do (before, the controller's refusal of ENABLE ended it as a halt,
        # exit 5, without naming the fault); a controller that does not answer is the
        # executor's to find (no encoder data before the start)
        from .bed_faults import flag_names, refuse_latched_faults
        from .drivers.motor_protocol import FaultBit

        try:
            latched = flag_names(FaultBit, device.motors.read_status().faults)
        except _IO:
            latched = []
        refuse_latched_faults(latched, "then run it again")
        if roller_home is None and say is not None:
            from .sheet_on_rollers import NOT_HOMED_NOTE

            say(NOT_HOMED_NOTE)
    except BaseException:
        device.close()
        if lines is not None:
            lines.close()
        raise
    worker = ReplanWorker(niceness=WORKER_NICENESS)    # behind the real-time loop
    try:
        worker.start(bed)
        executor = Executor(doc, device, patient=patient, model=model, mode=mode,
                            log_path=log_path, progress=say,
                            tick_hook=chain(device.tick_hook, tick_hook),
                            supervisor=supervisor, tracker_mount=tracker_mount,
                            replan_worker=worker, roller_home=roller_home)
        result = executor.run()
    finally:
        device.close()
        worker.close()
        if lines is not None:
            lines.close()
    result.summary["device_faults"] = list(device.faults)
    return result


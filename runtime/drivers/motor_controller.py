"""Host driver of the four-axis motor controller (protocol: ``docs/protocol.md``,
:mod:`runtime.drivers.motor_protocol`).

Every call is one request/reply transaction: the request goes out with a fresh sequence
number, the driver waits up to ``timeout_s`` for the reply carrying that number and sends
the *same* frame again (every request is idempotent) after a timeout or a transient NACK
(BAD_CRC, BUSY), at most ``retries`` times; then it raises :class:`ControllerUnavailable`.
A final NACK (not enabled, out of range, watchdog tripped, ...) raises
:class:`CommandRejected` at once. So a call returns or raises within
``(retries + 1) * timeout_s`` plus one poll slice (``poll_s``).

The driver sends nothing on its own: no background heartbeat. While the controller is
enabled the caller's control loop must send SET_TARGETS or HEARTBEAT at least every
50 ms, or the controller's 100 ms watchdog stops and holds the motors (then only a new
:meth:`MotorControllerDriver.enable` lets them move again).

Versions (``docs/protocol.md``, section 7): :meth:`MotorControllerDriver.identify` sends
HELLO once and remembers the answer (:attr:`MotorControllerDriver.info`); a version-1
controller NACKs it UNKNOWN_COMMAND and is then known as version 1.
:meth:`MotorControllerDriver.read_sensors` reads the encoders and, from a version-2
controller with the ROLLER_TORQUE feature, the roller torques (one READ_SENSORS), else the
encoders alone (READ_ENCODERS) with the torques None.

Lines: nothing here touches RTS or DTR (``docs/protocol.md``, section 1). A port that
hangs up (read or write fails with :class:`serial.SerialException` / OSError) raises
:class:`ControllerUnavailable` at once, without retries.
"""

from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import serial

from planner.errors import CradleError, ParameterError

from .motor_protocol import (
    INT32_MAX,
    LINE_RATE_BAUD,
    PER_RAD,
    RETRYABLE_NACKS,
    Ack,
    Command,
    Disable,
    Enable,
    Encoders,
    Feature,
    FrameDecoder,
    Heartbeat,
    Hello,
    Message,
    MessageError,
    Nack,
    NackReason,
    ReadEncoders,
    ReadSensors,
    ReadStatus,
    Sensors,
    SetTargets,
    Status,
    Stop,
    Version,
    decode_message,
    encode_message,
)
from .port_lock import IN_USE_HINT, port_in_use

DEFAULT_TIMEOUT_S = 0.02
DEFAULT_RETRIES = 3
DEFAULT_POLL_S = 0.002
"""Read slice [s]: how far past its deadline a wait may run."""


class MotorControllerError(CradleError):
    """Base of the motor-controller driver's errors."""

    exit_code = 1


class ControllerUnavailable(MotorControllerError):
    """No valid answer from the motor controller on ``port`` to ``command`` after
    ``attempts`` tries (or the port failed): ``cause`` says what happened last."""

    def __init__(self, port: str, command: str, cause: str, attempts: int = 0):
        self.port = port
        self.command = command
        self.cause = cause
        self.attempts = attempts
        tries = f" after {attempts} attempt{'s' if attempts != 1 else ''}" if attempts else ""
        super().__init__(f"motor controller on {port} unavailable: {command}{tries}: {cause}",
                         hint="check the cable and the controller's power (it holds the "
                              "joints by itself 100 ms after the last command)")


class CommandRejected(MotorControllerError):
    """The controller refused ``command`` with NACK ``reason`` (a retry would not help)."""

    def __init__(self, port: str, command: str, reason: int):
        self.port = port
        self.command = command
        try:
            self.reason: NackReason | int = NackReason(reason)
            name = self.reason.name
        except ValueError:
            self.reason, name = reason, f"0x{reason:02X}"
        hints = {NackReason.NOT_ENABLED: "enable the controller first",
                 NackReason.WATCHDOG_TRIPPED: "the watchdog stopped the motors: enable again",
                 NackReason.STOPPED: "the motors were stopped: enable again",
                 NackReason.OUT_OF_RANGE: "the target is outside the controller's limits",
                 NackReason.FAULT: "read the status and clear the fault"}
        super().__init__(f"motor controller on {port} refused {command}: {name}",
                         hint=hints.get(self.reason, ""))


class EncoderReading(NamedTuple):
    """``(t, q)``: joint angles ``q`` [rad] latched at ``t`` [s] of the controller's clock."""

    t: float
    q: np.ndarray


class SensorReading(NamedTuple):
    """``(t, q, tau)``: joint angles ``q`` [rad] and the roller motors' torques ``tau =
    (tau_roller1, tau_roller2)`` [N m] (positive: winding the sheet onto the roller; None
    when the controller does not measure them) latched at ``t`` [s] of its clock."""

    t: float
    q: np.ndarray
    tau: np.ndarray | None


@dataclass(frozen=True)
class ControllerInfo:
    """What HELLO told: the controller's protocol ``version`` (1: it does not know HELLO)
    and its feature bits (:class:`~runtime.drivers.motor_protocol.Feature`)."""

    version: int
    features: int = 0

    @property
    def roller_torque(self) -> bool:
        """READ_SENSORS carries the roller torques."""
        return self.version >= 2 and bool(self.features & Feature.ROLLER_TORQUE)


@dataclass
class DriverStats:
    """Counters of one driver: transactions, retries, timeouts, NACKs, stale replies
    (another sequence number, or the wrong type), undecodable frames."""

    transactions: int = 0
    retries: int = 0
    timeouts: int = 0
    nacks: int = 0
    stale_replies: int = 0
    bad_messages: int = 0


_Q_LIMIT = INT32_MAX / PER_RAD


def _vector(name: str, v) -> tuple[float, float, float, float]:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(name, v, "needs four numbers") from None
    if a.shape != (4,):
        raise ParameterError(name, v, f"needs four values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, v, "must be finite")
    if np.any(np.abs(a) > _Q_LIMIT):
        raise ParameterError(name, v, f"exceeds the protocol's range +-{_Q_LIMIT:.0f}")
    return tuple(float(x) for x in a)  # type: ignore[return-value]


class MotorControllerDriver:
    """The motor controller on ``port`` (a device path, or an open or unopened
    :class:`serial.Serial` that the driver then owns: it sets its ``timeout`` to ``poll_s``
    and its ``write_timeout`` to ``timeout_s``, and closes it in :meth:`close`).

    ``timeout_s`` [s] is the wait for each reply, ``retries`` the resends after a timeout
    or a transient NACK. Thread-safe (one transaction at a time).
    """

    def __init__(self, port: str | serial.Serial, timeout_s: float = DEFAULT_TIMEOUT_S,
                 retries: int = DEFAULT_RETRIES, *, baudrate: int = LINE_RATE_BAUD,
                 poll_s: float = DEFAULT_POLL_S):
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ParameterError("timeout_s", timeout_s, "must be > 0")
        if not (isinstance(retries, int) and retries >= 0):
            raise ParameterError("retries", retries, "must be an integer >= 0")
        if not (isinstance(poll_s, (int, float)) and poll_s > 0):
            raise ParameterError("poll_s", poll_s, "must be > 0")
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self.poll_s = float(min(poll_s, timeout_s))
        self.stats = DriverStats()
        self._decoder = FrameDecoder()
        self._lock = threading.Lock()
        self._seq = random.randrange(256)   # replies left from an earlier session won't match
        self.info: ControllerInfo | None = None
        """The controller's version and features (None before :meth:`identify`)."""
        if isinstance(port, str):
            self.port = port
            try:
                self._ser = serial.Serial(port, baudrate=baudrate, timeout=self.poll_s,
                                          write_timeout=self.timeout_s, exclusive=True)
            except (serial.SerialException, OSError, ValueError) as e:
                if port_in_use(e):         # one program at a time (drivers/port_lock.py)
                    raise ControllerUnavailable(port, "open", IN_USE_HINT) from None
                raise ControllerUnavailable(port, "open", str(e)) from None
        else:
            self._ser = port
            self.port = str(getattr(port, "port", None) or port)
            try:
                self._ser.timeout = self.poll_s
                self._ser.write_timeout = self.timeout_s
                if not self._ser.is_open:
                    self._ser.open()
            except (serial.SerialException, OSError, ValueError) as e:
                raise ControllerUnavailable(self.port, "open", str(e)) from None
        try:
            self._ser.reset_input_buffer()      # stale replies of an earlier session
        except (serial.SerialException, OSError) as e:
            raise ControllerUnavailable(self.port, "open", str(e)) from None

    # ------------------------------------------------------------------ commands
    def enable(self) -> None:
        """Power the drives; they hold the present position until :meth:`set_targets`.
        Also clears a tripped watchdog or a STOP."""
        self._command(Enable())

    def disable(self) -> None:
        """Hold with the brakes and power the drives down (the sheet is never released)."""
        self._command(Disable())

    def set_targets(self, q, qdot_ff) -> None:
        """Position targets ``q`` [rad] for the four joints with velocity feed-forward
        ``qdot_ff`` [rad/s] (sent as whole micro-units); returns when ACKed."""
        self._command(SetTargets(_vector("q", q), _vector("qdot_ff", qdot_ff)))

    def read_encoders(self) -> EncoderReading:
        """``(t, q)``: the controller's clock [s] and the four joint angles [rad]."""
        r = self._transact(ReadEncoders(), Encoders)
        return EncoderReading(r.t, np.array(r.q, dtype=float))

    def identify(self) -> ControllerInfo:
        """The controller's protocol version and features: HELLO once (then remembered in
        :attr:`info`). A controller that answers NACK UNKNOWN_COMMAND is version 1."""
        if self.info is None:
            try:
                v = self._transact(Hello(), Version)
                self.info = ControllerInfo(int(v.version), int(v.features))
            except CommandRejected as exc:
                if exc.reason != NackReason.UNKNOWN_COMMAND:
                    raise
                self.info = ControllerInfo(1, 0)
        return self.info

    def read_sensors(self) -> SensorReading:
        """``(t, q, tau)``: the encoders and, when the controller measures them, the roller
        torques [N m] (one READ_SENSORS); from a version-1 controller, or one without the
        ROLLER_TORQUE feature, the encoders (READ_ENCODERS) and ``tau = None``. Identifies
        the controller first if that was not done."""
        info = self.identify()
        if not info.roller_torque:
            r = self.read_encoders()
            return SensorReading(r.t, r.q, None)
        s = self._transact(ReadSensors(), Sensors)
        tau = np.array(s.tau, dtype=float) if s.has_torque else None
        return SensorReading(s.t, np.array(s.q, dtype=float), tau)

    def read_status(self) -> Status:
        """The controller's state flags, latched faults, watchdog and counters."""
        return self._transact(ReadStatus(), Status)

    def stop(self) -> None:
        """Decelerate and hold, rollers braked; further targets are refused until
        :meth:`enable`."""
        self._command(Stop())

    def heartbeat(self) -> None:
        """Re-arm the controller's watchdog without changing the targets."""
        self._command(Heartbeat())

    def close(self) -> None:
        """Close the port (sends nothing: the controller's watchdog holds the motors
        100 ms after the last command)."""
        try:
            self._ser.close()
        except (serial.SerialException, OSError):
            pass

    def __enter__(self) -> MotorControllerDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ transactions
    def _command(self, msg: Message) -> None:
        self._transact(msg, Ack)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _unavailable(self, what: str, e: BaseException) -> ControllerUnavailable:
        return ControllerUnavailable(self.port, what, f"{type(e).__name__}: {e}")

    def _transact(self, msg: Message, expect: type[Message]):
        name = Command(msg.CMD).name
        with self._lock:
            self.stats.transactions += 1
            seq = self._next_seq()
            frame = encode_message(msg, seq)
            cause = "no answer"
            for attempt in range(self.retries + 1):
                if attempt:
                    self.stats.retries += 1
                try:
                    self._ser.write(frame)
                except serial.SerialTimeoutException:
                    cause = f"write timed out after {self.timeout_s:g} s"
                    self.stats.timeouts += 1
                    continue
                except (serial.SerialException, OSError) as e:
                    raise self._unavailable(name, e) from None
                reply = self._await(seq, msg.CMD, expect, time.monotonic() + self.timeout_s, name)
                if reply is None:
                    self.stats.timeouts += 1
                    cause = f"no answer within {self.timeout_s:g} s"
                    continue
                if isinstance(reply, Nack):
                    self.stats.nacks += 1
                    if reply.reason not in RETRYABLE_NACKS:
                        raise CommandRejected(self.port, name, reply.reason)
                    cause = str(reply)
                    continue
                return reply
            raise ControllerUnavailable(self.port, name, cause, attempts=self.retries + 1)

    def _await(self, seq: int, cmd: int, expect: type[Message], deadline: float, name: str):
        """The reply to request ``cmd`` with ``seq`` (``expect`` or a NACK), or None when
        ``deadline`` passes."""
        ser = self._ser
        while True:
            try:
                data = ser.read(1)              # returns on the first byte or after poll_s
                if data:
                    n = ser.in_waiting
                    if n:
                        data += ser.read(n)
            except (serial.SerialException, OSError) as e:
                raise self._unavailable(name, e) from None
            for frame in self._decoder.feed(data):
                if frame.seq != seq:
                    self.stats.stale_replies += 1
                    continue
                try:
                    reply = decode_message(frame)
                except MessageError:
                    self.stats.bad_messages += 1
                    continue
                if isinstance(reply, Nack) and reply.cmd == cmd:
                    return reply
                if isinstance(reply, expect) and (expect is not Ack or reply.cmd == cmd):
                    return reply
                self.stats.stale_replies += 1
            if time.monotonic() >= deadline:
                return None

    # ------------------------------------------------------------------ diagnostics
    @property
    def decoder(self) -> FrameDecoder:
        """The receive decoder (its counters: CRC errors, resyncs, ...)."""
        return self._decoder

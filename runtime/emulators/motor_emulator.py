"""Emulator of the four-axis motor controller: serves the protocol of ``docs/protocol.md``
on the master side of a pseudo-terminal, so that the real
:class:`~runtime.drivers.motor_controller.MotorControllerDriver` (or any other program)
can open :attr:`MotorControllerEmulator.slave_path` as if it were the controller's port.

It drives an object with the :class:`~runtime.sim.motors.ServoMotors` interface
(``command(q, qdot_ff)``, ``hold()``, ``encoders()``, ``step(dt)``): by default it steps
it itself in a background thread at ``step_hz`` (1 kHz, catching up with the wall clock);
with ``external_clock=True`` the owner advances it by calling :meth:`step`. The emulator's
clock (the timestamps of ENCODERS and STATUS) is the motors' simulated time; the watchdog
runs on the wall clock (:func:`time.monotonic`).

Controller rules (``docs/protocol.md``, "States"): ENABLE clears WATCHDOG_TRIPPED and
STOPPED and holds the present position; SET_TARGETS is NACKed NOT_ENABLED, FAULT,
WATCHDOG_TRIPPED or STOPPED (in that order) until then, OUT_OF_RANGE outside the limits;
every accepted request re-arms the watchdog; when it has not been re-armed for
``watchdog_s`` while enabled the motors hold and WATCHDOG_TRIPPED is set.

Versions: by default the emulator speaks protocol version 2 (HELLO is answered VERSION;
READ_SENSORS with SENSORS: the encoders and the roller torques that ``torques()`` returns,
``(tau1, tau2)`` [N m] or None; without ``torques`` the ROLLER_TORQUE feature is off and the
torque fields are absent). ``protocol_version=1`` emulates an old controller: HELLO and
READ_SENSORS are NACKed UNKNOWN_COMMAND like any unknown command.

Fault injection (:class:`FaultInjection`, settable any time through :attr:`faults`):
byte drop / duplicate / bit-flip probabilities on received and/or sent bytes, ``silent``
(read and decode but never execute or answer) and ``nack`` (answer every request with
that NACK without executing it). :meth:`inject_fault` latches controller fault bits.
"""

from __future__ import annotations

import math
import os
import random
import select
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.errors import ParameterError

from ..drivers.motor_protocol import (
    PROTOCOL_VERSION,
    V2_COMMANDS,
    WATCHDOG_S,
    Ack,
    BadFrame,
    Command,
    Disable,
    Enable,
    Encoders,
    Feature,
    Frame,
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
    StateFlag,
    Status,
    Stop,
    Version,
    decode_message,
    encode_message,
)

DEFAULT_Q_MIN = (0.0, 0.0, -50.0, -50.0)
"""Lower joint limits of the emulated controller [rad]: arms 0, rollers about -8 turns."""
DEFAULT_Q_MAX = (math.pi, math.pi, 50.0, 50.0)
"""Upper joint limits [rad]."""
DEFAULT_QDOT_MAX = (1.0, 1.0, 10.0, 10.0)
"""Largest accepted velocity feed-forward [rad/s] (about 3x the planning limits)."""
MAX_CATCHUP_STEPS = 200
"""The internal clock steps at most this many times per wake-up; beyond, it skips time."""


@dataclass(frozen=True)
class FaultInjection:
    """Line and controller faults. Probabilities are per byte: ``drop`` loses it,
    ``flip`` inverts one random bit, ``duplicate`` sends it twice; ``direction`` is
    ``"rx"`` (host to controller), ``"tx"`` (controller to host) or ``"both"``.
    ``silent``: never execute or answer. ``nack``: answer every request with this
    :class:`NackReason` instead of executing it."""

    drop: float = 0.0
    duplicate: float = 0.0
    flip: float = 0.0
    direction: str = "both"
    silent: bool = False
    nack: NackReason | int | None = None

    def __post_init__(self):
        for name in ("drop", "duplicate", "flip"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
                raise ParameterError(name, p, "must be a probability in [0, 1]")
        if self.direction not in ("rx", "tx", "both"):
            raise ParameterError("direction", self.direction, "must be rx, tx or both")
        if self.nack is not None and not 0 <= int(self.nack) <= 0xFF:
            raise ParameterError("nack", self.nack, "must be a NACK reason byte")

    @property
    def corrupts(self) -> bool:
        return bool(self.drop or self.duplicate or self.flip)

    def applies(self, direction: str) -> bool:
        return self.corrupts and self.direction in (direction, "both")


@dataclass
class EmulatorStats:
    """Counters: bytes, valid frames, requests by command name, NACKs by reason name,
    frames ignored while silent, replies lost to a full pty buffer, injected byte faults,
    watchdog trips, clock overruns (time skipped by the internal clock)."""

    rx_bytes: int = 0
    tx_bytes: int = 0
    frames: int = 0
    requests: Counter = field(default_factory=Counter)
    nacks: Counter = field(default_factory=Counter)
    replies: int = 0
    ignored_frames: int = 0
    tx_dropped: int = 0
    injected: Counter = field(default_factory=Counter)
    watchdog_trips: int = 0
    clock_overruns: int = 0


class MotorControllerEmulator:
    """The controller on a pseudo-terminal; see the module docstring.

    ``watchdog_s``: the watchdog period [s]. ``q_min``, ``q_max`` [rad] and ``qdot_max``
    [rad/s]: the limits outside which SET_TARGETS is NACKed OUT_OF_RANGE. ``seed`` seeds
    the fault injection. :meth:`start` opens the pty and starts the threads; :meth:`stop`
    ends them and closes it (the driver's port then hangs up). Also a context manager.
    """

    def __init__(self, motors, *, external_clock: bool = False, step_hz: float = 1000.0,
                 watchdog_s: float = WATCHDOG_S, q_min=DEFAULT_Q_MIN, q_max=DEFAULT_Q_MAX,
                 qdot_max=DEFAULT_QDOT_MAX, faults: FaultInjection | None = None,
                 seed: int | None = None, protocol_version: int = PROTOCOL_VERSION,
                 torques: Callable[[], Sequence[float] | None] | None = None):
        if not (isinstance(step_hz, (int, float)) and step_hz > 0):
            raise ParameterError("step_hz", step_hz, "must be > 0")
        if not (isinstance(watchdog_s, (int, float)) and 0 < watchdog_s < 65.535):
            raise ParameterError("watchdog_s", watchdog_s, "must be in (0, 65.535) s")
        if protocol_version not in (1, 2):
            raise ParameterError("protocol_version", protocol_version, "must be 1 or 2")
        self.motors = motors
        self.protocol_version = int(protocol_version)
        self.torques = torques
        """``torques()``: the roller motors' measured torques ``(tau1, tau2)`` [N m] or None
        (served in SENSORS; None: no ROLLER_TORQUE feature)."""
        self.external_clock = bool(external_clock)
        self.step_dt = 1.0 / float(step_hz)
        self.watchdog_s = float(watchdog_s)
        self.q_min = np.asarray(q_min, float).reshape(4)
        self.q_max = np.asarray(q_max, float).reshape(4)
        self.qdot_max = np.asarray(qdot_max, float).reshape(4)
        self._faults = faults or FaultInjection()
        self._rng = random.Random(seed)
        self.lock = threading.RLock()
        """Held while the motors or the controller state change (also by :meth:`step`)."""
        self.stats = EmulatorStats()
        self.decoder = FrameDecoder(on_bad_frame=self._on_bad_frame)
        self.sim_time = 0.0
        """The emulator's clock [s]: the motors' simulated time."""
        self.last_valid_at: float | None = None
        """:func:`time.monotonic` of the last accepted request."""
        self.tripped_at: float | None = None
        """:func:`time.monotonic` of the last watchdog trip."""
        self._enabled = False
        self.speed_at_disable: float | None = None
        """The largest joint speed when DISABLE arrived [rad/s] (None before one)."""
        self._tripped = False
        self._stopped = False
        self._holding = True
        self._fault_bits = 0
        self._last_nack = 0
        self._master = self._slave = self._wake_r = self._wake_w = None
        self._slave_path: str | None = None
        self._stop_evt = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> MotorControllerEmulator:
        """Open the pseudo-terminal (slave in raw mode before anyone opens it) and start
        serving (and stepping, unless ``external_clock``)."""
        if self._started:
            return self
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)         # no echo, no line discipline, before the driver opens it
        os.set_blocking(self._master, False)
        self._slave_path = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        with self.lock:
            self.motors.hold()
            self._holding = True
        self._started = True
        self._threads = [threading.Thread(target=self._serve, name="motor-emulator-serve",
                                          daemon=True)]
        if not self.external_clock:
            self._threads.append(threading.Thread(target=self._clock, daemon=True,
                                                  name="motor-emulator-clock"))
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        """End the threads and close the pty (idempotent)."""
        if not self._started or self._closed:
            return
        self._closed = True
        self._stop_evt.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        for t in self._threads:
            t.join(timeout=2.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> MotorControllerEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def slave_path(self) -> str:
        """The device path to open (``/dev/pts/N``)."""
        if self._slave_path is None:
            raise RuntimeError("the emulator is not started")
        return self._slave_path

    @property
    def running(self) -> bool:
        return self._started and not self._closed and all(t.is_alive() for t in self._threads)

    # ------------------------------------------------------------------ state
    @property
    def faults(self) -> FaultInjection:
        return self._faults

    @faults.setter
    def faults(self, f: FaultInjection) -> None:
        if not isinstance(f, FaultInjection):
            raise ParameterError("faults", f, "must be a FaultInjection")
        self._faults = f

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def watchdog_tripped(self) -> bool:
        return self._tripped

    @property
    def stopped(self) -> bool:
        return self._stopped

    @property
    def holding(self) -> bool:
        """The motors were last told to hold (not given targets since)."""
        return self._holding

    @property
    def fault_bits(self) -> int:
        return self._fault_bits

    def inject_fault(self, bits: int) -> None:
        """Latch controller fault bits (:class:`~runtime.drivers.motor_protocol.FaultBit`):
        the motors hold; ENABLE and SET_TARGETS are NACKed FAULT until :meth:`clear_faults`."""
        with self.lock:
            self._fault_bits |= int(bits) & 0xFFFF
            self._hold()

    def clear_faults(self) -> None:
        with self.lock:
            self._fault_bits = 0

    def stop_motion(self) -> float:
        """What a STOP request does, from the controller's own side (its stop button): the
        motors decelerate within their limits and hold where they come to rest
        (:meth:`~runtime.sim.motors.ServoMotors.hold`; the rollers braked by the hold, the
        sheet never released), STOPPED is set (SET_TARGETS is NACKed STOPPED until an
        ENABLE). Returns the largest joint speed at that moment [rad/s]."""
        with self.lock:
            speed = float(np.max(np.abs(self.motors.v)))
            self._hold()
            self._stopped = True
            return speed

    def joint_speed(self) -> float:
        """The largest joint speed now [rad/s]."""
        with self.lock:
            return float(np.max(np.abs(self.motors.v)))

    def state_flags(self) -> int:
        s = 0
        if self._enabled:
            s |= StateFlag.ENABLED
        if self._tripped:
            s |= StateFlag.WATCHDOG_TRIPPED
        if self._stopped:
            s |= StateFlag.STOPPED
        if self._holding:
            s |= StateFlag.HOLDING
        if self._fault_bits:
            s |= StateFlag.FAULT
        return int(s)

    def step(self, dt: float) -> None:
        """Advance the motors and the emulator's clock by ``dt`` [s] (the external clock)."""
        with self.lock:
            self.motors.step(dt)
            self.sim_time += dt

    def _hold(self) -> None:
        self.motors.hold()
        self._holding = True

    # ------------------------------------------------------------------ threads
    def _clock(self) -> None:
        dt = self.step_dt
        t0 = time.monotonic()
        n = 0                               # wall-clock ticks accounted for since t0
        while not self._stop_evt.wait(max(0.0, t0 + (n + 1) * dt - time.monotonic())):
            k = int((time.monotonic() - t0) / dt) - n
            if k > MAX_CATCHUP_STEPS:
                self.stats.clock_overruns += 1
                t0 += (k - MAX_CATCHUP_STEPS) * dt     # skip the time we cannot catch up
                k = MAX_CATCHUP_STEPS
            if k > 0:
                with self.lock:
                    for _ in range(k):
                        self.motors.step(dt)
                    self.sim_time += k * dt
                n += k

    def _serve(self) -> None:
        master, wake = self._master, self._wake_r
        while not self._stop_evt.is_set():
            self._check_watchdog()
            timeout = 0.01
            if self._enabled and not self._tripped and self.last_valid_at is not None:
                timeout = min(timeout, max(0.0, self.last_valid_at + self.watchdog_s
                                           - time.monotonic()) + 1e-4)
            try:
                ready, _, _ = select.select([master, wake], [], [], timeout)
            except (OSError, ValueError):
                break
            if self._stop_evt.is_set():
                break
            if master not in ready:
                continue
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError:             # EIO: no slave end open (cannot happen: we hold one)
                time.sleep(0.001)
                continue
            if not data:
                continue
            self._check_watchdog()      # a late wake-up must not let a late frame in
            self._receive(data)

    def _check_watchdog(self) -> None:
        if not self._enabled or self._tripped or self.last_valid_at is None:
            return
        now = time.monotonic()
        if now - self.last_valid_at > self.watchdog_s:
            with self.lock:
                self._hold()
                self._tripped = True
                self.tripped_at = now
                self.stats.watchdog_trips += 1

    # ------------------------------------------------------------------ bytes
    def _corrupt(self, data: bytes, direction: str) -> bytes:
        f = self._faults
        if not f.applies(direction):
            return data
        rng, out = self._rng, bytearray()
        for b in data:
            if f.drop and rng.random() < f.drop:
                self.stats.injected[f"{direction}_drop"] += 1
                continue
            if f.flip and rng.random() < f.flip:
                b ^= 1 << rng.randrange(8)
                self.stats.injected[f"{direction}_flip"] += 1
            out.append(b)
            if f.duplicate and rng.random() < f.duplicate:
                out.append(b)
                self.stats.injected[f"{direction}_duplicate"] += 1
        return bytes(out)

    def _receive(self, data: bytes) -> None:
        self.stats.rx_bytes += len(data)
        for frame in self.decoder.feed(self._corrupt(data, "rx")):
            self.stats.frames += 1
            self._handle(frame)

    def _send(self, msg: Message, seq: int) -> None:
        if isinstance(msg, Nack):
            self._last_nack = int(msg.reason)
            try:
                self.stats.nacks[NackReason(msg.reason).name] += 1
            except ValueError:
                self.stats.nacks[f"0x{int(msg.reason):02X}"] += 1
        else:
            self.stats.replies += 1
        data = self._corrupt(encode_message(msg, seq), "tx")
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError:
            return
        if n < len(data):
            self.stats.tx_dropped += 1
        self.stats.tx_bytes += n

    def _on_bad_frame(self, bad: BadFrame) -> None:
        if not self._faults.silent:
            self._send(Nack(bad.cmd, NackReason.BAD_CRC), bad.seq)

    # ------------------------------------------------------------------ requests
    def _handle(self, frame: Frame) -> None:
        f = self._faults
        try:
            msg = decode_message(frame)
        except MessageError as e:
            if not f.silent:
                self._send(Nack(frame.cmd, e.reason), frame.seq)
            return
        if not msg.is_request or (self.protocol_version < 2 and msg.CMD in V2_COMMANDS):
            if not f.silent:
                self._send(Nack(frame.cmd, NackReason.UNKNOWN_COMMAND), frame.seq)
            return
        self.stats.requests[Command(msg.CMD).name] += 1
        if f.silent:
            self.stats.ignored_frames += 1
            return
        if f.nack is not None:
            self._send(Nack(frame.cmd, int(f.nack)), frame.seq)
            return
        with self.lock:
            reply = self._execute(msg)
            if not isinstance(reply, Nack):
                self.last_valid_at = time.monotonic()
        self._send(reply, frame.seq)

    def _execute(self, msg: Message) -> Message:
        cmd = int(msg.CMD)
        if isinstance(msg, Enable):
            if self._fault_bits:
                return Nack(cmd, NackReason.FAULT)
            self._enabled = True
            self._tripped = self._stopped = False
            self._hold()
            return Ack(cmd)
        if isinstance(msg, Disable):
            self.speed_at_disable = float(np.max(np.abs(self.motors.v)))
            self._enabled = False
            self._hold()
            return Ack(cmd)
        if isinstance(msg, SetTargets):
            if not self._enabled:
                return Nack(cmd, NackReason.NOT_ENABLED)
            if self._fault_bits:
                return Nack(cmd, NackReason.FAULT)
            if self._tripped:
                return Nack(cmd, NackReason.WATCHDOG_TRIPPED)
            if self._stopped:
                return Nack(cmd, NackReason.STOPPED)
            q, qd = np.array(msg.q), np.array(msg.qdot_ff)
            if np.any(q < self.q_min) or np.any(q > self.q_max) or np.any(np.abs(qd) > self.qdot_max):
                return Nack(cmd, NackReason.OUT_OF_RANGE)
            self.motors.command(q, qd)
            self._holding = False
            return Ack(cmd)
        if isinstance(msg, ReadEncoders):
            q = np.asarray(self.motors.encoders(), float)
            return Encoders(self._t_us(), tuple(float(x) for x in q))
        if isinstance(msg, Hello):
            return Version(self.protocol_version,
                           int(Feature.ROLLER_TORQUE) if self.torques is not None else 0)
        if isinstance(msg, ReadSensors):
            q = np.asarray(self.motors.encoders(), float)
            tau = None if self.torques is None else self.torques()
            return Sensors(self._t_us(), tuple(float(x) for x in q),
                           (None, None) if tau is None else (float(tau[0]), float(tau[1])))
        if isinstance(msg, ReadStatus):
            d = self.decoder
            return Status(self.state_flags(), self._fault_bits, self._last_nack,
                          round(self.watchdog_s * 1000), self.stats.watchdog_trips & 0xFFFF,
                          d.frames & 0xFFFFFFFF, d.errors & 0xFFFFFFFF, self._t_us())
        if isinstance(msg, Stop):
            self._hold()
            self._stopped = True
            return Ack(cmd)
        if isinstance(msg, Heartbeat):
            return Ack(cmd)
        return Nack(cmd, NackReason.UNKNOWN_COMMAND)     # a request code without a handler

    def _t_us(self) -> int:
        return max(0, round(self.sim_time * 1e6))

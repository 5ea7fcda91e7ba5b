"""Driver of the 6-axis pulsed-DC magnetic tracker on the upper chest (thesis 3.1.2 A): an
Ascension Flock of Birds, one bird in stand-alone mode on RS-232 (8N1, RTS de-asserted),
POSITION/ANGLES output. The protocol is described in ``docs/tracker-protocol.md``; the
record codec is :mod:`runtime.drivers.bird_codec`, the sensor-to-bed transform
:mod:`runtime.drivers.bird_calibration`.

Samples are :class:`~runtime.interface.TrackerSample` in the bed frame (metres, radians),
stamped with :func:`time.monotonic` seconds at the arrival of the record, less an
optional fixed latency. Streamed records pass a plausibility gate (:data:`MAX_JUMP_M`,
:data:`MAX_JUMP_RAD` within :data:`JUMP_WINDOW_S`): the record has no checksum.
Every failure of the tracker or its port raises a :class:`TrackerError`.
"""

from __future__ import annotations

import math
import select
import time
from collections.abc import Mapping

import serial

try:
    from termios import error as _TermiosError
except ImportError:  # not POSIX
    class _TermiosError(Exception):
        pass

from planner.errors import CradleError, ParameterError

from ..interface import TrackerSample
from .bird_calibration import Calibration
from .bird_codec import (
    CMD_POINT,
    CMD_POSITION_ANGLES,
    CMD_STREAM,
    BirdRecord,
    RecordDecoder,
    check_full_scale,
)
from .port_lock import IN_USE_HINT, port_in_use

_IO_ERRORS = (serial.SerialException, OSError, ValueError, _TermiosError)
"""What a failing port raises (pyserial, the OS, a closed descriptor, termios)."""

MAX_JUMP_M = 0.02
"""Largest plausible change of the sensor position between two records [m] (the body moves
at most a few cm/s; a corrupted record jumps by inches)."""
MAX_JUMP_RAD = math.radians(5.0)
"""Largest plausible change of the inclination between two records [rad]."""
JUMP_WINDOW_S = 0.1
"""Records further apart than this are not compared [s]."""


class TrackerError(CradleError):
    """The magnetic tracker failed; the subclasses say how."""

    exit_code = 5


class TrackerLost(TrackerError):
    """The tracker's port hung up or failed on I/O: no more measurements will come."""

    def __init__(self, port: str, cause: str):
        self.port = port
        self.cause = cause
        super().__init__(f"tracker lost on {port}: {cause}",
                         hint="stop the bed; check the tracker's cable and power")


class TrackerTimeout(TrackerError):
    """No complete record arrived within ``timeout`` [s]."""

    def __init__(self, port: str, timeout: float, what: str):
        self.port = port
        self.timeout = float(timeout)
        super().__init__(f"tracker on {port}: no complete record within {timeout:.3g} s "
                         f"after {what}",
                         hint="check the tracker's baud rate, output mode and power")


class FlockOfBirdsDriver:
    """One Flock of Birds in stand-alone mode over RS-232 (pyserial), POSITION/ANGLES.

    ``port`` is a device path (opened here, 8N1 at ``baudrate``, RTS de-asserted) or an
    open :class:`serial.Serial` (used as it is and left open by :meth:`close`).
    ``full_scale_in`` must match the bird's position scaling (36 or 72 in); ``calibration``
    maps the sensor frame to the bed frame; ``timeout`` [s] bounds :meth:`point`;
    ``guard_s`` [s] is how long the line must stay quiet after a record's 12th byte before
    a record without successor is accepted (it would be dropped if a doubled byte followed);
    ``latency_s`` [s] is subtracted from arrival times to estimate the measurement time.

    Every I/O failure of the port (a hang-up included) raises :class:`TrackerLost`.
    """

    def __init__(self, port: str | serial.Serial, full_scale_in: float = 36,
                 calibration: Calibration | Mapping | None = None, timeout: float = 0.5,
                 baudrate: int = 115200, guard_s: float = 0.005, latency_s: float = 0.0):
        self.full_scale_in = check_full_scale(full_scale_in)
        if isinstance(calibration, Calibration):
            self.calibration = calibration
        else:
            self.calibration = Calibration.from_dict(calibration)
        for name, v in (("timeout", timeout), ("guard_s", guard_s), ("latency_s", latency_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(name, v, "must be a finite number >= 0 [s]")
        if timeout <= 0:
            raise ParameterError("timeout", timeout, "must be > 0 [s]")
        self.timeout = float(timeout)
        self.guard_s = float(guard_s)
        self.latency_s = float(latency_s)
        self.decoder = RecordDecoder(self.full_scale_in)
        self._latest: TrackerSample | None = None
        self._candidate: TrackerSample | None = None
        self.implausible = 0
        """Records dropped by the plausibility gate (see ``_take_gated``)."""
        self.max_jump_m = MAX_JUMP_M
        self.max_jump_rad = MAX_JUMP_RAD
        self._streaming = False
        if isinstance(port, (str, bytes)):
            self.port_name = port if isinstance(port, str) else port.decode()
            ser = serial.Serial()
            ser.port = self.port_name
            ser.baudrate = baudrate
            ser.bytesize = serial.EIGHTBITS
            ser.parity = serial.PARITY_NONE
            ser.stopbits = serial.STOPBITS_ONE
            ser.xonxoff = ser.rtscts = ser.dsrdtr = False
            ser.timeout = 0
            ser.rts = False  # stored only; pyserial applies it while opening (RTS = reset)
            ser.exclusive = True   # one program at a time (drivers/port_lock.py)
            try:
                ser.open()
            except _IO_ERRORS as e:
                if port_in_use(e):
                    raise TrackerError(f"cannot open the tracker port {self.port_name}: it is "
                                       "in use", hint=IN_USE_HINT) from None
                raise TrackerError(f"cannot open the tracker port {self.port_name}: {e}",
                                   hint="check the port name and the cable") from None
            self._ser = ser
            self._owns = True
        else:
            self._ser = port
            self.port_name = str(getattr(port, "port", None) or getattr(port, "name", port))
            self._owns = False
        try:
            self._fd = self._ser.fileno()
        except (AttributeError, OSError, serial.SerialException, NotImplementedError):
            self._fd = None
        self._closed = False

    # -- low-level I/O (every failure becomes TrackerLost)

    def _lost(self, e: BaseException) -> TrackerLost:
        return TrackerLost(self.port_name, str(e) or type(e).__name__)

    def _check_open(self) -> None:
        if self._closed:
            raise TrackerLost(self.port_name, "the driver was closed")

    def _write(self, cmd: bytes) -> None:
        self._check_open()
        try:
            self._ser.write(cmd)
        except _IO_ERRORS as e:
            raise self._lost(e) from None

    def _read_available(self, wait: float = 0.0) -> bytes:
        """What is waiting, after waiting up to ``wait`` [s] for the first byte."""
        self._check_open()
        try:
            if wait > 0:
                if self._fd is not None:
                    select.select([self._fd], [], [], wait)
                else:
                    end = time.monotonic() + wait
                    while not self._ser.in_waiting and time.monotonic() < end:
                        time.sleep(0.0005)
            n = self._ser.in_waiting
            return self._ser.read(n) if n else b""
        except _IO_ERRORS as e:
            raise self._lost(e) from None

    def _sample(self, rec: BirdRecord) -> TrackerSample:
        x, y, phi = self.calibration.to_bed(rec)
        t = (rec.t if rec.t is not None else time.monotonic()) - self.latency_s
        return TrackerSample(t, x, y, phi)

    def _jump(self, a: TrackerSample, b: TrackerSample) -> bool:
        return (math.hypot(b.x - a.x, b.y - a.y) > self.max_jump_m
                or abs(math.remainder(b.phi - a.phi, 2 * math.pi)) > self.max_jump_rad)

    def _take(self, recs: list[BirdRecord]) -> None:
        if recs:
            self._latest, self._candidate = self._sample(recs[-1]), None

    def _take_gated(self, recs: list[BirdRecord]) -> None:
        """Accept streamed records through the plausibility gate: the record has no checksum, and a
        byte lost together with a byte duplicated in the same record keeps its length, so a
        corrupted record can pass the framing. A record that jumps more than
        :data:`MAX_JUMP_M` or :data:`MAX_JUMP_RAD` from the last accepted one (within
        :data:`JUMP_WINDOW_S`) is dropped and counted in ``implausible``, unless the next
        record agrees with it (the patient really moved: re-baseline)."""
        for rec in recs:
            sample = self._sample(rec)
            last = self._latest
            if last is not None and sample.t - last.t < JUMP_WINDOW_S and self._jump(last, sample):
                cand = self._candidate
                if cand is not None and not self._jump(cand, sample):
                    self._latest, self._candidate = sample, None
                else:
                    self._candidate = sample
                    self.implausible += 1
                continue
            self._latest, self._candidate = sample, None

    def _discard_input(self) -> None:
        self._check_open()
        try:
            self._ser.reset_input_buffer()
        except _IO_ERRORS as e:
            raise self._lost(e) from None
        self.decoder.reset()

    def _collect(self, timeout: float) -> TrackerSample | None:
        """Read until a record has arrived and the line has been quiet for ``guard_s``
        (or ``timeout`` [s] has passed); return the newest record's sample, or None."""
        deadline = time.monotonic() + timeout
        newest: BirdRecord | None = None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            waiting_quiet = newest is not None or self.decoder.has_pending
            wait = min(remaining, self.guard_s) if waiting_quiet else remaining
            chunk = self._read_available(wait)
            if chunk:
                recs = self.decoder.feed(chunk, time.monotonic())
                if recs:
                    newest = recs[-1]
                continue
            if waiting_quiet:  # quiet for guard_s after a complete record
                recs = self.decoder.flush()
                if recs:
                    newest = recs[-1]
                break
        if newest is None:
            return None
        self._take([newest])
        return self._latest

    # -- commands

    def select_position_angles(self) -> None:
        """Send POSITION/ANGLES (``'Y'``); as any command, it ends STREAM."""
        self._write(CMD_POSITION_ANGLES)
        self._streaming = False

    def point(self) -> TrackerSample:
        """Request one record (POINT, ``'B'``) and return it in the bed frame; tries twice
        within ``timeout`` each, then raises :class:`TrackerTimeout`. While streaming, a
        record already on its way may be the one returned (stamped when it arrived)."""
        for _ in range(2):
            self._discard_input()
            self._write(CMD_POINT)
            self._streaming = False
            s = self._collect(self.timeout)
            if s is not None:
                return s
        raise TrackerTimeout(self.port_name, self.timeout, "POINT")

    def start_stream(self) -> None:
        """Start STREAM (``'@'``): the bird sends records at its measurement rate; read them
        with :meth:`read_latest`."""
        self._discard_input()
        self._write(CMD_STREAM)
        self._streaming = True

    def stop_stream(self) -> TrackerSample | None:
        """End STREAM with POINT (``'B'``) and read the bird's last reply; returns the
        newest sample, or None if nothing arrived within ``timeout``."""
        self._write(CMD_POINT)
        self._streaming = False
        s = self._collect(self.timeout)
        self.decoder.reset()
        return s

    @property
    def streaming(self) -> bool:
        """True between :meth:`start_stream` and the next command."""
        return self._streaming

    def read_latest(self) -> TrackerSample | None:
        """Non-blocking: read what is waiting and return the newest complete record (in the
        bed frame, stamped with :func:`time.monotonic` at its arrival less ``latency_s``).
        Returns the previous record if nothing new is complete (compare ``t``), None if no
        record has arrived yet. A record without successor is returned once the line has
        been quiet for ``guard_s`` after it. Raises :class:`TrackerLost` if the port has
        hung up."""
        chunk = self._read_available()
        now = time.monotonic()
        if chunk:
            self._take_gated(self.decoder.feed(chunk, now))
        else:
            pt = self.decoder.pending_t
            if pt is not None and now - pt >= self.guard_s:
                self._take_gated(self.decoder.flush())
        return self._latest

    @property
    def latest(self) -> TrackerSample | None:
        """The newest sample read so far, without reading."""
        return self._latest

    def close(self) -> None:
        """Close the port if the driver opened it (idempotent; never raises)."""
        if self._closed:
            return
        self._closed = True
        if self._owns:
            try:
                self._ser.close()
            except _IO_ERRORS:
                pass

    def __enter__(self) -> FlockOfBirdsDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""An emulated Flock of Birds on a pseudo-terminal: the driver
(:class:`~runtime.drivers.flock_of_birds.FlockOfBirdsDriver`) opens
:attr:`TrackerEmulator.slave_path` as if it were the serial port of the real tracker.

The emulator answers the POSITION/ANGLES protocol (``'Y'``, ``'B'`` POINT, ``'@'`` STREAM;
``docs/tracker-protocol.md``, :mod:`runtime.drivers.bird_codec`) from a callable that gives
the true sensor pose ``(x, y, phi)`` in the bed frame [m, m, rad]; it converts the pose to
the sensor frame with the inverse of the driver's
:class:`~runtime.drivers.bird_calibration.Calibration` and encodes it in inches and
degrees. It can corrupt the line (bytes dropped, doubled, phasing bit flipped, data bit
flipped) and hang up.
"""

from __future__ import annotations

import errno
import math
import os
import random
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable

from planner.errors import ParameterError

from ..drivers.bird_calibration import Calibration
from ..drivers.bird_codec import (
    CMD_POINT,
    CMD_POSITION_ANGLES,
    CMD_STREAM,
    FULL_SCALES_IN,
    PHASING_BIT,
    encode_position_angles,
)

Pose = Callable[[], "tuple[float, float, float]"]
"""The true sensor pose ``(x [m], y [m], phi [rad])`` in the bed frame, now."""


def _prob(name: str, p: float) -> float:
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise ParameterError(name, p, "must be a probability in [0, 1]")
    return p


class TrackerEmulator:
    """Serves the Flock of Birds protocol on the master side of a pseudo-terminal.

    ``pose`` is called (from the emulator's thread: it must be thread-safe) for every
    record; ``calibration`` is the one the driver will use, ``full_scale_in`` its position
    scaling (36 or 72 in), ``rate_hz`` the STREAM rate, ``out_of_plane_in`` [in] the sensor
    coordinate normal to the bed plane. Positions beyond the full scale are clipped
    (counted in :attr:`saturated`).

    Faults, applied independently to every byte sent (probabilities, changeable at any time
    with :meth:`set_faults`): ``p_drop`` (byte lost), ``p_dup`` (byte sent twice),
    ``p_flip`` (the phasing bit 0x80 inverted: a framing error the driver detects),
    ``p_corrupt`` (one data bit inverted: undetectable, the protocol has no checksum);
    and ``drop_every`` (every n-th byte sent is lost, whatever the probabilities: a
    deterministically lossy line; 0: off).
    Setting :attr:`mute` makes the bird ignore commands and send nothing (powered off, cable
    in). :meth:`hang_up` closes the master side: the driver's next read raises
    ``TrackerLost``.

    Commands: ``'Y'`` selects POSITION/ANGLES (the only mode, also the default) and ends
    STREAM; ``'B'`` ends STREAM and sends one record; ``'@'`` starts STREAM; any other byte
    ends STREAM and is counted in :attr:`unknown_commands`.
    """

    def __init__(self, pose: Pose, calibration: Calibration | None = None,
                 full_scale_in: float = 36, rate_hz: float = 50.0,
                 out_of_plane_in: float = 0.0, p_drop: float = 0.0, p_dup: float = 0.0,
                 p_flip: float = 0.0, p_corrupt: float = 0.0, seed: int | None = None,
                 log_size: int = 100_000):
        if float(full_scale_in) not in FULL_SCALES_IN:
            raise ParameterError("full_scale_in", full_scale_in, "must be 36 or 72 inches")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 10_000):
            raise ParameterError("rate_hz", rate_hz, "must be in (0, 10000] Hz")
        self.pose = pose
        self.calibration = calibration or Calibration()
        self.full_scale_in = float(full_scale_in)
        self.rate_hz = float(rate_hz)
        self.out_of_plane_in = float(out_of_plane_in)
        self.drop_every = 0
        self._bytes_counted = 0
        self.set_faults(p_drop=p_drop, p_dup=p_dup, p_flip=p_flip, p_corrupt=p_corrupt)
        self._rng = random.Random(seed)
        self._log_lock = threading.Lock()
        self._sent: deque[bytes] = deque(maxlen=log_size)
        self.records_sent = 0
        self.bytes_dropped = 0
        self.bytes_duplicated = 0
        self.bytes_flipped = 0
        self.bytes_corrupted = 0
        self.overruns = 0
        """Records (or their tails) lost because nobody read the slave side."""
        self.saturated = 0
        self.unknown_commands = 0
        self.commands: deque[int] = deque(maxlen=10_000)
        """The command bytes received, in order (the last 10000)."""
        self.streaming = False
        self.mute = False
        """True: commands are ignored and nothing is sent."""
        self._master: int | None = None
        self._slave: int | None = None
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        self._hangup = False
        self._hung_up = threading.Event()
        self._slave_path: str | None = None

    def set_faults(self, p_drop: float | None = None, p_dup: float | None = None,
                   p_flip: float | None = None, p_corrupt: float | None = None,
                   drop_every: int | None = None) -> None:
        """Change fault probabilities and ``drop_every`` (None: unchanged)."""
        if drop_every is not None:
            if isinstance(drop_every, bool) or not isinstance(drop_every, int) or drop_every < 0:
                raise ParameterError("drop_every", drop_every, "must be a whole number >= 0")
            self.drop_every = drop_every
        if p_drop is not None:
            self.p_drop = _prob("p_drop", p_drop)
        if p_dup is not None:
            self.p_dup = _prob("p_dup", p_dup)
        if p_flip is not None:
            self.p_flip = _prob("p_flip", p_flip)
        if p_corrupt is not None:
            self.p_corrupt = _prob("p_corrupt", p_corrupt)

    # -- life cycle

    @property
    def slave_path(self) -> str:
        """Device path of the slave side, for the driver to open (after :meth:`start`)."""
        if self._slave_path is None:
            raise RuntimeError("TrackerEmulator.start() first")
        return self._slave_path

    def start(self) -> TrackerEmulator:
        """Open the pseudo-terminal (slave in raw mode) and start serving."""
        if self._thread is not None:
            raise RuntimeError("the emulator is already started")
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self._slave_path = os.ttyname(self._slave)
        os.set_blocking(self._master, False)
        self._wake_r, self._wake_w = os.pipe()
        self._stop = self._hangup = False
        self._hung_up.clear()
        self._thread = threading.Thread(target=self._run, name="tracker-emulator", daemon=True)
        self._thread.start()
        return self

    def _wake(self) -> None:
        if self._wake_w is not None:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass

    def hang_up(self, timeout: float = 2.0) -> None:
        """Close the master side (as if the cable were pulled); returns once it is closed."""
        if self._thread is not None and self._thread.is_alive():
            self._hangup = True
            self._wake()
            self._hung_up.wait(timeout)
        if self._master is not None:  # thread not running: close here
            self._close_master()

    def _close_master(self) -> None:
        if self._master is not None:
            try:
                os.close(self._master)
            except OSError:
                pass
            self._master = None
        self.streaming = False
        self._hung_up.set()

    def stop(self) -> None:
        """Stop serving; join the thread and close every descriptor (idempotent)."""
        self._stop = True
        self._wake()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self._close_master()
        for name in ("_slave", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, None)

    def __enter__(self) -> TrackerEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- serving

    def record(self) -> bytes:
        """The clean record of the current pose."""
        x, y, phi = self.pose()
        xi, yi, zi, az, el, ro = self.calibration.to_sensor(x, y, phi, self.out_of_plane_in)
        lim = self.full_scale_in * (1.0 - 1.0 / 8192)
        pos = []
        for v in (xi, yi, zi):
            if not math.isfinite(v):
                v = 0.0
            if abs(v) > lim:
                self.saturated += 1
                v = math.copysign(lim, v)
            pos.append(v)
        return encode_position_angles(*pos, az, el, ro, full_scale_in=self.full_scale_in)

    def sent_records(self) -> list[bytes]:
        """The clean records sent (before any fault), oldest first (the last ``log_size``)."""
        with self._log_lock:
            return list(self._sent)

    def _faulty(self, rec: bytes) -> bytes:
        out = bytearray()
        rnd = self._rng.random
        for b in rec:
            self._bytes_counted += 1
            if self.drop_every and self._bytes_counted % self.drop_every == 0:
                self.bytes_dropped += 1
                continue
            if self.p_drop and rnd() < self.p_drop:
                self.bytes_dropped += 1
                continue
            if self.p_flip and rnd() < self.p_flip:
                b ^= PHASING_BIT
                self.bytes_flipped += 1
            if self.p_corrupt and rnd() < self.p_corrupt:
                b ^= 1 << self._rng.randrange(7)
                self.bytes_corrupted += 1
            out.append(b)
            if self.p_dup and rnd() < self.p_dup:
                out.append(b)
                self.bytes_duplicated += 1
        return bytes(out)

    def _send(self) -> None:
        rec = self.record()
        with self._log_lock:
            self._sent.append(rec)
            self.records_sent += 1
        data = self._faulty(rec)
        if not data or self._master is None:
            return
        try:
            n = os.write(self._master, data)
            if n < len(data):
                self.overruns += 1
        except BlockingIOError:
            self.overruns += 1
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EIO):
                raise

    def _command(self, b: int) -> None:
        self.commands.append(b)
        if b == CMD_STREAM[0]:
            if not self.streaming:
                self.streaming = True
                self._next_t = time.monotonic()
        elif b == CMD_POINT[0]:
            self.streaming = False
            self._send()
        elif b == CMD_POSITION_ANGLES[0]:
            self.streaming = False
        else:
            self.streaming = False
            self.unknown_commands += 1

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        self._next_t = time.monotonic()
        try:
            while True:
                timeout = None
                if self.streaming:
                    timeout = max(0.0, self._next_t - time.monotonic())
                r, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
                if self._wake_r in r:
                    os.read(self._wake_r, 64)
                if self._stop:
                    return
                if self._hangup:
                    self._close_master()
                    return
                if self._master in r:
                    try:
                        data = os.read(self._master, 256)
                    except BlockingIOError:
                        data = b""
                    except OSError as e:
                        if e.errno != errno.EIO:
                            raise
                        data = b""  # no slave open at the moment
                        time.sleep(0.001)
                    if not self.mute:
                        for b in data:
                            self._command(b)
                if self.streaming and not self.mute:
                    now = time.monotonic()
                    if now >= self._next_t:
                        self._send()
                        self._next_t += period
                        if self._next_t < now:  # fell behind: no burst
                            self._next_t = now + period
        finally:
            if self._hangup:
                self._close_master()

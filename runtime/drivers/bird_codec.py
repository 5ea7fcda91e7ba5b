"""The Flock of Birds wire format (``docs/tracker-protocol.md``): the command bytes and the
12-byte POSITION/ANGLES record, its encoding and an incremental decoder that finds the
record boundaries by the phasing bit.

The record is six 16-bit words (X, Y, Z, azimuth, elevation, roll), each sent LS byte
first as two 7-bit bytes; bit 7 (:data:`PHASING_BIT`) is set on byte 0 only. A word is
rebuilt as ``v = (((MS & 0x7F) << 7) | (LS & 0x7F)) << 2``, read as signed 16-bit (14
significant bits). Positions [in] are ``v * full_scale_in / 32768`` (``full_scale_in``
36 or 72 in; resolution ``full_scale_in / 8192``), angles [deg] ``v * 180 / 32768``
(resolution 180 / 8192 deg). There is no checksum: the framing catches lost and doubled
bytes and flipped phasing bits, not a flipped data bit. Everything here is in the sensor
frame, in inches and degrees; times are seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from planner.errors import ParameterError

CMD_POSITION_ANGLES = b"Y"
"""0x59: select POSITION/ANGLES output."""
CMD_POINT = b"B"
"""0x42: one record on request (also ends STREAM)."""
CMD_STREAM = b"@"
"""0x40: continuous records until POINT or another command."""

RECORD_SIZE = 12
"""Bytes in a POSITION/ANGLES record."""
PHASING_BIT = 0x80
"""Bit 7: set on the first byte of a record, clear on all the others."""
FULL_SCALES_IN = (36.0, 72.0)
"""Position full scales [in]: standard and extended range."""
ANGLE_SCALE_DEG = 180.0
"""Angle full scale [deg]."""
COUNTS = 8192
"""Significant steps of a half range (14-bit words: -8192 ... 8191)."""


def check_full_scale(full_scale_in: float) -> float:
    """``full_scale_in`` [in] as a float if it is one of :data:`FULL_SCALES_IN` (36 in,
    standard range; 72 in, extended range), else :class:`~planner.errors.ParameterError`."""
    fs = float(full_scale_in)
    if fs not in FULL_SCALES_IN:
        raise ParameterError("full_scale_in", full_scale_in, "must be 36 (standard range) "
                             "or 72 (extended range) inches")
    return fs


def _counts(name: str, value: float, scale: float, wrap: bool) -> int:
    """``value`` as a signed 14-bit count of ``scale / 8192``."""
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(name, value, "must be finite")
    if wrap:
        value = (value + scale) % (2.0 * scale) - scale
    n = round(value / scale * COUNTS)
    if wrap and n == COUNTS:
        n = -COUNTS  # +180 deg is -180 deg
    if not -COUNTS <= n < COUNTS:
        raise ParameterError(name, value, f"outside the range +-{scale:g} of the record")
    return n


def encode_position_angles(x_in: float, y_in: float, z_in: float, az_deg: float,
                           el_deg: float, roll_deg: float, full_scale_in: float = 36) -> bytes:
    """The 12-byte POSITION/ANGLES record of a pose in the sensor frame.

    Positions [in] must lie in ``[-full_scale_in, full_scale_in)`` (else
    :class:`~planner.errors.ParameterError`); angles [deg] are wrapped into [-180, 180).
    Values are rounded to the record's resolution (``full_scale_in / 8192`` in,
    ``180 / 8192`` deg). The phasing bit is set on byte 0 only.
    """
    fs = check_full_scale(full_scale_in)
    counts = [_counts("x_in", x_in, fs, False), _counts("y_in", y_in, fs, False),
              _counts("z_in", z_in, fs, False), _counts("az_deg", az_deg, ANGLE_SCALE_DEG, True),
              _counts("el_deg", el_deg, ANGLE_SCALE_DEG, True),
              _counts("roll_deg", roll_deg, ANGLE_SCALE_DEG, True)]
    out = bytearray()
    for n in counts:
        w = n & 0x3FFF  # the 14 significant bits of the 16-bit word (v >> 2)
        out.append(w & 0x7F)
        out.append((w >> 7) & 0x7F)
    out[0] |= PHASING_BIT
    return bytes(out)


def _word(ls: int, ms: int) -> int:
    """The signed 16-bit value of the word with bytes ``ls``, ``ms`` (see the module)."""
    v = (((ms & 0x7F) << 7) | (ls & 0x7F)) << 2
    return v - 0x10000 if v & 0x8000 else v


@dataclass(frozen=True)
class BirdRecord:
    """One decoded POSITION/ANGLES record in the sensor frame: position [in], angles [deg].

    ``raw`` is the 12 bytes it came from; ``t`` the arrival time [s] when known (not part of
    the comparison: two records are equal when their bytes are).
    """

    x_in: float
    y_in: float
    z_in: float
    azimuth_deg: float
    elevation_deg: float
    roll_deg: float
    raw: bytes
    t: float | None = field(default=None, compare=False)


def decode_record(raw: bytes, full_scale_in: float = 36, t: float | None = None) -> BirdRecord:
    """Decode one 12-byte record (the framing is not checked here: see
    :class:`RecordDecoder`)."""
    fs = check_full_scale(full_scale_in)
    raw = bytes(raw)
    if len(raw) != RECORD_SIZE:
        raise ParameterError("raw", raw, f"a record has {RECORD_SIZE} bytes")
    v = [_word(raw[2 * i], raw[2 * i + 1]) for i in range(6)]
    p = fs / 32768.0
    a = ANGLE_SCALE_DEG / 32768.0
    return BirdRecord(v[0] * p, v[1] * p, v[2] * p, v[3] * a, v[4] * a, v[5] * a, raw, t)


class RecordDecoder:
    """Incremental framing and decoding of a POSITION/ANGLES byte stream.

    :meth:`feed` takes bytes as they arrive, in any split, and returns the records it can
    vouch for. A record is accepted only when it has exactly 12 bytes between two phasing
    bytes: it is *confirmed* by the phasing byte that starts the next record, or by
    :meth:`flush` once the line has gone quiet after its 12th byte (the caller knows the
    timing; a POINT reply has no successor). Thus:

    * a phasing byte inside a record (a lost byte, or a data byte whose phasing bit flipped)
      drops the partial record;
    * a byte without the phasing bit where a record should start (the phasing byte lost or
      flipped, noise, start-up in mid-stream) is skipped until the next phasing byte;
    * a 13th byte before the next phasing byte (a doubled byte) drops the record.

    Each such loss of phase counts once in :attr:`resyncs`; :attr:`discarded_bytes` counts
    the bytes thrown away. Caught, so that no record built from bytes of two records or
    from a shifted record is returned: any number of doubled bytes, and any isolated fault
    (a byte lost, doubled, or with its phasing bit flipped). Not caught (the protocol has
    no checksum): two or more faults within about one record that cancel out in the count
    of bytes between two phasing bytes (a lost *and* a doubled byte in the same record;
    the phasing bit set on a record's last byte *and* the next record's first byte lost),
    and a flipped data bit. :meth:`feed` never raises on bytes.
    """

    def __init__(self, full_scale_in: float = 36):
        self.full_scale_in = check_full_scale(full_scale_in)
        self.resyncs = 0
        self.discarded_bytes = 0
        self.records = 0
        self.reset()

    def reset(self) -> None:
        """Forget any partial or unconfirmed record (the counters stay)."""
        self._buf = bytearray()
        self._collecting = False
        self._pending: bytes | None = None
        self._pending_t: float | None = None
        self._hunt_counted = False

    @property
    def pending_t(self) -> float | None:
        """Arrival time of a complete record that waits for confirmation, else None."""
        return self._pending_t if self._pending is not None else None

    @property
    def has_pending(self) -> bool:
        """True if a complete 12-byte record waits for confirmation."""
        return self._pending is not None

    def _emit(self, out: list[BirdRecord]) -> None:
        out.append(decode_record(self._pending, self.full_scale_in, self._pending_t))
        self.records += 1
        self._pending = None
        self._pending_t = None

    def feed(self, data: Iterable[int], t: float | None = None) -> list[BirdRecord]:
        """Take bytes that arrived at time ``t`` [s]; return the records they confirm, in
        order (each stamped with the time its 12th byte arrived)."""
        if isinstance(data, int):
            raise TypeError("feed() takes bytes, not an int")
        out: list[BirdRecord] = []
        for b in bytes(data):
            if b & PHASING_BIT:
                if self._pending is not None:
                    self._emit(out)
                elif self._collecting:
                    self.resyncs += 1  # phasing byte inside a record
                    self.discarded_bytes += len(self._buf)
                self._buf = bytearray((b,))
                self._collecting = True
                self._hunt_counted = False
            elif self._pending is not None:
                self.resyncs += 1  # a 13th byte: the record was too long
                self.discarded_bytes += RECORD_SIZE + 1
                self._pending = None
                self._pending_t = None
                self._hunt_counted = True
            elif self._collecting:
                self._buf.append(b)
                if len(self._buf) == RECORD_SIZE:
                    self._pending = bytes(self._buf)
                    self._pending_t = t
                    self._buf = bytearray()
                    self._collecting = False
            else:
                self.discarded_bytes += 1  # no record open: skip to the next phasing byte
                if not self._hunt_counted:
                    self.resyncs += 1
                    self._hunt_counted = True
        return out

    def flush(self) -> list[BirdRecord]:
        """Accept the complete record that waits for confirmation, if any: call when the line
        has been quiet after its 12th byte (no doubled byte can follow any more)."""
        out: list[BirdRecord] = []
        if self._pending is not None:
            self._emit(out)
        return out

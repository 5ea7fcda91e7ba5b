"""The serial protocol of the bed's four-axis motor controller (``docs/protocol.md``):
framing, CRC, the message types, and an incremental decoder that re-synchronises.

Frame on the wire::

    SOF | stuffed( LEN | SEQ | CMD | PAYLOAD[LEN] | CRC16_lo | CRC16_hi )

* ``SOF`` = 0xA5 starts every frame and never occurs anywhere else: inside the frame the
  bytes 0xA5 and 0x5A (``ESC``) are sent as ``ESC, byte ^ 0x20`` (0x5A 0x85 and 0x5A 0x7A).
* ``LEN`` is the payload length (0..64), ``SEQ`` the sequence number (a reply carries the
  request's), ``CMD`` the message type (:class:`Command`).
* ``CRC16`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR)
  of the unstuffed ``LEN .. PAYLOAD``, sent little-endian; every multi-byte field is
  little-endian.
* Angles are int32 micro-radians, rates int32 micro-radians per second, the controller's
  clock uint64 microseconds, torques int32 milli-newton-metres.
* Versions: :data:`PROTOCOL_VERSION` 2 adds HELLO/VERSION (the host learns the
  controller's version and features at connection; a version-1 controller answers HELLO
  with NACK UNKNOWN_COMMAND) and READ_SENSORS/SENSORS (the encoders and the two roller
  torques in one reply). Version-1 messages are unchanged.

:class:`FrameDecoder` turns any byte stream into frames: it hunts for ``SOF``, bounds
``LEN``, checks the escapes and the CRC, drops what fails and goes on; a ``SOF`` always
starts a new frame, so a corrupted frame never costs the next one. ``feed`` never raises,
whatever the bytes.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar

from planner.errors import CradleError

LINE_RATE_BAUD = 1_000_000
"""The controller's line rate [baud], docs/protocol.md (a SET_TARGETS frame takes 0.4 ms)."""

SOF = 0xA5
"""Start of frame: the only place this byte value appears on the wire."""
ESC = 0x5A
"""Escape: the next byte is XORed with :data:`ESC_XOR` (only SOF and ESC are escaped)."""
ESC_XOR = 0x20
MAX_PAYLOAD = 64
"""Largest payload [bytes]; a larger ``LEN`` is a corrupt header."""
HEADER_SIZE = 3
"""LEN, SEQ, CMD."""
CRC_SIZE = 2
MAX_WIRE_SIZE = 1 + 2 * (HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE)
"""Longest possible frame on the wire (every byte escaped) [bytes]."""
URAD = 1e-6
"""One micro-radian [rad]: the unit of angles (and, per second, of rates) on the wire."""
PER_RAD = 1_000_000
"""Micro-units per unit: ``counts = round(x * PER_RAD)``, ``x = counts / PER_RAD``."""
INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1
WATCHDOG_S = 0.1
"""The controller stops and holds its motors when no valid request arrived for this long."""
PROTOCOL_VERSION = 2
"""The protocol version this module speaks (1: without HELLO and READ_SENSORS)."""
MNM = 1e-3
"""One milli-newton-metre [N m]: the unit of torques on the wire."""
PER_NM = 1000
"""Torque counts per N m."""
TORQUE_ABSENT = -(2 ** 31)
"""A torque field with this value (INT32_MIN) carries no measurement."""


# ---------------------------------------------------------------------------- errors
class ProtocolError(CradleError):
    """Something in the motor-controller protocol could not be encoded or decoded."""

    exit_code = 1


class EncodeError(ProtocolError, ValueError):
    """A value does not fit its field (``what``): a message cannot be built."""

    def __init__(self, what: str):
        self.what = what
        super().__init__(f"cannot encode motor-controller frame: {what}")


class FrameError(ProtocolError):
    """The bytes are not exactly one valid frame; ``reason`` is one of ``"crc"``,
    ``"length"``, ``"escape"``, ``"truncated"``, ``"garbage"`` (bytes outside a frame),
    ``"count"`` (no or several frames)."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"invalid motor-controller frame ({reason})"
                         + (f": {detail}" if detail else ""))


class MessageError(ProtocolError):
    """A frame with a valid CRC whose command is unknown or whose payload has the wrong
    length; ``reason`` is the :class:`NackReason` a controller answers with."""

    def __init__(self, cmd: int, reason: NackReason, detail: str):
        self.cmd = cmd
        self.reason = reason
        super().__init__(f"invalid motor-controller message 0x{cmd:02X}: {detail}")


# ---------------------------------------------------------------------------- CRC
CRC_INIT = 0xFFFF


def crc16_ccitt_false(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, MSB first, no final XOR (the standard
    library's :func:`binascii.crc_hqx`). ``crc16_ccitt_false(b"123456789") == 0x29B1``;
    pass ``crc`` to continue a CRC."""
    return binascii.crc_hqx(bytes(data), crc)


# ---------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class Frame:
    """One frame as the framing layer sees it (any ``cmd``; the payload uninterpreted)."""

    seq: int
    cmd: int
    payload: bytes = b""


@dataclass(frozen=True)
class BadFrame:
    """A complete frame whose CRC failed: ``seq`` and ``cmd`` as received (untrustworthy)."""

    seq: int
    cmd: int


_ESC_B, _SOF_B = bytes([ESC]), bytes([SOF])
_ESC_ESC, _ESC_SOF = bytes([ESC, ESC ^ ESC_XOR]), bytes([ESC, SOF ^ ESC_XOR])


def _stuff(body: bytes) -> bytes:
    return body.replace(_ESC_B, _ESC_ESC).replace(_SOF_B, _ESC_SOF)


def _u8(name: str, v: int) -> int:
    if not isinstance(v, int) or not 0 <= v <= 0xFF:
        raise EncodeError(f"{name} = {v!r} is not a byte (0..255)")
    return v


def encode_frame(seq: int, cmd: int, payload: bytes = b"") -> bytes:
    """The wire bytes of one frame (start byte, stuffed header, payload and CRC)."""
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"payload of {len(payload)} bytes > {MAX_PAYLOAD}")
    body = bytes([len(payload), _u8("seq", seq), _u8("cmd", cmd)]) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return _SOF_B + _stuff(body)


class FrameDecoder:
    """Incremental decoder: :meth:`feed` any chunks of the byte stream, get the complete
    valid frames. Never raises for any input bytes.

    Counters: ``frames`` (valid frames), ``crc_errors``, ``length_errors`` (``LEN`` >
    ``max_payload``), ``escape_errors`` (ESC followed by anything but 0x85 / 0x7A),
    ``truncated`` (a frame cut short by the next SOF), ``resyncs`` (times the decoder had
    to drop data and hunt for the next start byte: one per corrupt frame or per run of
    bytes outside frames), ``bytes_discarded``.

    ``on_bad_frame`` (optional) is called with a :class:`BadFrame` for every complete
    frame whose CRC failed (a controller NACKs those with the sequence number received).
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD,
                 on_bad_frame: Callable[[BadFrame], None] | None = None):
        self.max_payload = int(max_payload)
        self.on_bad_frame = on_bad_frame
        self.frames = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.escape_errors = 0
        self.truncated = 0
        self.resyncs = 0
        self.bytes_discarded = 0
        self._buf = bytearray()
        self._in_frame = False
        self._esc = False
        self._garbage = False

    def reset(self) -> None:
        """Forget a partial frame (the counters stay)."""
        self._buf.clear()
        self._in_frame = self._esc = self._garbage = False

    @property
    def pending(self) -> int:
        """Bytes of a partial frame held (unstuffed, without the start byte)."""
        return len(self._buf)

    @property
    def errors(self) -> int:
        """All frames lost to corruption so far."""
        return self.crc_errors + self.length_errors + self.escape_errors + self.truncated

    def _discard_outside(self, n: int) -> None:
        self.bytes_discarded += n
        if not self._garbage:
            self.resyncs += 1
            self._garbage = True

    def _abort(self) -> None:
        """Drop the partial frame and hunt for the next start byte."""
        self.bytes_discarded += len(self._buf) + 1
        self.resyncs += 1
        self._buf.clear()
        self._in_frame = self._esc = False
        self._garbage = True

    def _start(self) -> None:
        self._buf.clear()
        self._in_frame = True
        self._esc = False
        self._garbage = False

    def feed(self, data: bytes) -> list[Frame]:
        """Consume ``data`` (bytes, bytearray or memoryview); return the frames it
        completed."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"feed() takes bytes, not {type(data).__name__}")
        data = bytes(data)
        out: list[Frame] = []
        buf = self._buf
        i, n = 0, len(data)
        while i < n:
            if not self._in_frame:
                j = data.find(_SOF_B, i)
                if j < 0:
                    self._discard_outside(n - i)
                    break
                if j > i:
                    self._discard_outside(j - i)
                self._start()
                i = j + 1
                continue
            b = data[i]
            i += 1
            if b == SOF:                    # a start byte always starts a new frame
                if buf or self._esc:
                    self.truncated += 1
                    self._abort()
                self._start()
                continue
            if b == ESC:
                if self._esc:
                    self.escape_errors += 1
                    self._abort()
                else:
                    self._esc = True
                continue
            if self._esc:
                self._esc = False
                b ^= ESC_XOR
                if b != SOF and b != ESC:
                    self.escape_errors += 1
                    self._abort()
                    continue
            buf.append(b)
            if len(buf) == 1:
                if b > self.max_payload:
                    self.length_errors += 1
                    self._abort()
                continue
            if len(buf) == buf[0] + HEADER_SIZE + CRC_SIZE:
                body = bytes(buf[:-CRC_SIZE])
                if crc16_ccitt_false(body) == buf[-2] | (buf[-1] << 8):
                    out.append(Frame(body[1], body[2], body[HEADER_SIZE:]))
                    self.frames += 1
                    buf.clear()
                    self._in_frame = self._esc = self._garbage = False
                else:
                    self.crc_errors += 1
                    bad = BadFrame(buf[1], buf[2])
                    self._abort()
                    if self.on_bad_frame is not None:
                        self.on_bad_frame(bad)
        return out


def decode_frame(data: bytes) -> Frame:
    """The one frame that ``data`` is exactly (as :func:`encode_frame` wrote it), else
    :class:`FrameError`."""
    dec = FrameDecoder()
    frames = dec.feed(data)
    for reason, count in (("crc", dec.crc_errors), ("length", dec.length_errors),
                          ("escape", dec.escape_errors), ("truncated", dec.truncated)):
        if count:
            raise FrameError(reason)
    if dec.pending or dec._in_frame:
        raise FrameError("truncated", f"{dec.pending} bytes of an unfinished frame")
    if dec.bytes_discarded:
        raise FrameError("garbage", f"{dec.bytes_discarded} bytes outside a frame")
    if len(frames) != 1:
        raise FrameError("count", f"{len(frames)} frames")
    if encode_frame(frames[0].seq, frames[0].cmd, frames[0].payload) != bytes(data):
        raise FrameError("garbage", "not the canonical encoding")
    return frames[0]


# ---------------------------------------------------------------------------- messages
class Command(IntEnum):
    """Message types (the ``CMD`` byte). Requests < 0x80 <= replies."""

    ENABLE = 0x01
    DISABLE = 0x02
    SET_TARGETS = 0x03
    READ_ENCODERS = 0x04
    READ_STATUS = 0x05
    STOP = 0x06
    HEARTBEAT = 0x07
    HELLO = 0x08
    READ_SENSORS = 0x09
    ACK = 0x80
    NACK = 0x81
    ENCODERS = 0x82
    STATUS = 0x83
    VERSION = 0x84
    SENSORS = 0x85


V2_COMMANDS = frozenset({Command.HELLO, Command.READ_SENSORS, Command.VERSION,
                         Command.SENSORS})
"""Message types added in protocol version 2 (a version-1 controller does not know them)."""


class NackReason(IntEnum):
    """Why the controller refused a request (NACK payload byte 1)."""

    NONE = 0x00
    BAD_CRC = 0x01
    BAD_LENGTH = 0x02
    UNKNOWN_COMMAND = 0x03
    NOT_ENABLED = 0x04
    OUT_OF_RANGE = 0x05
    WATCHDOG_TRIPPED = 0x06
    STOPPED = 0x07
    FAULT = 0x08
    BUSY = 0x09


RETRYABLE_NACKS = frozenset({NackReason.BAD_CRC, NackReason.BUSY})
"""NACKs that a retry of the same frame may cure; every other reason is final."""


class StateFlag(IntFlag):
    """STATUS byte 0."""

    ENABLED = 0x01
    WATCHDOG_TRIPPED = 0x02
    STOPPED = 0x04
    HOLDING = 0x08
    FAULT = 0x10


class Feature(IntFlag):
    """VERSION bytes 1-2: what the controller measures besides the encoders."""

    ROLLER_TORQUE = 0x0001
    """SENSORS carries the two roller motors' torques (from their currents)."""


class FaultBit(IntFlag):
    """STATUS bytes 1-2: latched hardware faults."""

    OVERCURRENT = 0x0001
    FOLLOWING_ERROR = 0x0002
    ENCODER = 0x0004
    LIMIT_SWITCH = 0x0008
    OVERTEMPERATURE = 0x0010
    UNDERVOLTAGE = 0x0020
    EMERGENCY_STOP = 0x0040
    BRAKE = 0x0080


def _name(code: int, enum) -> str:
    try:
        return enum(code).name
    except ValueError:
        return f"0x{code:02X}"


def to_urad(name: str, x: float) -> int:
    """``x`` [rad or rad/s] as whole micro-units, checked to fit an int32."""
    x = float(x)
    if not math.isfinite(x):
        raise EncodeError(f"{name} = {x!r} is not finite")
    v = round(x * PER_RAD)
    if not INT32_MIN <= v <= INT32_MAX:
        raise EncodeError(f"{name} = {x!r} is outside the int32 micro-unit range "
                          f"(+-{INT32_MAX * URAD:.0f})")
    return v


def _four(name: str, v) -> tuple[float, float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 4:
        raise EncodeError(f"{name} needs 4 values, got {len(t)}")
    return t  # type: ignore[return-value]


class Message:
    """Base of the message dataclasses: ``CMD`` is its type, ``SIZE`` its payload length."""

    CMD: ClassVar[Command]
    SIZE: ClassVar[int] = 0

    def pack(self) -> bytes:
        return b""

    @classmethod
    def unpack(cls, payload: bytes) -> Message:
        return cls()

    @property
    def is_request(self) -> bool:
        return self.CMD < 0x80


@dataclass(frozen=True)
class Enable(Message):
    """Power the drives and hold the present position; clears WATCHDOG_TRIPPED and STOPPED."""

    CMD: ClassVar[Command] = Command.ENABLE


@dataclass(frozen=True)
class Disable(Message):
    """Hold with the brakes and power the drives down (the sheet is never released)."""

    CMD: ClassVar[Command] = Command.DISABLE


@dataclass(frozen=True)
class ReadEncoders(Message):
    CMD: ClassVar[Command] = Command.READ_ENCODERS


@dataclass(frozen=True)
class ReadStatus(Message):
    CMD: ClassVar[Command] = Command.READ_STATUS


@dataclass(frozen=True)
class Stop(Message):
    """Decelerate and hold (rollers braked); SET_TARGETS is refused until ENABLE."""

    CMD: ClassVar[Command] = Command.STOP


@dataclass(frozen=True)
class Heartbeat(Message):
    """No-op that re-arms the watchdog."""

    CMD: ClassVar[Command] = Command.HEARTBEAT


_S_TARGETS = struct.Struct("<4i4i")


@dataclass(frozen=True)
class SetTargets(Message):
    """Position targets ``q`` [rad] of the four joints and velocity feed-forward
    ``qdot_ff`` [rad/s]; on the wire as int32 micro-units (rounded to 1e-6)."""

    CMD: ClassVar[Command] = Command.SET_TARGETS
    SIZE: ClassVar[int] = _S_TARGETS.size
    q: tuple[float, float, float, float]
    qdot_ff: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "q", _four("q", self.q))
        object.__setattr__(self, "qdot_ff", _four("qdot_ff", self.qdot_ff))

    def pack(self) -> bytes:
        return _S_TARGETS.pack(*(to_urad(f"q[{i}]", x) for i, x in enumerate(self.q)),
                               *(to_urad(f"qdot_ff[{i}]", x) for i, x in enumerate(self.qdot_ff)))

    @classmethod
    def unpack(cls, payload: bytes) -> SetTargets:
        v = _S_TARGETS.unpack(payload)
        return cls(tuple(x / PER_RAD for x in v[:4]), tuple(x / PER_RAD for x in v[4:]))


_S_ACK = struct.Struct("<B")


@dataclass(frozen=True)
class Ack(Message):
    """The request ``cmd`` (with the frame's SEQ) was accepted."""

    CMD: ClassVar[Command] = Command.ACK
    SIZE: ClassVar[int] = _S_ACK.size
    cmd: int

    def pack(self) -> bytes:
        return bytes([_u8("cmd", int(self.cmd))])

    @classmethod
    def unpack(cls, payload: bytes) -> Ack:
        return cls(payload[0])

    def __str__(self) -> str:
        return f"ACK {_name(self.cmd, Command)}"


@dataclass(frozen=True)
class Nack(Message):
    """The request ``cmd`` (with the frame's SEQ) was refused for ``reason``."""

    CMD: ClassVar[Command] = Command.NACK
    SIZE: ClassVar[int] = 2
    cmd: int
    reason: int

    def pack(self) -> bytes:
        return bytes([_u8("cmd", int(self.cmd)), _u8("reason", int(self.reason))])

    @classmethod
    def unpack(cls, payload: bytes) -> Nack:
        return cls(payload[0], payload[1])

    def __str__(self) -> str:
        return f"NACK {_name(self.cmd, Command)}: {_name(self.reason, NackReason)}"


_S_ENCODERS = struct.Struct("<Q4i")


@dataclass(frozen=True)
class Encoders(Message):
    """Joint angles ``q`` [rad] latched at ``t_us`` [µs] of the controller's clock."""

    CMD: ClassVar[Command] = Command.ENCODERS
    SIZE: ClassVar[int] = _S_ENCODERS.size
    t_us: int
    q: tuple[float, float, float, float]

    def __post_init__(self):
        object.__setattr__(self, "q", _four("q", self.q))

    @property
    def t(self) -> float:
        """Timestamp [s]."""
        return self.t_us * 1e-6

    def pack(self) -> bytes:
        if not isinstance(self.t_us, int) or not 0 <= self.t_us < 2 ** 64:
            raise EncodeError(f"t_us = {self.t_us!r} is not a uint64")
        return _S_ENCODERS.pack(self.t_us, *(to_urad(f"q[{i}]", x) for i, x in enumerate(self.q)))

    @classmethod
    def unpack(cls, payload: bytes) -> Encoders:
        v = _S_ENCODERS.unpack(payload)
        return cls(v[0], tuple(x / PER_RAD for x in v[1:]))


_S_STATUS = struct.Struct("<BHBHHIIQ")


@dataclass(frozen=True)
class Status(Message):
    """The controller's state (:class:`StateFlag` bits), latched faults (:class:`FaultBit`
    bits), the last NACK reason sent, the watchdog period [ms], counters (wrapping) and
    its clock [µs]."""

    CMD: ClassVar[Command] = Command.STATUS
    SIZE: ClassVar[int] = _S_STATUS.size
    state: int = 0
    faults: int = 0
    last_nack: int = 0
    watchdog_ms: int = 0
    watchdog_trips: int = 0
    rx_frames: int = 0
    rx_errors: int = 0
    t_us: int = 0

    @property
    def enabled(self) -> bool:
        return bool(self.state & StateFlag.ENABLED)

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.state & StateFlag.WATCHDOG_TRIPPED)

    @property
    def stopped(self) -> bool:
        return bool(self.state & StateFlag.STOPPED)

    @property
    def holding(self) -> bool:
        return bool(self.state & StateFlag.HOLDING)

    @property
    def faulted(self) -> bool:
        return bool(self.state & StateFlag.FAULT) or bool(self.faults)

    @property
    def t(self) -> float:
        return self.t_us * 1e-6

    def pack(self) -> bytes:
        try:
            return _S_STATUS.pack(self.state, self.faults, self.last_nack, self.watchdog_ms,
                                  self.watchdog_trips, self.rx_frames, self.rx_errors, self.t_us)
        except struct.error as e:
            raise EncodeError(f"status field out of range ({e})") from None

    @classmethod
    def unpack(cls, payload: bytes) -> Status:
        return cls(*_S_STATUS.unpack(payload))


@dataclass(frozen=True)
class Hello(Message):
    """Which protocol version do you speak? (version 2; a version-1 controller NACKs it
    UNKNOWN_COMMAND, which tells the host it is version 1)."""

    CMD: ClassVar[Command] = Command.HELLO


@dataclass(frozen=True)
class ReadSensors(Message):
    """The encoders and the roller torques in one reply (version 2)."""

    CMD: ClassVar[Command] = Command.READ_SENSORS


_S_VERSION = struct.Struct("<BH")


@dataclass(frozen=True)
class Version(Message):
    """The controller's protocol ``version`` and its :class:`Feature` bits."""

    CMD: ClassVar[Command] = Command.VERSION
    SIZE: ClassVar[int] = _S_VERSION.size
    version: int = PROTOCOL_VERSION
    features: int = 0

    @property
    def roller_torque(self) -> bool:
        return bool(self.features & Feature.ROLLER_TORQUE)

    def pack(self) -> bytes:
        try:
            return _S_VERSION.pack(self.version, self.features)
        except struct.error as e:
            raise EncodeError(f"version field out of range ({e})") from None

    @classmethod
    def unpack(cls, payload: bytes) -> Version:
        return cls(*_S_VERSION.unpack(payload))


def to_mnm(name: str, x: float | None) -> int:
    """Torque ``x`` [N m] as whole milli-newton-metres (None: :data:`TORQUE_ABSENT`)."""
    if x is None:
        return TORQUE_ABSENT
    x = float(x)
    if not math.isfinite(x):
        raise EncodeError(f"{name} = {x!r} is not finite")
    v = round(x * PER_NM)
    if not INT32_MIN < v <= INT32_MAX:
        raise EncodeError(f"{name} = {x!r} N m is outside the int32 milli-unit range")
    return v


_S_SENSORS = struct.Struct("<Q4i2i")


@dataclass(frozen=True)
class Sensors(Message):
    """Joint angles ``q`` [rad] and the roller motors' torques ``tau`` [N m] (each None
    when not measured; positive: the motor winds the sheet onto its roller) latched at
    ``t_us`` [µs] of the controller's clock (version 2)."""

    CMD: ClassVar[Command] = Command.SENSORS
    SIZE: ClassVar[int] = _S_SENSORS.size
    t_us: int
    q: tuple[float, float, float, float]
    tau: tuple[float | None, float | None] = (None, None)

    def __post_init__(self):
        object.__setattr__(self, "q", _four("q", self.q))
        tau = tuple(None if x is None else float(x) for x in self.tau)
        if len(tau) != 2:
            raise EncodeError(f"tau needs 2 values, got {len(tau)}")
        object.__setattr__(self, "tau", tau)

    @property
    def t(self) -> float:
        return self.t_us * 1e-6

    @property
    def has_torque(self) -> bool:
        """Both roller torques were measured."""
        return all(x is not None for x in self.tau)

    def pack(self) -> bytes:
        if not isinstance(self.t_us, int) or not 0 <= self.t_us < 2 ** 64:
            raise EncodeError(f"t_us = {self.t_us!r} is not a uint64")
        return _S_SENSORS.pack(self.t_us, *(to_urad(f"q[{i}]", x) for i, x in enumerate(self.q)),
                               *(to_mnm(f"tau[{i}]", x) for i, x in enumerate(self.tau)))

    @classmethod
    def unpack(cls, payload: bytes) -> Sensors:
        v = _S_SENSORS.unpack(payload)
        return cls(v[0], tuple(x / PER_RAD for x in v[1:5]),
                   tuple(None if x == TORQUE_ABSENT else x / PER_NM for x in v[5:7]))


MESSAGES: dict[int, type[Message]] = {m.CMD: m for m in (
    Enable, Disable, SetTargets, ReadEncoders, ReadStatus, Stop, Heartbeat, Hello, ReadSensors,
    Ack, Nack, Encoders, Status, Version, Sensors)}
"""Message class of every command code."""
REQUESTS = frozenset(c for c in MESSAGES if c < 0x80)
REPLIES = frozenset(c for c in MESSAGES if c >= 0x80)


def encode_message(msg: Message, seq: int) -> bytes:
    """The wire bytes of ``msg`` with sequence number ``seq``."""
    return encode_frame(seq, int(msg.CMD), msg.pack())


def decode_message(frame: Frame) -> Message:
    """The message in a valid frame; :class:`MessageError` for an unknown command or a
    payload of the wrong length."""
    cls = MESSAGES.get(frame.cmd)
    if cls is None:
        raise MessageError(frame.cmd, NackReason.UNKNOWN_COMMAND, "unknown command")
    if len(frame.payload) != cls.SIZE:
        raise MessageError(frame.cmd, NackReason.BAD_LENGTH,
                           f"{cls.__name__} payload of {len(frame.payload)} bytes, "
                           f"expected {cls.SIZE}")
    return cls.unpack(frame.payload)


def decode(data: bytes) -> tuple[int, Message]:
    """``(seq, message)`` of exactly one encoded message (:func:`decode_frame` then
    :func:`decode_message`)."""
    frame = decode_frame(data)
    return frame.seq, decode_message(frame)

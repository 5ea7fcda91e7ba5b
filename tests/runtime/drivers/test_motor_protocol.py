"""The motor-controller protocol: CRC, framing and stuffing, messages, and the decoder's
re-synchronisation on damaged streams (docs/protocol.md)."""

from __future__ import annotations

import binascii
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.drivers import motor_protocol as mp
from runtime.drivers.motor_protocol import (
    ESC,
    MAX_PAYLOAD,
    SOF,
    Ack,
    Command,
    Disable,
    Enable,
    EncodeError,
    Encoders,
    Frame,
    FrameDecoder,
    FrameError,
    Heartbeat,
    MessageError,
    Nack,
    NackReason,
    ReadEncoders,
    ReadStatus,
    SetTargets,
    StateFlag,
    Status,
    Stop,
    crc16_ccitt_false,
    decode,
    decode_frame,
    decode_message,
    encode_frame,
    encode_message,
)


def hexbytes(s: str) -> bytes:
    return bytes.fromhex(s)


# ------------------------------------------------------------------------ CRC
def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF


@given(st.binary(max_size=200), st.binary(max_size=200))
def test_crc_matches_reference_and_continues(a, b):
    assert crc16_ccitt_false(a + b) == binascii.crc_hqx(a + b, 0xFFFF)
    assert crc16_ccitt_false(b, crc16_ccitt_false(a)) == crc16_ccitt_false(a + b)


# ------------------------------------------------------------------------ frames
frames_st = st.builds(Frame, st.integers(0, 255), st.integers(0, 255),
                      st.binary(max_size=MAX_PAYLOAD))
# payloads rich in the two special bytes
special_payload = st.lists(st.sampled_from([SOF, ESC, 0x85, 0x7A, 0x00, 0xFF]),
                           max_size=MAX_PAYLOAD).map(bytes)


def wire(f: Frame) -> bytes:
    return encode_frame(f.seq, f.cmd, f.payload)


def chunked(data: bytes, rng: random.Random, max_chunk: int = 17) -> list[bytes]:
    out, i = [], 0
    while i < len(data):
        k = rng.randint(1, max_chunk)
        out.append(data[i:i + k])
        i += k
    return out


@given(frames_st)
def test_frame_round_trip(f):
    w = wire(f)
    assert decode_frame(w) == f
    assert w[0] == SOF and SOF not in w[1:]        # the start byte appears once only


@given(st.integers(0, 255), st.integers(0, 255), special_payload)
def test_start_and_escape_bytes_inside_are_stuffed(seq, cmd, payload):
    w = encode_frame(seq, cmd, payload)
    assert w.count(SOF) == 1
    assert decode_frame(w) == Frame(seq, cmd, payload)
    body = bytes([len(payload), seq, cmd]) + payload
    body += crc16_ccitt_false(body).to_bytes(2, "little")
    assert len(w) == 1 + len(body) + body.count(SOF) + body.count(ESC)


@given(st.lists(frames_st, max_size=8), st.integers(0, 2 ** 32 - 1))
def test_decoder_any_chunking(frames, seed):
    data = b"".join(wire(f) for f in frames)
    dec = FrameDecoder()
    got = [g for c in chunked(data, random.Random(seed)) for g in dec.feed(c)]
    assert got == frames
    assert dec.errors == 0 and dec.resyncs == 0 and dec.bytes_discarded == 0


@given(st.binary(max_size=200), frames_st)
def test_garbage_then_frame_always_recovers(garbage, f):
    """Whatever came before, a complete frame is always decoded: its SOF restarts the
    decoder."""
    dec = FrameDecoder()
    got = dec.feed(garbage + wire(f))
    assert got and got[-1] == f


def test_wire_examples_of_the_docs():
    assert encode_message(Enable(), 0x01) == hexbytes("A5 00 01 01 8C EF")
    assert encode_message(Ack(Command.ENABLE), 0x01) == hexbytes("A5 01 01 80 01 FD CE")
    assert encode_message(Nack(Command.SET_TARGETS, NackReason.NOT_ENABLED), 0x06) == \
        hexbytes("A5 02 06 81 03 04 AB 6B")
    assert encode_message(Heartbeat(), 0xA5) == hexbytes("A5 00 5A 85 07 F0 5E")
    assert encode_message(Ack(Command.STOP), 0x5A) == hexbytes("A5 01 5A 7A 80 06 25 10")
    assert encode_message(SetTargets((1.0, 1.5, -2.0, 0.25), (0.1, 0, 0, -0.5)), 0x07) == \
        hexbytes("A5 20 07 03 40 42 0F 00 60 E3 16 00 80 7B E1 FF 90 D0 03 00 A0 86 01 00"
                 " 00 00 00 00 00 00 00 00 E0 5E F8 FF 23 FB")


def test_encode_rejects_what_does_not_fit():
    with pytest.raises(EncodeError):
        encode_frame(0, 1, bytes(MAX_PAYLOAD + 1))
    with pytest.raises(EncodeError):
        encode_frame(256, 1)
    with pytest.raises(EncodeError):
        encode_frame(0, -1)
    with pytest.raises(EncodeError):
        SetTargets((float("nan"), 0, 0, 0)).pack()
    with pytest.raises(EncodeError):
        SetTargets((3000.0, 0, 0, 0)).pack()            # > int32 micro-radians
    with pytest.raises(EncodeError):
        SetTargets((0, 0, 0))
    with pytest.raises(EncodeError):
        Status(state=256).pack()
    assert issubclass(EncodeError, mp.ProtocolError)


def test_decode_frame_errors():
    w = bytearray(encode_message(Enable(), 3))
    w[-1] ^= 0x01
    with pytest.raises(FrameError) as e:
        decode_frame(bytes(w))
    assert e.value.reason == "crc"
    with pytest.raises(FrameError) as e:
        decode_frame(encode_message(Enable(), 3)[:-1])
    assert e.value.reason == "truncated"
    with pytest.raises(FrameError) as e:
        decode_frame(b"\x00" + encode_message(Enable(), 3))
    assert e.value.reason == "garbage"
    with pytest.raises(FrameError) as e:
        decode_frame(encode_message(Enable(), 3) * 2)
    assert e.value.reason == "count"
    with pytest.raises(FrameError) as e:
        decode_frame(bytes([SOF, 65]))
    assert e.value.reason == "length"
    with pytest.raises(FrameError) as e:
        decode_frame(bytes([SOF, 0, ESC, 0x11]))
    assert e.value.reason == "escape"


def test_decoder_counters():
    good = encode_message(Heartbeat(), 9)
    bad = bytearray(good)
    bad[3] ^= 0x04                                  # the command byte: CRC error
    bad_frames = []
    dec = FrameDecoder(on_bad_frame=bad_frames.append)
    assert dec.feed(b"noise" + bytes(bad) + good) == [Frame(9, Command.HEARTBEAT)]
    assert dec.crc_errors == 1 and dec.frames == 1
    assert dec.resyncs == 2                          # the noise, the bad frame
    assert bad_frames == [mp.BadFrame(9, Command.HEARTBEAT ^ 0x04)]
    dec = FrameDecoder()
    assert dec.feed(bytes([SOF, 100, 1, 2]) + good) == [Frame(9, Command.HEARTBEAT)]
    assert dec.length_errors == 1
    dec = FrameDecoder()
    assert dec.feed(good[:4] + good) == [Frame(9, Command.HEARTBEAT)]
    assert dec.truncated == 1
    dec = FrameDecoder()
    assert dec.feed(bytes([SOF, SOF, SOF]) + good) == [Frame(9, Command.HEARTBEAT)]
    assert dec.errors == 0                           # repeated start bytes cost nothing


# ------------------------------------------------------------------------ messages
angle = st.floats(-2000.0, 2000.0, allow_nan=False)
four = st.tuples(angle, angle, angle, angle)
messages_st = st.one_of(
    st.sampled_from([Enable(), Disable(), ReadEncoders(), ReadStatus(), Stop(), Heartbeat()]),
    st.builds(SetTargets, four, four),
    st.builds(Ack, st.integers(0, 255)),
    st.builds(Nack, st.integers(0, 255), st.integers(0, 255)),
    st.builds(Encoders, st.integers(0, 2 ** 64 - 1), four),
    st.builds(Status, st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 255),
              st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.integers(0, 2 ** 32 - 1),
              st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 64 - 1)),
)


def close_to(a, b) -> bool:
    """Equal up to the micro-unit quantisation of the float fields."""
    if type(a) is not type(b):
        return False
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple):
            if any(abs(u - v) > 0.5e-6 + 1e-12 for u, v in zip(x, y)):
                return False
        elif x != y:
            return False
    return True


@given(messages_st, st.integers(0, 255))
def test_message_round_trip(msg, seq):
    w = encode_message(msg, seq)
    s, back = decode(w)
    assert s == seq
    assert close_to(back, msg)
    assert encode_message(back, seq) == w            # quantised values survive exactly


def test_message_properties():
    st_ = Status(StateFlag.ENABLED | StateFlag.WATCHDOG_TRIPPED, 0, 0, 100, 1, 2, 3, 1500)
    assert st_.enabled and st_.watchdog_tripped and not st_.stopped and not st_.faulted
    assert st_.t == pytest.approx(0.0015)
    assert Encoders(2_000_000, (0, 0, 0, 0)).t == 2.0
    assert Enable().is_request and not Ack(1).is_request
    assert str(Nack(Command.SET_TARGETS, NackReason.OUT_OF_RANGE)) == \
        "NACK SET_TARGETS: OUT_OF_RANGE"


def test_decode_message_errors():
    with pytest.raises(MessageError) as e:
        decode_message(Frame(1, 0x42, b""))
    assert e.value.reason == NackReason.UNKNOWN_COMMAND
    with pytest.raises(MessageError) as e:
        decode_message(Frame(1, Command.SET_TARGETS, bytes(31)))
    assert e.value.reason == NackReason.BAD_LENGTH
    with pytest.raises(MessageError) as e:
        decode_message(Frame(1, Command.ENABLE, b"\x00"))
    assert e.value.reason == NackReason.BAD_LENGTH


# ------------------------------------------------------------------------ damaged streams
def random_message(rng: random.Random):
    k = rng.randrange(5)
    q = tuple(rng.uniform(-3, 3) for _ in range(4))
    if k == 0:
        return SetTargets(q, tuple(rng.uniform(-1, 1) for _ in range(4)))
    if k == 1:
        return Encoders(rng.randrange(2 ** 40), q)
    if k == 2:
        return Status(rng.randrange(32), rng.randrange(256), 0, 100, rng.randrange(9),
                      rng.randrange(2 ** 32), rng.randrange(99), rng.randrange(2 ** 40))
    if k == 3:
        return Ack(rng.choice(list(mp.REQUESTS)))
    return rng.choice([Enable(), Heartbeat(), ReadEncoders(), Stop()])


def damage(data: bytes, rng: random.Random) -> bytes:
    """One random drop, duplicate or bit flip."""
    i = rng.randrange(len(data))
    kind = rng.randrange(3)
    if kind == 0:
        return data[:i] + data[i + 1:]
    if kind == 1:
        return data[:i + 1] + data[i:]
    return data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:]


@pytest.mark.parametrize("seed", range(6))
def test_damaged_stream_resynchronises(seed):
    """1500 frames, a third of them damaged (dropped, duplicated or flipped bytes), plus
    bursts of noise and whole duplicated frames, fed in random chunks: every frame that
    was sent intact is decoded, and nothing is decoded that was not sent."""
    rng = random.Random(seed)
    sent, intact, parts = set(), [], []
    for n in range(1500):
        msg = random_message(rng)
        w = encode_message(msg, n & 0xFF)
        f = decode_frame(w)
        sent.add(f)
        r = rng.random()
        if r < 0.33:
            for _ in range(rng.randint(1, 3)):
                w = damage(w, rng)
        elif r < 0.36:
            w = w + w                                    # a duplicated frame
            intact.append(f)
        elif r < 0.40:
            parts.append(bytes(rng.randrange(256) for _ in range(rng.randint(1, 40))))
            intact.append(f)
        else:
            intact.append(f)
        parts.append(w)
    stream = b"".join(parts)
    dec = FrameDecoder()
    got = [g for c in chunked(stream, rng, 64) for g in dec.feed(c)]
    assert set(got) <= sent, "decoded a frame that was never sent"
    remaining = list(got)
    for f in intact:                                     # in order
        assert f in remaining
        remaining = remaining[remaining.index(f) + 1:]
    assert dec.errors > 300 and dec.resyncs > 300
    # what the decoder delivers also decodes as messages (a valid CRC on a damaged frame
    # would have to pass this too)
    for g in got:
        decode_message(g)


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(1, 64), max_size=20))
def test_random_bytes_never_raise(data, cuts):
    dec = FrameDecoder(on_bad_frame=lambda bad: None)
    got, i = [], 0
    for c in cuts:
        got += dec.feed(data[i:i + c])
        i += c
    got += dec.feed(data[i:])
    got += dec.feed(b"")
    for g in got:                                        # well-formed, CRC-valid frames
        assert 0 <= g.seq <= 255 and 0 <= g.cmd <= 255 and len(g.payload) <= MAX_PAYLOAD
        assert decode_frame(wire(g)) == g
        try:
            decode_message(g)
        except MessageError:
            pass
    assert dec.frames == len(got)
    assert min(dec.crc_errors, dec.length_errors, dec.escape_errors, dec.truncated,
               dec.resyncs, dec.bytes_discarded) >= 0
    assert dec.bytes_discarded <= len(data)
    try:                                                 # the one-shot decoders raise
        decode(data)                                     # only the protocol's errors
    except (FrameError, MessageError):
        pass

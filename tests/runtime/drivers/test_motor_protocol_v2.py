"""Protocol version 2 (docs/protocol.md, section 7): HELLO/VERSION and READ_SENSORS/SENSORS
(the encoders and the roller torques); encoders and decoders, round trips, the wire
examples of the docs, and the driver against a version-2 and a version-1 (old) emulated
controller."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from runtime.drivers.motor_controller import (
    CommandRejected,
    ControllerInfo,
    MotorControllerDriver,
    SensorReading,
)
from runtime.drivers.motor_protocol import (
    MESSAGES,
    PROTOCOL_VERSION,
    TORQUE_ABSENT,
    V2_COMMANDS,
    Command,
    EncodeError,
    Feature,
    Hello,
    MessageError,
    Nack,
    NackReason,
    ReadSensors,
    Sensors,
    Version,
    decode,
    decode_message,
    encode_message,
)
from runtime.drivers.motor_protocol import Frame as RawFrame
from runtime.emulators.motor_emulator import MotorControllerEmulator
from runtime.sim.motors import ServoMotors

Q0 = np.array([1.0, 1.0, 0.0, 0.0])
TIMEOUT_S = 0.05


def hexbytes(s: str) -> bytes:
    return bytes.fromhex(s)


# ------------------------------------------------------------------------ messages
def test_wire_examples_of_the_docs():
    assert encode_message(Hello(), 0x10) == hexbytes("A5 00 10 08 E7 4E")
    assert encode_message(Version(2, Feature.ROLLER_TORQUE), 0x10) == \
        hexbytes("A5 03 10 84 02 01 00 32 8E")
    assert encode_message(Nack(Command.HELLO, NackReason.UNKNOWN_COMMAND), 0x10) == \
        hexbytes("A5 02 10 81 08 03 88 FB")
    assert encode_message(ReadSensors(), 0x11) == hexbytes("A5 00 11 09 F7 6D")
    assert encode_message(Sensors(1_000_000, (1.0, 1.5, -2.0, 0.25), (12.345, -0.5)), 0x11) == \
        hexbytes("A5 20 11 85 40 42 0F 00 00 00 00 00 40 42 0F 00 60 E3 16 00 80 7B E1 FF"
                 " 90 D0 03 00 39 30 00 00 0C FE FF FF 1C 81")
    assert encode_message(Sensors(1_000_000, (1.0, 1.5, -2.0, 0.25)), 0x11) == \
        hexbytes("A5 20 11 85 40 42 0F 00 00 00 00 00 40 42 0F 00 60 E3 16 00 80 7B E1 FF"
                 " 90 D0 03 00 00 00 00 80 00 00 00 80 72 DE")


def test_v2_message_codes_and_sizes():
    assert PROTOCOL_VERSION == 2
    assert {c for c in MESSAGES if c in V2_COMMANDS} == set(V2_COMMANDS)
    assert Hello.SIZE == ReadSensors.SIZE == 0
    assert Version.SIZE == 3 and Sensors.SIZE == 32
    assert Hello().is_request and ReadSensors().is_request
    assert not Version().is_request and not Sensors(0, (0, 0, 0, 0)).is_request


torque = st.one_of(st.none(), st.floats(-2e6, 2e6, allow_nan=False))
four = st.tuples(*[st.floats(-2000.0, 2000.0, allow_nan=False)] * 4)
v2_messages = st.one_of(
    st.sampled_from([Hello(), ReadSensors()]),
    st.builds(Version, st.integers(0, 255), st.integers(0, 0xFFFF)),
    st.builds(Sensors, st.integers(0, 2 ** 64 - 1), four, st.tuples(torque, torque)))


def close_to(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple):
            for u, v in zip(x, y):
                if (u is None) != (v is None) or (u is not None and abs(u - v) > 0.5e-3 + 1e-9):
                    return False
        elif x != y:
            return False
    return True


@given(v2_messages, st.integers(0, 255))
def test_v2_message_round_trip(msg, seq):
    w = encode_message(msg, seq)
    s, back = decode(w)
    assert s == seq and close_to(back, msg)
    assert encode_message(back, seq) == w


def test_torque_quantisation_and_absence():
    s = Sensors(5, (0, 0, 0, 0), (1.0004, -3.2))
    _, back = decode(encode_message(s, 1))
    assert back.tau == (1.0, -3.2) and back.has_torque
    _, back = decode(encode_message(Sensors(5, (0, 0, 0, 0), (None, 2.0)), 1))
    assert back.tau == (None, 2.0) and not back.has_torque
    assert TORQUE_ABSENT == -(2 ** 31)
    assert Version(2, 1).roller_torque and not Version(2, 0).roller_torque


def test_v2_encode_errors():
    with pytest.raises(EncodeError):
        Sensors(0, (0, 0, 0, 0), (float("nan"), 0.0)).pack()
    with pytest.raises(EncodeError):
        Sensors(0, (0, 0, 0, 0), (3e6, 0.0)).pack()       # beyond int32 mN m
    with pytest.raises(EncodeError):
        Sensors(0, (0, 0, 0, 0), (1.0,))
    with pytest.raises(EncodeError):
        Version(256, 0).pack()
    with pytest.raises(MessageError) as e:
        decode_message(RawFrame(1, Command.SENSORS, bytes(24)))   # a v1 ENCODERS length
    assert e.value.reason == NackReason.BAD_LENGTH


# ------------------------------------------------------------------------ driver
def servo() -> ServoMotors:
    return ServoMotors(Q0, vmax=[1, 1, 5, 5], amax=[20, 20, 100, 100], lag_s=0.01,
                       counts=2 ** 16)


def run_driver(emu_kwargs, body):
    with MotorControllerEmulator(servo(), seed=5, **emu_kwargs) as emu:
        with MotorControllerDriver(emu.slave_path, timeout_s=TIMEOUT_S) as d:
            return body(d, emu)


def test_v2_controller_serves_the_roller_torques():
    def body(d, emu):
        assert d.info is None
        info = d.identify()
        assert info == ControllerInfo(2, int(Feature.ROLLER_TORQUE)) and info.roller_torque
        r = d.read_sensors()
        assert isinstance(r, SensorReading)
        assert np.allclose(r.q, Q0, atol=1e-4)
        assert np.allclose(r.tau, [12.5, 7.25])
        assert emu.stats.requests["HELLO"] == 1     # identified once
        d.read_sensors()
        assert emu.stats.requests["HELLO"] == 1 and emu.stats.requests["READ_SENSORS"] == 2
        assert np.allclose(d.read_encoders().q, Q0, atol=1e-4)   # the v1 API is unchanged

    run_driver({"torques": lambda: (12.5, 7.25)}, body)


def test_v2_controller_without_torque_sensing():
    def body(d, emu):
        assert d.identify() == ControllerInfo(2, 0)
        r = d.read_sensors()
        assert r.tau is None and np.allclose(r.q, Q0, atol=1e-4)
        assert emu.stats.requests["READ_SENSORS"] == 0

    run_driver({}, body)


def test_torque_not_measured_this_reading_is_none():
    def body(d, emu):
        assert d.read_sensors().tau is None
        assert emu.stats.requests["READ_SENSORS"] == 1

    run_driver({"torques": lambda: None}, body)


def test_old_version_1_controller_is_told_apart():
    def body(d, emu):
        info = d.identify()
        assert info.version == 1 and not info.roller_torque
        assert emu.stats.nacks["UNKNOWN_COMMAND"] == 1      # HELLO was unknown to it
        r = d.read_sensors()                                # falls back to READ_ENCODERS
        assert r.tau is None and np.allclose(r.q, Q0, atol=1e-4)
        assert emu.stats.requests["READ_ENCODERS"] == 1
        with pytest.raises(CommandRejected) as e:           # it really does not know it
            d._transact(ReadSensors(), Sensors)
        assert e.value.reason == NackReason.UNKNOWN_COMMAND
        d.enable()                                          # and it works as before
        d.set_targets(Q0, np.zeros(4))

    run_driver({"protocol_version": 1, "torques": lambda: (1.0, 2.0)}, body)


def test_emulator_rejects_unknown_version():
    from planner.errors import ParameterError

    with pytest.raises(ParameterError):
        MotorControllerEmulator(servo(), protocol_version=3)

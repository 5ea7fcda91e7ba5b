"""The motor-controller emulator on a real pseudo-terminal, spoken to with raw frames:
replies and NACKs, the state rules (enable, stop, watchdog), the clocks, fault injection,
clean start and stop."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
import serial

from planner.errors import ParameterError
from runtime.drivers.motor_protocol import (
    Ack,
    Command,
    Disable,
    Enable,
    Encoders,
    FaultBit,
    FrameDecoder,
    Heartbeat,
    Nack,
    NackReason,
    ReadEncoders,
    ReadStatus,
    SetTargets,
    StateFlag,
    Status,
    Stop,
    decode_message,
    encode_frame,
    encode_message,
)
from runtime.emulators.motor_emulator import FaultInjection, MotorControllerEmulator
from runtime.sim.motors import ServoMotors

Q0 = (1.0, 1.0, 0.0, 0.0)


def servo() -> ServoMotors:
    return ServoMotors(Q0, vmax=[1, 1, 5, 5], amax=[20, 20, 100, 100], lag_s=0.01, counts=2 ** 16)


class RawHost:
    """A minimal host: raw frames out, decoded replies in."""

    def __init__(self, path: str):
        self.ser = serial.Serial(path, 1_000_000, timeout=0.002)
        self.dec = FrameDecoder()
        self.seq = 0

    def send_bytes(self, data: bytes) -> None:
        self.ser.write(data)

    def replies(self, wait: float = 0.05, n: int = 1) -> list:
        out, end = [], time.monotonic() + wait
        while time.monotonic() < end and len(out) < n:
            out += [(f.seq, decode_message(f)) for f in self.dec.feed(self.ser.read(256))]
        return out

    def ask(self, msg, wait: float = 0.5):
        self.seq = (self.seq + 1) & 0xFF
        self.send_bytes(encode_message(msg, self.seq))
        got = self.replies(wait)
        assert got, f"no reply to {msg}"
        seq, reply = got[0]
        assert seq == self.seq
        return reply

    def close(self):
        self.ser.close()


@pytest.fixture
def motors():
    return servo()


@pytest.fixture
def emu(motors):
    e = MotorControllerEmulator(motors, seed=7).start()
    yield e
    e.stop()


@pytest.fixture
def host(emu):
    h = RawHost(emu.slave_path)
    yield h
    h.close()


def test_start_and_stop_are_clean(motors):
    before = threading.active_count()
    fds_before = len(os.listdir("/proc/self/fd"))
    e = MotorControllerEmulator(motors)
    with pytest.raises(RuntimeError):
        _ = e.slave_path
    with e:
        assert e.running
        assert os.path.exists(e.slave_path) and e.slave_path.startswith("/dev/pts/")
        assert threading.active_count() == before + 2
    assert not e.running
    e.stop()                                    # idempotent
    assert threading.active_count() == before
    assert len(os.listdir("/proc/self/fd")) <= fds_before        # pty and pipe closed


def test_replies_with_the_request_sequence_number(host):
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    assert host.ask(Heartbeat()) == Ack(Command.HEARTBEAT)
    enc = host.ask(ReadEncoders())
    assert isinstance(enc, Encoders)
    assert np.allclose(enc.q, Q0, atol=1e-4)
    status = host.ask(ReadStatus())
    assert isinstance(status, Status)
    assert status.enabled and status.holding and not status.watchdog_tripped
    assert status.watchdog_ms == 100 and status.rx_frames == 4


def test_nacks_bad_frames_unknown_commands_and_not_enabled(host, emu):
    assert host.ask(SetTargets(Q0)) == Nack(Command.SET_TARGETS, NackReason.NOT_ENABLED)
    host.send_bytes(encode_frame(5, 0x42))
    assert host.replies() == [(5, Nack(0x42, NackReason.UNKNOWN_COMMAND))]
    host.send_bytes(encode_frame(6, Command.ACK, b"\x01"))         # a reply code
    assert host.replies() == [(6, Nack(Command.ACK, NackReason.UNKNOWN_COMMAND))]
    host.send_bytes(encode_frame(7, Command.ENABLE, b"\x00"))      # wrong length
    assert host.replies() == [(7, Nack(Command.ENABLE, NackReason.BAD_LENGTH))]
    bad = bytearray(encode_message(Heartbeat(), 8))
    bad[-2] ^= 0xFF                                                 # CRC
    host.send_bytes(bytes(bad))
    assert host.replies() == [(8, Nack(Command.HEARTBEAT, NackReason.BAD_CRC))]
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    out = SetTargets((5.0, 1.0, 0.0, 0.0))                          # theta1 > pi
    assert host.ask(out) == Nack(Command.SET_TARGETS, NackReason.OUT_OF_RANGE)
    fast = SetTargets(Q0, (0.0, 0.0, 20.0, 0.0))
    assert host.ask(fast) == Nack(Command.SET_TARGETS, NackReason.OUT_OF_RANGE)
    status = host.ask(ReadStatus())
    assert status.last_nack == NackReason.OUT_OF_RANGE
    assert status.rx_errors == 1
    assert emu.stats.nacks["OUT_OF_RANGE"] == 2 and emu.stats.nacks["BAD_CRC"] == 1


def test_set_targets_moves_the_motors(host, motors):
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    target = (1.2, 0.8, 1.0, -1.0)
    for _ in range(20):                                             # 0.4 s at 50 Hz
        assert host.ask(SetTargets(target)) == Ack(Command.SET_TARGETS)
        time.sleep(0.02)
    enc = host.ask(ReadEncoders())
    assert np.allclose(enc.q, target, atol=0.03)
    assert enc.t == pytest.approx(0.45, abs=0.15)                  # the 1 kHz clock runs


def test_watchdog_trips_and_only_enable_clears_it(host, emu, motors):
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    assert host.ask(SetTargets((1.5, 1.0, 3.0, 0.0))) == Ack(Command.SET_TARGETS)
    t_ack = time.monotonic()
    assert not emu.holding
    while not emu.watchdog_tripped and time.monotonic() - t_ack < 0.5:
        time.sleep(0.001)
    assert emu.watchdog_tripped and emu.holding and motors.holding
    assert 0.1 <= emu.tripped_at - emu.last_valid_at < 0.15
    status = host.ask(ReadStatus())
    assert status.state & StateFlag.WATCHDOG_TRIPPED and status.watchdog_trips == 1
    assert host.ask(SetTargets(Q0)) == Nack(Command.SET_TARGETS, NackReason.WATCHDOG_TRIPPED)
    assert emu.holding
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    assert not emu.watchdog_tripped
    assert host.ask(SetTargets(Q0)) == Ack(Command.SET_TARGETS)


def test_watchdog_stays_quiet_while_fed_and_while_disabled(host, emu):
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    for _ in range(8):
        time.sleep(0.04)
        assert host.ask(Heartbeat()) == Ack(Command.HEARTBEAT)
    assert not emu.watchdog_tripped
    assert host.ask(Disable()) == Ack(Command.DISABLE)
    time.sleep(0.15)
    assert not emu.watchdog_tripped and not emu.enabled


def test_stop_holds_until_enable(host, emu):
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    assert host.ask(SetTargets((1.5, 1.0, 0.0, 0.0))) == Ack(Command.SET_TARGETS)
    assert host.ask(Stop()) == Ack(Command.STOP)
    assert emu.holding and emu.stopped
    assert host.ask(SetTargets(Q0)) == Nack(Command.SET_TARGETS, NackReason.STOPPED)
    assert host.ask(ReadStatus()).stopped
    assert host.ask(Enable()) == Ack(Command.ENABLE)
    assert host.ask(SetTargets(Q0)) == Ack(Command.SET_TARGETS)


def test_injected_controller_fault_refuses_enable(host, emu):
    emu.inject_fault(FaultBit.EMERGENCY_STOP)
    assert host.ask(Enable()) == Nack(Command.ENABLE, NackReason.FAULT)
    status = host.ask(ReadStatus())
    assert status.faults == FaultBit.EMERGENCY_STOP and status.faulted
    emu.clear_faults()
    assert host.ask(Enable()) == Ack(Command.ENABLE)


def test_external_clock(motors):
    with MotorControllerEmulator(motors, external_clock=True) as e:
        h = RawHost(e.slave_path)
        try:
            assert h.ask(Enable()) == Ack(Command.ENABLE)
            assert h.ask(SetTargets((1.1, 1.0, 0.0, 0.0))) == Ack(Command.SET_TARGETS)
            time.sleep(0.05)
            enc = h.ask(ReadEncoders())
            assert enc.t_us == 0 and enc.q[0] == pytest.approx(1.0, abs=1e-4)  # not stepped
            for _ in range(300):
                e.step(0.001)
            enc = h.ask(ReadEncoders())
            assert enc.t == pytest.approx(0.3)
            assert enc.q[0] == pytest.approx(1.1, abs=0.005)
        finally:
            h.close()


def test_fault_injection_silent_and_nack(host, emu):
    emu.faults = FaultInjection(silent=True)
    host.send_bytes(encode_message(Enable(), 1))
    assert host.replies(0.05) == []
    assert emu.stats.ignored_frames == 1 and not emu.enabled
    emu.faults = FaultInjection(nack=NackReason.BUSY)
    assert host.ask(Enable()) == Nack(Command.ENABLE, NackReason.BUSY)
    assert not emu.enabled
    emu.faults = FaultInjection()
    assert host.ask(Enable()) == Ack(Command.ENABLE)


def test_fault_injection_corrupts_bytes(host, emu):
    emu.faults = FaultInjection(flip=0.05, direction="tx")
    answered = 0
    for _ in range(100):
        host.seq = (host.seq + 1) & 0xFF
        host.send_bytes(encode_message(ReadStatus(), host.seq))
        answered += len(host.replies(0.01))
    end = time.monotonic() + 0.5
    while emu.stats.requests["READ_STATUS"] < 100 and time.monotonic() < end:
        time.sleep(0.001)
    assert emu.stats.requests["READ_STATUS"] == 100       # requests arrive intact
    answered += len(host.replies(0.05, n=100))
    assert emu.stats.injected["tx_flip"] > 50
    assert 5 < answered < 95                               # about (1-0.05)^30 answered
    assert host.dec.errors > 0
    with pytest.raises(ParameterError):
        FaultInjection(drop=1.5)
    with pytest.raises(ParameterError):
        FaultInjection(direction="up")


def test_duck_typed_motors():
    calls = []

    class Fake:
        def command(self, q, qdot_ff):
            calls.append(("command", tuple(q), tuple(qdot_ff)))

        def hold(self):
            calls.append(("hold",))

        def step(self, dt):
            pass

        def encoders(self):
            return np.array([0.5, 0.5, 0.25, -0.25])

    with MotorControllerEmulator(Fake()) as e:
        h = RawHost(e.slave_path)
        try:
            h.ask(Enable())
            h.ask(SetTargets((1.0, 2.0, 3.0, 4.0), (0.5, 0.0, 0.0, 0.0)))
            assert h.ask(ReadEncoders()).q == (0.5, 0.5, 0.25, -0.25)
        finally:
            h.close()
    assert ("command", (1.0, 2.0, 3.0, 4.0), (0.5, 0.0, 0.0, 0.0)) in calls
    assert calls[0] == ("hold",)

"""The motor-controller driver end to end on a real pseudo-terminal against the emulator:
motion, rejections, bounded retries, hang-ups, the modem lines left alone, and the
controller's 100 ms watchdog, also with a host process killed by SIGKILL."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from planner.errors import CradleError, ParameterError
from runtime.drivers.motor_controller import (
    CommandRejected,
    ControllerUnavailable,
    EncoderReading,
    MotorControllerDriver,
)
from runtime.drivers.motor_protocol import NackReason
from runtime.emulators.motor_emulator import FaultInjection, MotorControllerEmulator
from runtime.sim.motors import ServoMotors

REPO = Path(__file__).resolve().parents[3]
Q0 = np.array([1.0, 1.0, 0.0, 0.0])
TARGET = np.array([1.2, 0.8, 1.0, -1.0])
ZERO = np.zeros(4)
TIMEOUT_S, RETRIES = 0.02, 3
"""The protocol's host timeout and retries (docs/protocol.md, section 6)."""
MARGIN_S = 0.05
"""Scheduling margin on top of the protocol's time bounds."""
FUNCTIONAL_TIMEOUT_S = 0.05
"""Reply timeout of the driver in the tests that are not about timing (a loaded test
machine must not turn a slow reply into a failure there)."""


def servo() -> ServoMotors:
    return ServoMotors(Q0, vmax=[1, 1, 5, 5], amax=[20, 20, 100, 100], lag_s=0.01,
                       counts=2 ** 16)


@pytest.fixture
def motors():
    return servo()


@pytest.fixture
def emu(motors):
    e = MotorControllerEmulator(motors, seed=3).start()
    yield e
    e.stop()


@pytest.fixture
def driver(emu):
    d = MotorControllerDriver(emu.slave_path, timeout_s=FUNCTIONAL_TIMEOUT_S, retries=RETRIES)
    yield d
    d.close()


def wait_for(cond, timeout: float, poll: float = 0.0005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll)
    return cond()


# ------------------------------------------------------------------------ normal use
def test_enable_set_targets_read_encoders_moves_the_motors(driver, motors):
    driver.enable()
    t0, q0 = driver.read_encoders()
    assert np.allclose(q0, Q0, atol=1e-4)
    errors, times = [], []
    for _ in range(30):                                     # 0.6 s of a 50 Hz loop
        driver.set_targets(TARGET, ZERO)
        r = driver.read_encoders()
        assert isinstance(r, EncoderReading) and r.q.shape == (4,)
        errors.append(float(np.max(np.abs(r.q - TARGET))))
        times.append(r.t)
        time.sleep(0.02)
    assert np.all(np.diff(times) > 0)                       # the controller's clock runs
    assert times[-1] - t0 == pytest.approx(0.6 + 30 * 0.001, abs=0.25)
    assert errors[-1] < 0.01 < errors[0]                    # moved towards the targets
    assert all(b <= a + 1e-3 for a, b in zip(errors, errors[1:]))
    status = driver.read_status()
    assert status.enabled and not status.watchdog_tripped and not status.holding
    assert status.watchdog_ms == 100
    driver.stop()
    assert driver.read_status().stopped
    driver.disable()
    assert not driver.read_status().enabled
    assert driver.stats.retries == 0 and driver.decoder.errors == 0


def test_feed_forward_reaches_the_motors(driver, motors):
    driver.enable()
    driver.set_targets(Q0, [0.1, -0.1, 1.0, 0.0])
    assert np.allclose(motors.qdot_ff, [0.1, -0.1, 1.0, 0.0], atol=1e-6)
    driver.heartbeat()


def test_accepts_an_unopened_serial_instance(emu):
    ser = serial.Serial()
    ser.port = emu.slave_path
    with MotorControllerDriver(ser, timeout_s=FUNCTIONAL_TIMEOUT_S) as d:
        assert ser.is_open
        d.enable()
        assert d.read_status().enabled
    assert not ser.is_open


def test_never_touches_the_modem_lines(emu):
    class Spy(serial.Serial):
        touched: list = []

        def _update_rts_state(self):
            self.touched.append("rts")
            super()._update_rts_state()

        def _update_dtr_state(self):
            self.touched.append("dtr")
            super()._update_dtr_state()

    ser = Spy(emu.slave_path)                   # pyserial's own open tries (and tolerates)
    Spy.touched.clear()
    d = MotorControllerDriver(ser, timeout_s=FUNCTIONAL_TIMEOUT_S)
    d.enable()
    d.set_targets(Q0, ZERO)
    d.read_encoders()
    d.read_status()
    d.stop()
    d.close()
    assert Spy.touched == []


# ------------------------------------------------------------------------ rejections
def test_final_nacks_raise_command_rejected_at_once(driver, emu):
    t = time.monotonic()
    with pytest.raises(CommandRejected) as e:
        driver.set_targets(TARGET, ZERO)
    assert time.monotonic() - t < driver.timeout_s
    assert e.value.reason == NackReason.NOT_ENABLED
    assert emu.stats.requests["SET_TARGETS"] == 1            # not retried
    assert isinstance(e.value, CradleError) and "enable" in e.value.one_line()
    driver.enable()
    with pytest.raises(CommandRejected) as e:
        driver.set_targets([5.0, 1.0, 0.0, 0.0], ZERO)
    assert e.value.reason == NackReason.OUT_OF_RANGE


def test_bad_arguments_are_refused_before_sending(driver, emu):
    for q in ([1, 2, 3], [np.nan, 0, 0, 0], [1e4, 0, 0, 0], "abcd"):
        with pytest.raises(ParameterError):
            driver.set_targets(q, ZERO)
    with pytest.raises(ParameterError):
        MotorControllerDriver(emu.slave_path, timeout_s=0)
    with pytest.raises(ParameterError):
        MotorControllerDriver(emu.slave_path, retries=-1)
    assert emu.stats.requests["SET_TARGETS"] == 0


# ------------------------------------------------------------------------ unavailable
@pytest.mark.parametrize("reason", [NackReason.BAD_CRC, NackReason.BUSY])
def test_transient_nacks_bounded_retries_then_unavailable(emu, reason):
    with MotorControllerDriver(emu.slave_path, timeout_s=TIMEOUT_S, retries=RETRIES) as d:
        d.enable()
        emu.faults = FaultInjection(nack=reason)
        t = time.monotonic()
        with pytest.raises(ControllerUnavailable) as e:
            d.set_targets(TARGET, ZERO)
        elapsed = time.monotonic() - t
        assert elapsed < (RETRIES + 1) * TIMEOUT_S + MARGIN_S
        assert e.value.attempts == RETRIES + 1 and reason.name in e.value.cause
        assert emu.stats.requests["SET_TARGETS"] == RETRIES + 1
        assert d.stats.nacks == RETRIES + 1 and d.stats.retries == RETRIES
        emu.faults = FaultInjection()                        # the line is back
        d.set_targets(TARGET, ZERO)


@pytest.mark.parametrize("timeout_s,retries", [(0.02, 3), (0.01, 0), (0.01, 5)])
def test_no_answer_bounded_retries_then_unavailable(emu, timeout_s, retries):
    d = MotorControllerDriver(emu.slave_path, timeout_s=timeout_s, retries=retries)
    try:
        emu.faults = FaultInjection(silent=True)
        t = time.monotonic()
        with pytest.raises(ControllerUnavailable) as e:
            d.read_encoders()
        elapsed = time.monotonic() - t
        bound = (retries + 1) * timeout_s
        assert bound <= elapsed < bound + MARGIN_S
        assert e.value.attempts == retries + 1 and "no answer" in e.value.cause
        assert wait_for(lambda: emu.stats.ignored_frames == retries + 1, 0.5)  # all arrived
        assert d.stats.timeouts == retries + 1
        emu.faults = FaultInjection()
        assert d.read_encoders().q.shape == (4,)
    finally:
        d.close()


def test_own_echo_is_not_taken_for_a_reply():
    ser = serial.serial_for_url("loop://", timeout=0.002)   # every request comes back
    d = MotorControllerDriver(ser, timeout_s=0.01, retries=1)
    with pytest.raises(ControllerUnavailable):
        d.enable()
    assert d.stats.stale_replies == 2
    d.close()


def test_noisy_line_is_survived_by_retries(emu, motors):
    """Both directions lose, double and flip 0.075 % of the bytes (about one attempt in
    thirty damaged): over 400 transactions every call succeeds thanks to the retries
    (four damaged attempts in a row: odds about 1e-6 a call)."""
    emu.faults = FaultInjection(drop=0.00025, duplicate=0.00025, flip=0.00025)
    d = MotorControllerDriver(emu.slave_path, timeout_s=TIMEOUT_S, retries=RETRIES)
    try:
        d.enable()
        for i in range(200):
            d.set_targets(Q0 + 0.001 * i, ZERO)
            d.read_encoders()
        assert d.stats.retries > 0
        assert emu.decoder.resyncs + d.decoder.resyncs > 0
        assert np.allclose(motors.q_cmd, Q0 + 0.199, atol=1e-6)
    finally:
        d.close()


def test_hung_up_port_raises_unavailable_without_retries(driver, emu):
    driver.enable()
    emu.stop()                                              # the master side closes
    for call in (driver.read_encoders, driver.heartbeat):
        t = time.monotonic()
        with pytest.raises(ControllerUnavailable):
            call()
        assert time.monotonic() - t < driver.timeout_s          # no waiting, no retries


def test_missing_port_is_unavailable(tmp_path):
    with pytest.raises(ControllerUnavailable):
        MotorControllerDriver(str(tmp_path / "ttyNONE"))


# ------------------------------------------------------------------------ watchdog
def settled(m: ServoMotors) -> bool:
    """At rest where the hold put them (the servo brakes past the hold point, comes back)."""
    return bool(np.all(np.abs(m.v) < 0.01) and np.all(np.abs(m.q - m.q_cmd) < 0.01))


WATCHDOG_MARGIN_S = 0.05
"""A trip must come 100 ms after the last valid command, within this scheduling margin."""


def test_watchdog_holds_the_motors_after_the_last_command(driver, emu, motors):
    driver.enable()
    far = np.array([1.6, 0.4, 5.0, -5.0])
    for _ in range(5):
        driver.set_targets(far, ZERO)
        time.sleep(0.02)
    t_last = time.monotonic()                               # the last ACK has arrived
    assert not motors.holding and np.any(np.abs(motors.v) > 0.1)     # moving
    assert wait_for(lambda: emu.watchdog_tripped, 0.5)
    assert emu.tripped_at - t_last < 0.1 + WATCHDOG_MARGIN_S
    assert 0.1 <= emu.tripped_at - emu.last_valid_at < 0.1 + WATCHDOG_MARGIN_S
    assert motors.holding
    assert wait_for(lambda: settled(motors), 1.0)    # decelerated, held
    q_held = driver.read_encoders().q
    assert np.all(np.abs(q_held - far) > 0.1)               # stopped short of the target
    with pytest.raises(CommandRejected) as e:
        driver.set_targets(far, ZERO)
    assert e.value.reason == NackReason.WATCHDOG_TRIPPED
    status = driver.read_status()
    assert status.watchdog_tripped and status.holding and status.watchdog_trips == 1
    assert np.allclose(driver.read_encoders().q, q_held, atol=1e-3)
    driver.enable()                                         # the documented way out
    driver.set_targets(far, ZERO)
    assert not emu.watchdog_tripped and not motors.holding


HOST_SCRIPT = r"""
import sys, time
from runtime.drivers.motor_controller import MotorControllerDriver
d = MotorControllerDriver(sys.argv[1], timeout_s=0.05, retries=3)
d.enable()
n = 0
while True:
    d.set_targets([1.6, 0.4, 5.0, -5.0], [0.0, 0.0, 0.0, 0.0])
    n += 1
    if n == 10:
        print("READY", flush=True)
    time.sleep(0.02)
"""


def test_watchdog_after_the_host_process_is_killed(emu, motors):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", HOST_SCRIPT, emu.slave_path], cwd=REPO,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 10.0)
        assert ready, "the host script did not start"
        assert proc.stdout.readline().strip() == b"READY", proc.stderr.read()
        time.sleep(0.05)
        assert emu.enabled and not emu.holding and not emu.watchdog_tripped
        assert np.any(np.abs(motors.v) > 0.1)               # moving under the host's commands
        os.kill(proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        assert wait_for(lambda: emu.watchdog_tripped, 0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert 0.1 <= emu.tripped_at - emu.last_valid_at < 0.1 + WATCHDOG_MARGIN_S
    assert emu.tripped_at - t_kill < 0.1 + WATCHDOG_MARGIN_S
    assert motors.holding
    assert wait_for(lambda: settled(motors), 1.0)
    # a new host finds the controller holding, tripped, and must enable again
    with MotorControllerDriver(emu.slave_path, timeout_s=FUNCTIONAL_TIMEOUT_S) as d:
        status = d.read_status()
        assert status.enabled and status.watchdog_tripped and status.holding
        with pytest.raises(CommandRejected):
            d.set_targets(Q0, ZERO)
        d.enable()
        d.set_targets(Q0, ZERO)


def test_a_second_driver_on_the_same_port_is_refused(driver, emu):
    """One program at a time on a controller (:mod:`runtime.drivers.port_lock`): a second
    driver's open is refused, naming why, before it sends a byte; once the first closes,
    the port opens again."""
    with pytest.raises(ControllerUnavailable, match="another program has it open"):
        MotorControllerDriver(emu.slave_path, timeout_s=FUNCTIONAL_TIMEOUT_S)
    driver.read_status()                     # the first one is undisturbed
    driver.close()
    with MotorControllerDriver(emu.slave_path, timeout_s=FUNCTIONAL_TIMEOUT_S) as d:
        assert d.read_status() is not None

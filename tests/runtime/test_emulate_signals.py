"""``cradle emulate`` and its signals, through the real processes: SIGINT and SIGTERM are
the operator's stop in the emulator's terms (runtime.emulate): the emulated controller
stops the motors within their limits and holds (STOPPED), the emulator serves on until
they are at rest, reports the stop in its final JSON line and exits 5 if they were moving,
0 if they were at rest; a second signal during the stop does not cut it short. SIGHUP (its
terminal closed) is the same stop, also when the terminal can no longer be written."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest

from planner.constraints import JointBox
from planner.params import Limits
from runtime.drivers.motor_controller import (
    CommandRejected,
    MotorControllerDriver,
    MotorControllerError,
)
from runtime.drivers.motor_protocol import NackReason, StateFlag
from runtime.emulate import EXIT_STOPPED, REST_SPEED
from runtime.sim.motors import SERVO_GAIN
from runtime.sim.scenario import Scenario
from runtime.sim.virtual_bed import MOTOR_LIMIT_FACTOR

from bed_processes import kill_quietly, start_emulate, stop_emulate


def _final(out: str) -> dict:
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, out
    return json.loads(lines[-1])


def test_signal_at_rest_is_a_clean_end():
    """Nothing moving: SIGTERM ends the emulator with exit 0; the final line says the
    operator's stop found the motors at rest."""
    proc, _, _ = start_emulate()
    try:
        code, dt, out, err = stop_emulate(proc, signal.SIGTERM)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    stop = _final(out)["operator_stop"]
    assert stop["reason"] == "operator stop (SIGTERM)"
    assert stop["moving"] is False and stop["at_rest"] is True
    assert stop["speed_at_stop_rad_s"] <= REST_SPEED
    assert "operator stop (SIGTERM)" in err and "motors at rest" in err
    assert dt < 5.0


def _speed(mot, dt: float = 0.02) -> float:
    """The largest joint speed from two encoder readings ``dt`` apart [rad/s]."""
    a = mot.read_encoders()
    time.sleep(dt)
    b = mot.read_encoders()
    return float(np.max(np.abs(np.asarray(b.q) - np.asarray(a.q)))) / max(b.t - a.t, 1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("signals", [(signal.SIGTERM,), (signal.SIGINT, signal.SIGINT),
                                     (signal.SIGHUP,)],
                         ids=["sigterm", "two_sigints", "sighup"])
def test_signal_mid_motion_stops_the_motors_within_their_limits(signals):
    """A host (the real driver) drives arm 1 towards a target 0.3 rad away through
    ``cradle emulate``; once it moves at 0.2 rad/s or more the emulator gets SIGTERM (or two SIGINTs 20 ms
    apart): the controller stops the motors from the speed they had, refuses the host's
    further targets (STOPPED), keeps answering until they are at rest within what the
    servo's limits imply, and exits 5 with the stop in its final line."""
    proc, _, motors = start_emulate()
    rejected, stopped_seen = None, False
    try:
        with MotorControllerDriver(motors) as mot:
            q0 = np.asarray(mot.read_encoders().q)
            mot.enable()
            target = q0 + np.array([0.3, 0.0, 0.0, 0.0])
            end = time.monotonic() + 10.0
            while time.monotonic() < end:          # until it moves (the watchdog fed)
                mot.set_targets(target, np.zeros(4))
                if _speed(mot) > 0.2:              # half the motor's speed limit
                    break
            else:
                raise AssertionError("arm 1 did not start moving")
            for k, sig in enumerate(signals):
                if k:
                    time.sleep(0.02)
                proc.send_signal(sig)
            while proc.poll() is None:             # the host goes on until the line ends
                try:
                    if StateFlag(mot.read_status().state) & StateFlag.STOPPED:
                        stopped_seen = True
                        if rejected is None:
                            try:
                                mot.set_targets(target, np.zeros(4))
                                rejected = "accepted"
                            except CommandRejected as exc:
                                rejected = exc.reason
                except MotorControllerError:
                    break
                time.sleep(0.01)
        out, err = proc.communicate(timeout=15.0)
    finally:
        kill_quietly(proc)
    name = signal.Signals(signals[0]).name
    final = _final(out)
    stop = final["operator_stop"]
    print(f"\nemulate {'+'.join(signal.Signals(s).name for s in signals)} mid-motion: joints "
          f"at {stop['speed_at_stop_rad_s']:.3f} rad/s, at rest after "
          f"{stop['rest_after_s']:.2f} s, peak travel "
          f"{np.degrees(stop['peak_travel_rad']).round(3).tolist()} deg, at rest "
          f"{np.degrees(stop['travel_rad']).round(3).tolist()} deg; exit {proc.returncode}")
    assert proc.returncode == EXIT_STOPPED, err
    assert stop["reason"] == f"operator stop ({name})"
    assert f"operator stop ({name})" in err and "at rest after" in err
    assert stop["moving"] is True and stop["at_rest"] is True
    assert stop["speed_at_stop_rad_s"] > 0.15
    assert stopped_seen and final["stopped"]["stopped"] is True   # STOPPED, seen by the host
    assert rejected == NackReason.STOPPED                  # its targets refused
    # the largest excursion after the stop: at most the lag's and the position loop's share
    # at the speed of the stop, plus the braking distance at the motors' acceleration limit
    amax = MOTOR_LIMIT_FACTOR * JointBox(Limits()).amax
    v0 = stop["speed_at_stop_rad_s"]
    bound = v0 * (Scenario().motor_lag_s + 1.0 / SERVO_GAIN) + v0 ** 2 / (2 * amax) + 1e-3
    peak = np.asarray(stop["peak_travel_rad"])
    assert np.all(peak <= bound), (peak, bound)
    assert np.all(np.asarray(stop["travel_rad"]) <= peak + 1e-9)
    assert peak[0] > 0.0 and np.all(peak[1:] < 1e-3)       # arm 1 ran on a little, no other
    assert stop["rest_after_s"] < 2.0


def test_a_closed_terminal_is_the_operators_stop_and_nohup_keeps_running():
    """SIGHUP with the emulator's stderr gone (its terminal closed: every write fails): the
    operator's stop all the same, the final line on stdout, exit 0 at rest (before, SIGHUP
    ended the emulator at once, no final line, exit -1). Started with SIGHUP ignored
    (``nohup``), a SIGHUP changes nothing: it serves on until SIGTERM."""
    import subprocess

    from bed_processes import CRADLE, read_line

    proc, _, _ = start_emulate()
    try:
        proc.stderr.close()                      # the terminal is gone: writes fail (EPIPE)
        proc.send_signal(signal.SIGHUP)
        out, _ = proc.communicate(timeout=10.0)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 0
    stop = _final(out)["operator_stop"]
    assert stop["reason"] == "operator stop (SIGHUP)" and stop["at_rest"] is True

    proc = subprocess.Popen([CRADLE, "emulate"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    try:
        read_line(proc, 15.0)
        proc.send_signal(signal.SIGHUP)
        time.sleep(0.5)
        assert proc.poll() is None               # still serving
        code, _, out, err = stop_emulate(proc, signal.SIGTERM)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    assert _final(out)["operator_stop"]["reason"] == "operator stop (SIGTERM)"

"""The emulated bed (runtime.emulate): the virtual bed's physics in real time behind the
tracker's and the motor controller's protocols on pseudo-terminals, read here with the
real drivers; and ``cradle emulate`` as a process (first line, SIGTERM / SIGINT)."""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest

from planner import planfile
from planner.params import Bed, Limits, Patient
from planner.planfile import plan_objects
from planner.tasks import Task, task_spec
from runtime.drivers.bird_calibration import INCH
from runtime.drivers.flock_of_birds import FlockOfBirdsDriver, TrackerLost
from runtime.drivers.motor_controller import ControllerUnavailable, MotorControllerDriver
from runtime.emulate import BedEmulator, default_start
from runtime.sim.scenario import Disturbance, Scenario

from bed_processes import final_state, kill_quietly, start_emulate, stop_emulate

POS_TOL = 36 / 8192 * INCH        # one step of the tracker's position word [m]
PHI_TOL = math.radians(180 / 8192)


def sensor(p, b):
    """Sensor pose of pose ``p`` with the sensor at body point (0, b)."""
    return p[0] - math.sin(p[2]) * b, p[1] + math.cos(p[2]) * b, p[2]


def test_default_start_is_the_default_turns_start():
    spec = task_spec(Task("turn"), Patient(), Bed(), Limits())
    assert np.array_equal(default_start(), spec.p_start)


def test_emulator_serves_the_hanging_patient_and_moves(model, forward):
    """Drivers on both ptys: the tracker reports the start pose (bed frame), the encoders
    the joints of the start; an enabled controller moves the motors in real time, and the
    body follows (the forward model); the scenario clock starts at ENABLE."""
    p0 = default_start()
    with BedEmulator(model=model, forward=forward) as emu:
        assert emu.time == 0.0
        with FlockOfBirdsDriver(emu.tracker_path) as trk, \
                MotorControllerDriver(emu.motors_path) as mot:
            s = trk.point()
            x, y, phi = sensor(p0, Patient().b)
            assert abs(s.x - x) <= POS_TOL and abs(s.y - y) <= POS_TOL
            assert abs(s.phi - phi) <= PHI_TOL
            q0 = mot.read_encoders().q
            assert np.allclose(q0, emu.plant.motors.q, atol=2 * np.pi / 16384)
            mot.enable()
            target = q0 + np.array([0.02, 0.0, 0.0, 0.0])
            t_end = time.monotonic() + 0.6
            while time.monotonic() < t_end:       # keep the watchdog fed
                mot.set_targets(target, np.zeros(4))
                time.sleep(0.02)
            assert emu.time > 0.5
            q1 = mot.read_encoders().q
            assert abs(q1[0] - target[0]) < 1e-3
            mot.stop()
            p1 = emu.p_true
            assert not np.allclose(p1, p0, atol=1e-5)   # the arm moved the body
            s1 = trk.point()
            x1, y1, _ = sensor(p1, Patient().b)
            assert abs(s1.x - x1) < 2 * POS_TOL and abs(s1.y - y1) < 2 * POS_TOL
        snap = emu.snapshot()
    assert snap["physics_errors"] == 0 and snap["physics_steps"] > 50
    assert snap["watchdog_trips"] == 0 and snap["stopped"]


def test_emulator_tracker_noise(model, forward):
    """The tracker adds the scenario's noise to every record."""
    sc = Scenario(tracker_noise_pos_m=0.002, tracker_latency_s=0.05, seed=3)
    with BedEmulator(sc, model=model, forward=forward) as emu:
        with FlockOfBirdsDriver(emu.tracker_path) as trk:
            xs = [trk.point().x for _ in range(40)]
    assert 0.001 < float(np.std(xs)) < 0.004       # 2 mm noise, quantised at 0.11 mm


def test_emulator_disturbance_moves_the_body(model, forward):
    """A disturbance in force from t = 0 (the scenario's clock) rolls the patient while
    the motors hold; the body settles on it in real time."""
    sc = Scenario(disturbances=(Disturbance("com_shift", t_start=0.0, shift_m=0.01),))
    p0 = default_start()
    with BedEmulator(sc, model=model, forward=forward) as emu:
        time.sleep(0.3)
        p = emu.p_true
        q = emu.plant.motors.q.copy()
    assert abs(p[2] - p0[2]) > 1e-3
    assert np.allclose(q, emu.plant.motors.q_cmd)   # the motors did not move


def test_cradle_emulate_first_line_and_sigterm(tmp_path):
    proc, tracker, motors = start_emulate()
    try:
        assert tracker.startswith("/dev/pts/") and motors.startswith("/dev/pts/")
        assert os.path.exists(tracker) and os.path.exists(motors) and tracker != motors
        with MotorControllerDriver(motors) as mot:
            assert mot.read_encoders().q.shape == (4,)
        code, dt, out, err = stop_emulate(proc, signal.SIGTERM)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    assert dt < 5.0
    assert "Traceback" not in err
    state = final_state(out)
    assert state["requests"]["READ_ENCODERS"] == 1 and not state["enabled"]


def test_cradle_emulate_plan_option_and_sigint(turn_plan_file):
    """--plan: the patient hangs at the plan's start; SIGINT ends it with exit 0 too."""
    doc = planfile.load(turn_plan_file)
    patient = plan_objects(doc)[0]
    p0 = np.asarray(doc["samples"]["p"][0], float)
    proc, tracker, _ = start_emulate("--plan", str(turn_plan_file))
    try:
        with FlockOfBirdsDriver(tracker) as trk:
            s = trk.point()
        x, y, phi = sensor(p0, patient.b)
        assert abs(s.x - x) <= POS_TOL and abs(s.y - y) <= POS_TOL
        assert abs(s.phi - phi) <= PHI_TOL
        code, _, out, err = stop_emulate(proc, signal.SIGINT)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    assert np.allclose(final_state(out)["p_true"], p0, atol=1e-6)


def test_cradle_emulate_fault_signals():
    """SIGUSR1 pulls the tracker's cable (the driver's next read: TrackerLost), SIGUSR2
    silences the controller (ControllerUnavailable after the retries); it still ends on
    SIGTERM with exit 0."""
    proc, tracker, motors = start_emulate()
    try:
        with FlockOfBirdsDriver(tracker) as trk, MotorControllerDriver(motors) as mot:
            trk.point()
            mot.read_encoders()
            proc.send_signal(signal.SIGUSR1)
            with pytest.raises(TrackerLost):
                end = time.monotonic() + 2.0
                while time.monotonic() < end:
                    trk.read_latest()
                    time.sleep(0.01)
            mot.read_encoders()                        # the controller still answers
            proc.send_signal(signal.SIGUSR2)
            with pytest.raises(ControllerUnavailable):
                end = time.monotonic() + 2.0
                while time.monotonic() < end:
                    mot.read_encoders()
                    time.sleep(0.01)
        code, _, out, err = stop_emulate(proc)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    assert "tracker fault injected" in err and "controller fault injected" in err
    assert final_state(out)["requests"]["READ_ENCODERS"] >= 2 + 4


@pytest.mark.parametrize("text, word", [("[patient]\nheight_factor = 1.1\n", "height_factor")])
def test_cradle_emulate_bad_scenario_is_one_line(tmp_path, text, word):
    import subprocess

    from bed_processes import CRADLE

    sc = tmp_path / "sc.toml"
    sc.write_text(text)
    p = subprocess.run([CRADLE, "emulate", "--scenario", str(sc)], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and word in p.stderr and "Traceback" not in p.stderr

"""The virtual bed: servo motors, quantised encoders, the tracker's rate, latency and
noise, disturbances acting on the true pose, and the slip of a too-slippery sheet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.constraints import JointBox
from planner.planfile import plan_objects
from runtime.interface import TrackerSample, chest_to_centre
from runtime.sim.motors import ServoMotors
from runtime.sim.scenario import Disturbance, Scenario
from runtime.sim.tracker import SimTracker
from runtime.sim.virtual_bed import MOTOR_LIMIT_FACTOR, VirtualBed

VMAX = np.array([0.35, 0.35, 3.0, 3.0])
AMAX = np.array([0.7, 0.7, 6.0, 6.0])


def _bed(plan_doc, sim_model, sim_forward, scenario=None, p_start=None):
    patient, _, limits = plan_objects(plan_doc)
    start = np.asarray(plan_doc["samples"]["p"][0], float) if p_start is None else p_start
    return VirtualBed(sim_model, patient, limits, scenario or Scenario(), start,
                      forward=sim_forward)


# ------------------------------------------------------------------ motors and encoders
def test_servo_reaches_the_command_within_its_limits():
    m = ServoMotors(np.zeros(4), VMAX, AMAX, lag_s=0.03, counts=16384)
    target = np.array([0.5, -0.3, 4.0, -2.0])
    m.command(target, np.zeros(4))
    q_prev, v_prev = m.q.copy(), m.v.copy()
    peak_v = np.zeros(4)
    for _ in range(6000):                      # 6 s at 1 ms
        m.step(0.001)
        v = (m.q - q_prev) / 0.001
        assert np.all(np.abs(m.v) <= VMAX + 1e-12)
        assert np.all(np.abs(m.v - v_prev) <= AMAX * 0.001 + 1e-12)
        peak_v = np.maximum(peak_v, np.abs(v))
        q_prev, v_prev = m.q.copy(), m.v.copy()
    assert np.allclose(m.q, target, atol=1e-4)
    assert np.all(np.abs(m.v) < 1e-3)
    # the long moves ran at the speed limit
    assert np.allclose(peak_v, VMAX, rtol=1e-3)


def test_servo_follows_a_ramp_with_feed_forward():
    m = ServoMotors(np.zeros(4), VMAX, AMAX, lag_s=0.03, counts=16384)
    rate = 0.5 * VMAX
    for k in range(1, 2001):
        t = 0.001 * k
        m.command(rate * t, rate)
        m.step(0.001)
    assert np.allclose(m.v, rate, rtol=1e-3)
    assert np.all(np.abs(m.q - rate * 2.0) < 0.05 * rate)


def test_hold_keeps_the_joints_where_they_are():
    m = ServoMotors(np.zeros(4), VMAX, AMAX, lag_s=0.03, counts=16384)
    m.command(np.full(4, 0.2), np.zeros(4))
    for _ in range(3000):
        m.step(0.001)
    m.hold()
    assert m.holding and np.array_equal(m.q_cmd, m.q) and np.array_equal(m.qdot_ff, np.zeros(4))
    q = m.q.copy()
    for _ in range(1000):
        m.step(0.001)
    assert np.allclose(m.q, q, atol=1e-9)
    m.command(np.zeros(4), np.zeros(4))
    assert not m.holding


@pytest.mark.parametrize("lag", [0.03, 0.0005])
def test_advance_is_step_repeated_bitwise(lag):
    """``advance(dt, n)`` (per motor, in floats) is ``n`` calls of ``step(dt)``: the same
    joints and rates to the last bit, on seeded random commands that saturate the speed
    and acceleration limits and that do not."""
    rng = np.random.default_rng(17)
    a = ServoMotors(rng.normal(size=4), VMAX, AMAX, lag_s=lag, counts=16384)
    b = ServoMotors(a.q, VMAX, AMAX, lag_s=lag, counts=16384)
    for k in range(300):
        q_cmd = a.q + rng.normal(scale=0.5 if k % 3 else 0.002, size=4)
        ff = rng.normal(scale=0.3, size=4)
        a.command(q_cmd, ff)
        b.command(q_cmd, ff)
        n = int(rng.integers(0, 12))
        a.advance(0.001, n)
        for _ in range(n):
            b.step(0.001)
        assert np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v)
        if k % 50 == 0:
            a.hold()
            b.hold()


@pytest.mark.parametrize("counts", [16384, 4096, 360])
def test_encoders_are_quantised(counts):
    m = ServoMotors(np.array([0.1234567, -2.3456789, 10.111111, -7.777777]), VMAX, AMAX,
                    lag_s=0.03, counts=counts)
    res = 2 * math.pi / counts
    assert m.resolution == pytest.approx(res)
    rng = np.random.default_rng(1)
    for _ in range(50):
        m.q = rng.uniform(-20, 20, 4)
        enc = m.encoders()
        ticks = enc / res
        assert np.allclose(ticks, np.round(ticks), atol=1e-6)
        assert np.all(np.abs(enc - m.q) <= res / 2 + 1e-12)


def test_virtual_bed_starts_at_rest_where_the_plan_starts(plan_doc, sim_model, sim_forward):
    bed = _bed(plan_doc, sim_model, sim_forward)
    p0 = np.asarray(plan_doc["samples"]["p"][0], float)
    assert bed.now() == 0.0
    assert np.allclose(bed.p_true, p0, atol=1e-12)
    assert bed.slip_total == 0.0
    enc = bed.read_encoders()
    assert enc.t == 0.0
    res = bed.motors.resolution
    assert np.all(np.abs(enc.q - bed.motors.q) <= res / 2 + 1e-12)
    # the motors' own limits are above the planning limits (headroom for the servo)
    vmax, amax = JointBox(plan_objects(plan_doc)[2]).vmax, JointBox(plan_objects(plan_doc)[2]).amax
    assert np.allclose(bed.motors.vmax, MOTOR_LIMIT_FACTOR * vmax)
    assert np.allclose(bed.motors.amax, MOTOR_LIMIT_FACTOR * amax)
    # no tracker record before its latency has passed
    assert bed.read_tracker() is None


def test_virtual_bed_servo_reaches_a_command_at_its_speed_limit(plan_doc, sim_model,
                                                                sim_forward):
    bed = _bed(plan_doc, sim_model, sim_forward)
    q0 = bed.motors.q.copy()
    target = q0 + np.array([0.0, 0.0, 0.4, -0.4])   # wind the rollers (the arms stay)
    bed.command(target, np.zeros(4))
    peak = np.zeros(4)
    q_prev = q0.copy()
    for k in range(1, 301):   # 3 s (the servo overshoots a step and rings before it settles)
        bed.wait_until(0.01 * k)
        peak = np.maximum(peak, np.abs(bed.motors.q - q_prev) / 0.01)
        q_prev = bed.motors.q.copy()
    assert bed.now() == pytest.approx(3.0)
    assert np.allclose(bed.motors.q, target, atol=1e-4)
    assert np.all(peak <= bed.motors.vmax + 1e-9)


# ------------------------------------------------------------------ tracker
def test_tracker_rate_and_latency(plan_doc, sim_model, sim_forward):
    rate, latency = 40.0, 0.03
    bed = _bed(plan_doc, sim_model, sim_forward,
               Scenario(tracker_rate_hz=rate, tracker_latency_s=latency))
    seen = []
    for k in range(1, 201):                  # 2 s at the control rate
        bed.wait_until(0.01 * k)
        rec = bed.read_tracker()
        if rec is None:
            assert bed.now() < latency + 1e-9
            continue
        age = bed.now() - rec.t
        assert age >= latency - 1e-9                    # never fresher than the latency
        assert age <= latency + 1 / rate + 0.01 + 1e-9  # and at most one period staler
        seen.append(rec.t)
    times = np.unique(seen)
    assert times[0] == 0.0
    assert np.allclose(np.diff(times), 1 / rate, atol=1e-9)
    assert len(times) == pytest.approx((2.0 - latency) * rate + 1, abs=1)


def test_dead_tracker_delivers_nothing_new(plan_doc, sim_model, sim_forward):
    bed = _bed(plan_doc, sim_model, sim_forward)
    bed.wait_until(0.5)
    last = bed.read_tracker()
    bed.tracker.alive = False
    for k in range(1, 31):
        bed.wait_until(0.5 + 0.01 * k)
    # what was already in flight arrives, then nothing
    assert bed.read_tracker().t <= last.t + bed.scenario.tracker_latency_s + 1e-9
    assert bed.now() - bed.read_tracker().t > 0.2


def test_tracker_noise_has_the_configured_spread():
    rng = np.random.default_rng(3)
    tr = SimTracker(100.0, 0.0, noise_pos_m=5e-4, noise_phi=math.radians(0.1),
                    mount=(0.0, 0.11), rng=rng)
    p = np.array([0.01, 0.13, 0.2, 1.5])
    x0, y0, phi0 = tr.sensor_pose(p)
    xs, ys, ph = [], [], []
    for k in range(2000):
        tr.update(0.01 * k, p)
        xs.append(tr.latest.x)
        ys.append(tr.latest.y)
        ph.append(tr.latest.phi)
    assert np.mean(xs) == pytest.approx(x0, abs=1e-4)
    assert np.std(xs) == pytest.approx(5e-4, rel=0.1)
    assert np.std(ys) == pytest.approx(5e-4, rel=0.1)
    assert np.std(ph) == pytest.approx(math.radians(0.1), rel=0.1)
    assert np.mean(ph) == pytest.approx(phi0, abs=2e-4)


def test_tracker_sees_the_chest_and_the_executor_recovers_the_centre():
    tr = SimTracker(50.0, 0.0, 0.0, 0.0, mount=(0.02, 0.11), rng=np.random.default_rng(0))
    p = np.array([0.03, 0.14, 0.4, 1.2])
    tr.update(0.0, p)
    rec = tr.latest
    assert isinstance(rec, TrackerSample) and rec.phi == p[2]
    # the sensor is not the centre ...
    assert math.hypot(rec.x - p[0], rec.y - p[1]) == pytest.approx(math.hypot(0.02, 0.11))
    # ... and the executor's conversion gives the centre back
    assert np.allclose(chest_to_centre(rec, (0.02, 0.11)), p[:3], atol=1e-15)


# ------------------------------------------------------------------ disturbances, slip
def _still(bed, t_end):
    for k in range(1, int(round(t_end / 0.01)) + 1):
        bed.wait_until(0.01 * k)


def test_com_shift_moves_the_true_pose(plan_doc, sim_model, sim_forward):
    calm = _bed(plan_doc, sim_model, sim_forward)
    shifted = _bed(plan_doc, sim_model, sim_forward, Scenario(
        disturbances=(Disturbance("com_shift", t_start=0.1, shift_m=0.01),)))
    p0 = calm.p_true.copy()
    q0 = shifted.motors.q.copy()
    _still(calm, 0.5)
    _still(shifted, 0.5)
    assert np.allclose(calm.p_true, p0, atol=1e-9)     # nothing acts: nothing moves
    # the joints did not move; the body rolled on the sheet (measured: 11 mm, -3.5 deg)
    assert np.array_equal(shifted.motors.q, q0)
    d = shifted.p_true - p0
    assert math.hypot(d[0], d[1]) > 5e-3
    assert abs(d[2]) > math.radians(1.0)
    assert shifted.slip_total == 0.0
    # it stays: a persistent shift
    before = shifted.p_true.copy()
    for k in range(1, 21):
        shifted.wait_until(0.5 + 0.01 * k)
    assert np.allclose(shifted.p_true, before, atol=1e-9)


def test_moment_pulse_moves_the_pose_only_while_it_acts(plan_doc, sim_model, sim_forward):
    bed = _bed(plan_doc, sim_model, sim_forward, Scenario(
        disturbances=(Disturbance("moment_pulse", t_start=0.1, duration=0.2, moment_nm=8.0),)))
    p0 = bed.p_true.copy()
    _still(bed, 0.2)
    assert abs(bed.p_true[2] - p0[2]) > math.radians(0.5)
    t_end = bed.now()
    for k in range(1, 31):
        bed.wait_until(t_end + 0.01 * k)
    assert np.allclose(bed.p_true, p0, atol=1e-7)


def test_too_slippery_sheet_slips(plan_doc, sim_model, sim_forward):
    """Driving the plan's joints on a sheet with 0.3 of the planned friction: the bed
    reports slip; the same drive on the planned friction does not slip."""
    s = plan_doc["samples"]
    slippery = _bed(plan_doc, sim_model, sim_forward, Scenario(mu_factor=0.3))
    q_off = slippery.motors.q - s["q"][0]
    k_slip = None
    for k in range(1, len(s["t"])):
        slippery.command(s["q"][k] + q_off, s["qdot"][k])
        slippery.wait_until(s["t"][k])
        if slippery.slip_total > 0:
            k_slip = k
            break
    assert k_slip is not None, "no slip on the whole plan"
    assert slippery.slip_total > 0 and slippery.max_step_slip > 0
    assert slippery.margin_true == 0.0          # slipping: the true margin is used up
    nominal = _bed(plan_doc, sim_model, sim_forward)
    for k in range(1, k_slip + 1):
        nominal.command(s["q"][k] + q_off, s["qdot"][k])
        nominal.wait_until(s["t"][k])
    assert nominal.slip_total == 0.0 and nominal.margin_true > 0.0


def test_a_push_the_model_cannot_follow_is_a_fault_and_a_controlled_stop(turn_plan_file,
                                                                          tmp_path):
    """A 60 N m moment pulse at t = 1 s on the default turn: the simulated body finds no
    equilibrium (the quasi-static model cannot follow it). The virtual bed reports it as its
    fault, the executor stops (exit 5, the reason named), also when the JSON's reader
    leaves the pipe early (``| true``: before, every command then exited 0). Before, the
    solver's error ended the run with exit 1 (undocumented) and advice about the start."""
    import subprocess
    import sys
    from pathlib import Path

    scenario = tmp_path / "push.toml"
    scenario.write_text('[[disturbance]]\nkind = "moment_pulse"\nt_start = 1.0\n'
                        'duration = 1.0\nmoment_nm = 60.0\n')
    from runtime.recorder import read_log

    cradle = str(Path(sys.executable).with_name("cradle"))
    log = tmp_path / "run.jsonl"
    cmd = [cradle, "execute", str(turn_plan_file), "--scenario", str(scenario), "--log",
           str(log), "--json"]
    p = subprocess.run(["bash", "-c", " ".join(cmd) + " | head -1; exit ${PIPESTATUS[0]}"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 5, p.stderr
    assert p.stdout.strip() == "{" and "Traceback" not in p.stderr
    last = read_log(log)[-1]
    assert last["state"] == "stopping" and last["halt_reason"].startswith(
        "virtual bed fault: the simulated body found no equilibrium at t = 1.0")

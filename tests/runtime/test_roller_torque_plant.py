"""The virtual bed's roller torque measurement (issue 9, item 2): the true torques are the
planner's ``motor_torques`` roller rows (checked against the force balance by hand), the
sensor model (gain error drawn once from the seed, drive friction, noise) and its scenario
keys, and the torques served by the emulated controller to ``SerialBed.read_encoders``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import ParameterError
from planner.params import GRAVITY
from planner.planfile import plan_objects
from runtime.emulate import BedEmulator
from runtime.serial_bed import SerialBed
from runtime.sim.scenario import Scenario
from runtime.sim.virtual_bed import VirtualBed

QUIET = dict(torque_gain_error=0.0, torque_noise_nm=0.0, drive_friction_nm=0.0,
             drive_viscous_nms=0.0)


def _bed(plan_doc, sim_model, sim_forward, scenario=None):
    patient, _, limits = plan_objects(plan_doc)
    start = np.asarray(plan_doc["samples"]["p"][0], float)
    return VirtualBed(sim_model, patient, limits, scenario or Scenario(), start,
                      forward=sim_forward)


def test_true_roller_torques_are_tension_times_radius(plan_doc, sim_model, sim_forward):
    vb = _bed(plan_doc, sim_model, sim_forward, Scenario(mass_factor=1.2))
    a = vb.p_true[3]
    b1, b2 = vb.beta1, vb.beta1 - a
    m = vb.patient.mass
    T1 = m * GRAVITY * math.cos(b2) / math.sin(a)      # (2.1)-(2.4) by hand
    T2 = -m * GRAVITY * math.cos(b1) / math.sin(a)
    bed = sim_model.bed
    assert vb.roller_torque_true == pytest.approx([T1 * bed.roller1, T2 * bed.roller2], rel=1e-9)
    assert vb.log_ratio_true == pytest.approx(math.log(T1 / T2), abs=1e-9)


def test_quiet_sensor_reads_the_truth_and_moves_with_the_pose(plan_doc, sim_model, sim_forward):
    vb = _bed(plan_doc, sim_model, sim_forward, Scenario(**QUIET))
    e = vb.read_encoders()
    assert e.tau == pytest.approx(vb.roller_torque_true, abs=1e-12)
    q = vb.motors.q.copy()
    q[0] += 0.05                                       # tilt the body: the tensions part
    vb.motors.command(q, np.zeros(4))
    vb.wait_until(1.0)
    assert abs(vb.log_ratio_true) > 0.01
    assert vb.read_encoders().tau == pytest.approx(vb.roller_torque_true, abs=1e-12)


def test_gain_error_is_drawn_once_from_the_seed(plan_doc, sim_model, sim_forward):
    gains = [_bed(plan_doc, sim_model, sim_forward, Scenario(seed=s)).torque_sensor.gain
             for s in (1, 1, 2)]
    assert np.array_equal(gains[0], gains[1]) and not np.array_equal(gains[0], gains[2])
    many = np.array([_bed(plan_doc, sim_model, sim_forward,
                          Scenario(seed=s, torque_gain_error=0.1)).torque_sensor.gain
                     for s in range(20)])
    assert np.all(np.abs(many - 1) <= 0.1) and np.ptp(many) > 0.08


def test_the_torque_sensor_leaves_the_other_random_sequences_alone(plan_doc, sim_model,
                                                                    sim_forward):
    """Its own generator: the tracker's noise of a seeded run is what it was."""
    a = _bed(plan_doc, sim_model, sim_forward, Scenario.demo())
    b = _bed(plan_doc, sim_model, sim_forward, Scenario.demo())
    for _ in range(5):
        a.read_encoders()                               # draws torque noise only
    a.wait_until(0.5)
    b.wait_until(0.5)
    assert a.read_tracker() == b.read_tracker()


def test_noise_and_friction_of_the_readings(plan_doc, sim_model, sim_forward):
    sc = Scenario(torque_gain_error=0.0, torque_noise_nm=0.5, drive_friction_nm=0.3,
                  drive_viscous_nms=0.05)
    vb = _bed(plan_doc, sim_model, sim_forward, sc)
    r = np.array([vb.read_encoders().tau for _ in range(4000)])
    assert np.std(r, axis=0) == pytest.approx([0.5, 0.5], rel=0.05)
    assert r.mean(axis=0) == pytest.approx(vb.roller_torque_true, abs=0.03)   # at rest
    vb.motors.v[2:4] = [1.0, 1.0]        # roller 1 winds, roller 2 unwinds, 1 rad/s
    r = np.array([vb.read_encoders().tau for _ in range(4000)])
    f = 0.3 + 0.05
    assert r.mean(axis=0) - vb.roller_torque_true == pytest.approx([f, -f], abs=0.03)


def test_scenario_keys(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[motors]\ntorque_gain_error = 0.05\ntorque_noise_nm = 0.2\n"
                 "drive_friction_nm = 0.4\ndrive_viscous_nms = 0.01\n")
    sc = Scenario.from_toml(p)
    assert (sc.torque_gain_error, sc.torque_noise_nm, sc.drive_friction_nm,
            sc.drive_viscous_nms) == (0.05, 0.2, 0.4, 0.01)
    d = Scenario()
    assert (d.torque_gain_error, d.torque_noise_nm, d.drive_friction_nm) == (0.1, 0.5, 0.3)
    for bad in ("torque_gain_error = 1.0", "torque_noise_nm = -0.1", "drive_friction_nm = -1",
                'drive_viscous_nms = "x"'):
        p.write_text(f"[motors]\n{bad}\n")
        with pytest.raises(ParameterError):
            Scenario.from_toml(p)


@pytest.mark.parametrize("version", [2, 1])
def test_serial_bed_reads_the_torques_from_the_emulated_controller(plan_doc, sim_model,
                                                                  sim_forward, version):
    patient, bed, limits = plan_objects(plan_doc)
    emu = BedEmulator(patient=patient, bed=bed, limits=limits, model=sim_model,
                      forward=sim_forward, p_start=plan_doc["samples"]["p"][0],
                      scenario=Scenario(**QUIET))
    emu.controller.protocol_version = version
    emu.start()
    try:
        with SerialBed(emu.tracker_path, emu.motors_path) as sb:
            e = sb.read_encoders()
            assert sb.motors.info.version == version
            assert np.allclose(e.q, emu.plant.motors.q, atol=1e-3)
            if version == 2:
                assert e.tau == pytest.approx(emu.plant.roller_torque_true, abs=1e-3)
            else:
                assert e.tau is None
            assert sb.faults == []
    finally:
        emu.stop()

"""Virtual-bed scenarios: the TOML of the module's documentation, unknown keys and bad
values named in a ParameterError, a missing or broken file as a DataError; the
disturbances' equivalent shift of the centre of mass."""

from __future__ import annotations

import math
import textwrap

import pytest

import runtime.sim.scenario as scenario_module
from planner.errors import DataError, ParameterError
from planner.params import GRAVITY, Patient
from runtime.sim.scenario import Disturbance, Scenario


def _documented_example() -> str:
    """The TOML block after ``Example::`` in the module docstring."""
    text = scenario_module.__doc__.split("Example::", 1)[1]
    return textwrap.dedent(text.strip("\n"))


def _write(tmp_path, text, name="scenario.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_documented_example_is_read(tmp_path):
    sc = Scenario.from_toml(_write(tmp_path, _documented_example()))
    assert (sc.a_factor, sc.b_factor, sc.mu_factor, sc.mass_factor) == (1.1, 1.1, 0.9, 1.0)
    assert sc.com_offset == (0.0, 0.0)
    assert sc.tracker_rate_hz == 50.0 and sc.tracker_latency_s == 0.02
    assert sc.tracker_noise_pos_m == 0.0005
    assert sc.tracker_noise_phi == pytest.approx(math.radians(0.1))
    assert sc.tracker_mount == (0.0, 0.11)
    assert sc.motor_lag_s == 0.03 and sc.encoder_counts == 16384
    assert sc.disturbances == (Disturbance("moment_pulse", t_start=3.0, duration=0.5,
                                           moment_nm=8.0, shift_m=0.0),)
    assert sc.seed == 0


def test_empty_file_is_the_default_scenario(tmp_path):
    assert Scenario.from_toml(_write(tmp_path, "")) == Scenario()


def test_seed_and_several_disturbances(tmp_path):
    text = textwrap.dedent("""\
        seed = 7
        [[disturbance]]
        kind = "com_shift"
        t_start = 2.0
        shift_m = 0.01
        [[disturbance]]
        kind = "phi_perturbation"
        t_start = 3.0
        duration = 1.0
        moment_nm = 6.0
        """)
    sc = Scenario.from_toml(_write(tmp_path, text))
    assert sc.seed == 7
    assert [d.kind for d in sc.disturbances] == ["com_shift", "phi_perturbation"]
    assert sc.disturbances[0].shift_m == 0.01 and sc.disturbances[1].moment_nm == 6.0


@pytest.mark.parametrize("text, name", [
    ("[patient]\nheight_factor = 1.0\n", "scenario.patient.height_factor"),
    ("[tracker]\nnoise_phi = 0.1\n", "scenario.tracker.noise_phi"),
    ("[motors]\ngain = 20.0\n", "scenario.motors.gain"),
    ('[[disturbance]]\nkind = "com_shift"\nshift = 0.01\n', "scenario.disturbance.shift"),
    ("friction = 0.2\n", "scenario.friction"),
    ("[bed]\nwidth = 0.9\n", "scenario.bed"),
])
def test_unknown_key_is_named(tmp_path, text, name):
    with pytest.raises(ParameterError) as info:
        Scenario.from_toml(_write(tmp_path, text))
    assert info.value.name == name
    assert "unknown key" in str(info.value)


@pytest.mark.parametrize("text, name, where", [
    ("mu_factor = 0.35\n", "scenario.mu_factor", "[patient] table, as mu_factor"),
    ("tracker_noise_pos_m = 0.0005\n", "scenario.tracker_noise_pos_m",
     "[tracker] table, as noise_pos_m"),
    ("mu_kinetic_factor = 0.8\n", "scenario.mu_kinetic_factor", "[sheet] table"),
    ('[[disturbances]]\nkind = "com_shift"\n', "scenario.disturbances", "[[disturbance]]"),
])
def test_a_key_out_of_its_table_is_told_where_it_belongs(tmp_path, text, name, where):
    """A careless file puts a table's key at the top (or names the dataclass's field): the
    error names the key and the table it goes in."""
    with pytest.raises(ParameterError) as info:
        Scenario.from_toml(_write(tmp_path, text))
    assert info.value.name == name and "unknown key" in str(info.value)
    assert where in str(info.value)


def test_every_table_key_the_hint_names_is_read_in_its_table(tmp_path):
    """SECTION_KEYS (the hint's list) and the reader agree: each key, in its table, is read."""
    values = {"com_offset": "[0.0, 0.0]", "mount": "[0.0, 0.11]", "encoder_counts": "16384",
              "stiffness_n": "20000.0", "mu_kinetic_factor": "0.8", "rate_hz": "50.0",
              "lag_s": "0.03", "stall_joint": "1", **{k: "1.0" for k in ("a_factor", "b_factor", "mu_factor",
                                                     "mass_factor")}}
    for table, keys in scenario_module.SECTION_KEYS.items():
        for key in keys:
            text = f"[{table}]\n{key} = {values.get(key, '0.05')}\n"
            Scenario.from_toml(_write(tmp_path, text))       # no error


@pytest.mark.parametrize("text, name", [
    ("[patient]\nmu_factor = -0.5\n", "mu_factor"),
    ("[patient]\na_factor = 0.0\n", "a_factor"),
    ("[patient]\nmass_factor = nan\n", "mass_factor"),
    ("[tracker]\nrate_hz = 0.0\n", "tracker_rate_hz"),
    ("[tracker]\nlatency_s = -0.01\n", "tracker_latency_s"),
    ("[tracker]\nnoise_pos_m = inf\n", "tracker_noise_pos_m"),
    ("[tracker]\nnoise_phi_deg = -1.0\n", "tracker.noise_phi_deg"),  # the key as typed
    ("[motors]\nlag_s = 0.0\n", "motor_lag_s"),
    ("[motors]\nencoder_counts = 8\n", "encoder_counts"),
    ('[[disturbance]]\nkind = "push"\n', "disturbance.kind"),
    ('[[disturbance]]\nkind = "moment_pulse"\nmoment_nm = "strong"\n', "disturbance.moment_nm"),
    ('[[disturbance]]\nkind = "moment_pulse"\nduration = -1.0\n', "disturbance.duration"),
])
def test_bad_value_is_named(tmp_path, text, name):
    with pytest.raises(ParameterError) as info:
        Scenario.from_toml(_write(tmp_path, text))
    assert name in info.value.name


@pytest.mark.parametrize("text, name", [
    # a string where a number goes is named (it was a bare ValueError, an internal error)
    pytest.param('[patient]\na_factor = "large"\n', "a_factor", id="string-factor"),
    pytest.param('[motors]\nencoder_counts = "many"\n', "encoder_counts", id="string-counts"),
    # a negative t_start is named as such (it was reported as "disturbance.duration")
    pytest.param('[[disturbance]]\nkind = "com_shift"\nt_start = -1.0\n',
                 "disturbance.t_start", id="negative-t_start"),
    # a mount that is not a pair is refused (it failed in the run, an internal error)
    pytest.param("[tracker]\nmount = [0.0, 0.11, 0.0]\n", "mount", id="mount-triple"),
    pytest.param("[patient]\nmass_factor = true\n", "mass_factor", id="bool-factor"),
    pytest.param("[motors]\nencoder_counts = 1.5\n", "encoder_counts", id="float-counts"),
    pytest.param("seed = 1.5\n", "seed", id="float-seed"),
    pytest.param("patient = 5\n", "scenario.patient", id="patient-not-table"),
    pytest.param("tracker = [1, 2]\n", "scenario.tracker", id="tracker-list"),
    pytest.param("[motors]\nlag_s = [0.03]\n", "lag_s", id="lag-list"),
    pytest.param("disturbance = 3\n", "scenario.disturbance", id="disturbance-number"),
    pytest.param("disturbance = [1, 2]\n", "scenario.disturbance", id="disturbance-items"),
    pytest.param('[[disturbance]]\nkind = ["moment_pulse"]\n', "disturbance.kind", id="kind-list"),
    pytest.param("[patient]\ncom_offset = 0.01\n", "com_offset", id="offset-number"),
    pytest.param("[patient]\ncom_offset = [[0.0], [0.0]]\n", "com_offset", id="offset-nested"),
    pytest.param("[tracker]\nrate_hz = 1e9\n", "tracker_rate_hz", id="rate-huge"),
    pytest.param("[tracker]\nlatency_s = 20\n", "tracker_latency_s", id="latency-huge"),
    pytest.param("[tracker]\nfreeze_at_s = -1.0\n", "freeze_at_s", id="freeze-negative"),
    pytest.param("[motors]\nstall_joint = 5\n", "stall_joint", id="stall-joint-5"),
    pytest.param("[motors]\nstall_joint = 1.0\n", "stall_joint", id="stall-joint-float"),
    pytest.param("[motors]\nstall_at_s = -2\n", "stall_at_s", id="stall-negative"),
    pytest.param('[tracker]\nfreeze_at_s = "soon"\n', "freeze_at_s", id="freeze-string"),
    pytest.param('[[disturbance]]\nkind = "moment_pulse"\nmoment_nm = 1e6\n',
                 "disturbance.moment_nm", id="moment-huge"),
    pytest.param('[[disturbance]]\nkind = "com_shift"\nshift_m = 5.0\n',
                 "disturbance.shift_m", id="shift-huge"),
])
def test_wrong_type_nesting_or_magnitude_is_named(tmp_path, text, name):
    with pytest.raises(ParameterError) as info:
        Scenario.from_toml(_write(tmp_path, text))
    assert name in info.value.name


def test_missing_file_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="not found"):
        Scenario.from_toml(tmp_path / "nope.toml")


def test_invalid_toml_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="not valid TOML"):
        Scenario.from_toml(_write(tmp_path, "[patient\na_factor = 1.1\n"))
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe a = 1\n")
    with pytest.raises(DataError, match="is not a scenario file: not UTF-8 text"):
        Scenario.from_toml(binary)


def test_demo_scenario_is_as_described():
    sc = Scenario.demo()
    assert (sc.a_factor, sc.b_factor, sc.mu_factor) == (1.1, 1.1, 0.9)
    assert sc.tracker_noise_pos_m == 0.0005
    assert sc.tracker_noise_phi == pytest.approx(math.radians(0.1))
    (d,) = sc.disturbances
    assert d.kind == "phi_perturbation" and d.t_start == 3.0 and d.duration == 1.0
    assert d.moment_nm == 6.0


def test_a_b_beyond_a_is_taken_as_a_and_said(caplog):
    """Found by a hostile test: ``b_factor = 3`` gave an effective 1.64 without a word."""
    planned = Patient()
    with caplog.at_level("WARNING", logger="runtime.sim.scenario"):
        assert Scenario(b_factor=3.0).true_patient(planned).b == pytest.approx(planned.a)
    assert "b is taken as a" in caplog.text and "1.64" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="runtime.sim.scenario"):
        Scenario(b_factor=1.1).true_patient(planned)
    assert caplog.text == ""


def test_true_patient_applies_the_factors():
    planned = Patient()
    sc = Scenario(a_factor=1.1, b_factor=1.1, mu_factor=0.9, mass_factor=1.2,
                  com_offset=(0.01, -0.02))
    true = sc.true_patient(planned)
    assert true.a == pytest.approx(1.1 * planned.a) and true.b == pytest.approx(1.1 * planned.b)
    assert true.mu == pytest.approx(0.9 * planned.mu)
    assert true.mass == pytest.approx(1.2 * planned.mass)
    assert tuple(true.com_offset) == (0.01, -0.02)
    # b never exceeds a (a is the major semi-axis)
    assert Scenario(b_factor=3.0).true_patient(planned).b == pytest.approx(planned.a)


def test_disturbance_offsets():
    m = 75.0
    pulse = Disturbance("moment_pulse", t_start=1.0, duration=0.5, moment_nm=7.5)
    assert pulse.horizontal_offset(0.99, m) == 0.0
    assert pulse.horizontal_offset(1.2, m) == pytest.approx(7.5 / (m * GRAVITY))
    assert pulse.horizontal_offset(1.51, m) == 0.0
    shift = Disturbance("com_shift", t_start=2.0, shift_m=0.01)
    assert shift.horizontal_offset(1.9, m) == 0.0
    assert shift.horizontal_offset(2.0, m) == 0.01 and shift.horizontal_offset(100.0, m) == 0.01
    half_sine = Disturbance("phi_perturbation", t_start=3.0, duration=1.0, moment_nm=6.0)
    peak = 6.0 / (m * GRAVITY)
    assert half_sine.horizontal_offset(3.5, m) == pytest.approx(peak)
    assert half_sine.horizontal_offset(3.25, m) == pytest.approx(peak * math.sin(math.pi / 4))
    assert half_sine.horizontal_offset(4.01, m) == 0.0


def test_offset_is_world_horizontal_in_the_body_frame():
    sc = Scenario(com_offset=(0.001, 0.002),
                  disturbances=(Disturbance("com_shift", t_start=0.0, shift_m=0.01),))
    phi = math.radians(30.0)
    ox, oy = sc.offset_at(1.0, phi, 75.0)
    # back in the world frame, R(phi) (ox - 0.001, oy - 0.002) is (0.01, 0)
    dx, dy = ox - 0.001, oy - 0.002
    wx = math.cos(phi) * dx - math.sin(phi) * dy
    wy = math.sin(phi) * dx + math.cos(phi) * dy
    assert wx == pytest.approx(0.01) and wy == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("kwargs", [dict(mu_factor=0.0), dict(tracker_rate_hz=-1.0),
                                    dict(tracker_noise_phi=float("nan")),
                                    dict(encoder_counts=4)])
def test_constructor_validates(kwargs):
    with pytest.raises(ParameterError):
        Scenario(**kwargs)


def test_a_frozen_tracker_sends_the_pose_of_its_freeze_with_fresh_times(tmp_path):
    """``[tracker] freeze_at_s``: from then on each record carries the sensor pose of that
    instant (noise on top), stamped with its own time; before it, the true pose."""
    import numpy as np

    from runtime.sim.tracker import SimTracker

    sc = Scenario.from_toml(_write(tmp_path, "[tracker]\nfreeze_at_s = 0.1\n"))
    assert sc.tracker_freeze_at_s == 0.1 and Scenario().tracker_freeze_at_s is None
    tr = SimTracker(50.0, 0.0, 0.0, 0.0, (0.0, 0.1), np.random.default_rng(0),
                    sc.tracker_freeze_at_s)
    records = []
    for k in range(20):                       # the body turns 1 mrad and moves 1 mm a step
        t = 0.02 * k
        tr.update(t, np.array([0.001 * k, 0.2, 0.001 * k, 1.6]))
        records.append(tr.latest)
    before, after = records[4], records[5:]   # 0.08 s: true; 0.10 s on: frozen
    assert before.phi == pytest.approx(0.004) and records[5].phi == pytest.approx(0.005)
    assert all(r.phi == records[5].phi and r.x == records[5].x for r in after)
    assert [r.t for r in after] == pytest.approx([0.02 * k for k in range(5, 20)])


def test_a_stalled_motor_stops_its_joint_from_its_time_on(tmp_path, plan_doc, sim_model,
                                                          sim_forward):
    """``[motors] stall_at_s, stall_joint``: from then on that joint cannot move (its speed
    limit 0); the others keep theirs."""
    import numpy as np

    from planner.planfile import plan_objects
    from runtime.sim.virtual_bed import VirtualBed

    sc = Scenario.from_toml(_write(tmp_path, "[motors]\nstall_at_s = 0.05\nstall_joint = 3\n"))
    assert (sc.motor_stall_at_s, sc.motor_stall_joint) == (0.05, 3)
    patient, _, limits = plan_objects(plan_doc)
    bed = VirtualBed(sim_model, patient, limits, sc, np.asarray(plan_doc["samples"]["p"][0]),
                     forward=sim_forward)
    vmax = bed.motors.vmax.copy()
    bed.wait_until(0.04)
    assert np.array_equal(bed.motors.vmax, vmax)
    bed.wait_until(0.06)
    assert bed.motors.vmax[2] == 0.0 and np.array_equal(np.delete(bed.motors.vmax, 2),
                                                        np.delete(vmax, 2))


def test_a_tracker_noise_in_degrees_is_judged_and_named_in_degrees(tmp_path):
    """Found by a hostile test: ``noise_phi_deg = 20`` was refused as
    "scenario.tracker_noise_phi = 0.3490658503988659: must lie in [0, 0.174533] rad"."""
    f = tmp_path / "s.toml"
    f.write_text("[tracker]\nnoise_phi_deg = 20\n")
    with pytest.raises(ParameterError, match=r"must lie in \[0, 10\] deg") as info:
        Scenario.from_toml(f)
    assert info.value.name == "scenario.tracker.noise_phi_deg" and info.value.value == 20
    f.write_text("[tracker]\nnoise_phi_deg = 0.5\n")
    assert Scenario.from_toml(f).tracker_noise_phi == pytest.approx(math.radians(0.5))

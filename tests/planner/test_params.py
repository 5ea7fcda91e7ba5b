"""Validated parameters (planner.params) and the project's errors (planner.errors)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner.errors import CradleError, DataError, ParameterError, SolverError, WorkspaceError
from planner.params import Bed, Limits, Patient, check_alpha, check_finite_array

NAN = float("nan")


def raises_param(name: str, *reason_words: str):
    """Context manager: a ParameterError naming ``name`` whose reason holds the words."""
    class _Ctx:
        def __enter__(self):
            self._cm = pytest.raises(ParameterError)
            self.info = self._cm.__enter__()
            return self.info

        def __exit__(self, *exc):
            out = self._cm.__exit__(*exc)
            err = self.info.value
            assert err.name == name, (err.name, name)
            assert err.reason in str(err)
            assert name in str(err)
            for w in reason_words:
                assert w in err.reason, (w, err.reason)
            assert isinstance(err, ValueError) and isinstance(err, CradleError)
            assert err.exit_code == 2
            return out
    return _Ctx()


# ------------------------------------------------------------------ Patient
def test_patient_defaults_and_vector():
    p = Patient()
    assert (p.a, p.b, p.mass, p.mu, p.com_offset) == (0.18, 0.11, 75.0, 0.2, (0.0, 0.0))
    assert p.aspect == pytest.approx(0.18 / 0.11)
    assert p.vector() == pytest.approx([0.18, 0.11, 75.0, 0.2, 0.0, 0.0])
    assert p.vector().dtype == float


@pytest.mark.parametrize("field,value,words", [
    ("a", 0.0, ["> 0"]), ("a", -0.1, ["> 0"]), ("a", NAN, ["finite"]),
    ("b", 0.0, ["> 0"]), ("b", -1.0, ["> 0"]), ("b", NAN, ["finite"]),
    ("mass", 0.0, ["> 0"]), ("mass", -5.0, ["> 0"]), ("mass", NAN, ["finite"]),
    ("mu", 0.0, ["> 0"]), ("mu", -0.2, ["> 0"]), ("mu", NAN, ["finite"]),
    ("mu", float("inf"), ["finite"]), ("a", "big", ["number"]),
])
def test_patient_bad_scalars(field, value, words):
    with raises_param(f"patient.{field}", *words):
        Patient(**{field: value})


def test_patient_b_larger_than_a():
    with raises_param("patient.b", "<= patient.a"):
        Patient(a=0.1, b=0.2)
    assert Patient(a=0.15, b=0.15).aspect == 1.0  # a circle is allowed


@pytest.mark.parametrize("offset", [(0.18, 0.0), (0.0, 0.11), (0.2, 0.1), (0.13, 0.08)])
def test_patient_com_offset_outside_ellipse(offset):
    with raises_param("patient.com_offset", "inside the ellipse"):
        Patient(com_offset=offset)


@pytest.mark.parametrize("offset,name", [((NAN, 0.0), "patient.com_offset[0]"),
                                          ((0.0, NAN), "patient.com_offset[1]")])
def test_patient_com_offset_nan(offset, name):
    with raises_param(name, "finite"):
        Patient(com_offset=offset)


def test_patient_com_offset_not_a_pair():
    with raises_param("patient.com_offset", "pair"):
        Patient(com_offset=(0.1, 0.0, 0.0))


def test_patient_inside_offset_and_coercion():
    p = Patient(a=1, b=1, mass=2, mu=1, com_offset=[0.5, np.float64(0.2)])
    assert p.com_offset == (0.5, 0.2) and isinstance(p.com_offset, tuple)
    assert isinstance(p.a, float) and isinstance(p.mass, float)


def test_patient_is_frozen_and_replace_validates():
    p = Patient()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.a = 1.0  # type: ignore[misc]
    assert p.replace(mu=0.5).mu == 0.5
    with raises_param("patient.mu", "> 0"):
        p.replace(mu=-1)


def test_fingerprint_and_to_dict():
    p = Patient()
    assert p.fingerprint() == Patient().fingerprint()
    assert len(p.fingerprint()) == 64
    assert p.fingerprint() != Patient(mu=0.21).fingerprint()
    assert p.to_dict() == {"a": 0.18, "b": 0.11, "mass": 75.0, "mu": 0.2, "com_offset": [0.0, 0.0]}
    assert Patient.from_mapping(p.to_dict()) == p


def test_from_mapping_unknown_key():
    with pytest.raises(ParameterError) as exc:
        Patient.from_mapping({"a": 0.2, "weight": 70})
    assert exc.value.name == "parameters.weight"
    assert "unknown key" in exc.value.reason and "mass" in exc.value.reason
    with pytest.raises(ParameterError) as exc:
        Patient.from_mapping({"a_deg": 10})  # a is not an angle
    assert exc.value.name == "parameters.a_deg"


def test_from_mapping_degrees_converted():
    lim = Limits.from_mapping({"alpha_min_deg": 30, "theta_max_deg": 150.0})
    assert lim.alpha_min == pytest.approx(math.radians(30), abs=1e-15)
    assert lim.theta_max == pytest.approx(math.radians(150), abs=1e-15)
    bed = Bed.from_mapping({"sheet_wrap_deg": 720, "pivot1": [-0.6, 0.2]})
    assert bed.sheet_wrap == pytest.approx(4 * math.pi)
    assert bed.pivot1 == (-0.6, 0.2)
    with raises_param("alpha_min_deg", "finite"):
        Limits.from_mapping({"alpha_min_deg": NAN})


def test_from_toml(tmp_path):
    f = tmp_path / "patient.toml"
    f.write_text('a = 0.2\nb = 0.1\nmass = 60\ncom_offset = [0.01, 0.0]\n')
    p = Patient.from_toml(f)
    assert (p.a, p.b, p.mass, p.com_offset) == (0.2, 0.1, 60.0, (0.01, 0.0))
    g = tmp_path / "limits.toml"
    g.write_text("alpha_max_deg = 90\nfactor_of_safety = 2\n")
    assert Limits.from_toml(g).alpha_max == pytest.approx(math.pi / 2)
    bad = tmp_path / "bad.toml"
    bad.write_text("a = = 1\n")
    with pytest.raises(DataError) as exc:
        Patient.from_toml(bad)
    assert "not valid TOML" in str(exc.value) and exc.value.exit_code == 2
    with pytest.raises(DataError) as exc:
        Patient.from_toml(tmp_path / "missing.toml")
    assert "not found" in str(exc.value)
    unk = tmp_path / "unk.toml"
    unk.write_text("a = 0.2\nheight = 1.8\n")
    with pytest.raises(ParameterError) as exc:
        Patient.from_toml(unk)
    assert exc.value.name == "unk.toml.height"


# ------------------------------------------------------------------ Bed
def test_bed_defaults_and_vector():
    b = Bed()
    v = b.vector()
    assert v.shape == (11,)
    assert v[:4] == pytest.approx([-0.55, 0.25, 0.55, 0.25])
    assert v[-1] == pytest.approx(8 * math.pi)  # four turns of sheet on each roller


@pytest.mark.parametrize("field", ["arm1", "arm2", "roller1", "roller2", "width", "sheet_wrap"])
@pytest.mark.parametrize("value,words", [(-0.1, ["> 0"]), (0.0, ["> 0"]), (NAN, ["finite"])])
def test_bed_bad_lengths(field, value, words):
    with raises_param(f"bed.{field}", *words):
        Bed(**{field: value})


def test_bed_bad_points_and_mattress():
    with raises_param("bed.pivot1[1]", "finite"):
        Bed(pivot1=(-0.5, NAN))
    with raises_param("bed.pivot2[0]", "finite"):
        Bed(pivot2=(NAN, 0.2))
    with raises_param("bed.pivot1", "left"):
        Bed(pivot1=(0.6, 0.25))
    with raises_param("bed.mattress_y", "finite"):
        Bed(mattress_y=NAN)
    assert Bed(mattress_y=-0.1).mattress_y == -0.1  # may be negative


# ------------------------------------------------------------------ Limits
def test_limits_defaults():
    lim = Limits()
    assert lim.factor_of_safety == 1.5
    assert lim.alpha_min == pytest.approx(math.radians(25))
    assert lim.alpha_max == pytest.approx(math.radians(100))
    assert Limits(factor_of_safety=1).factor_of_safety == 1.0


@pytest.mark.parametrize("value,words", [(0.5, [">= 1"]), (0.0, [">= 1"]), (-2.0, [">= 1"]),
                                         (NAN, ["finite"]), (float("inf"), ["finite"])])
def test_limits_bad_factor_of_safety(value, words):
    with raises_param("limits.factor_of_safety", *words):
        Limits(factor_of_safety=value)


@pytest.mark.parametrize("field", ["theta_rate", "arm_torque", "clearance", "workspace_margin",
                                   "phi_jerk"])
@pytest.mark.parametrize("value,words", [(0.0, ["> 0"]), (-1.0, ["> 0"]), (NAN, ["finite"])])
def test_limits_bad_positive_fields(field, value, words):
    with raises_param(f"limits.{field}", *words):
        Limits(**{field: value})


def test_limits_alpha_and_theta_order():
    with raises_param("limits.alpha_max", "alpha_min"):
        Limits(alpha_min=1.5, alpha_max=1.0)
    with raises_param("limits.alpha_max", "180 in degrees"):     # beyond pi: named as a range
        Limits(alpha_max=3.5)
    with raises_param("limits.theta_max", "must exceed theta_min = 1.571 rad (90 deg)"):
        Limits(theta_min=math.pi / 2, theta_max=math.pi / 2)
    # an inverted range whose end is implausible is named for its unit mistake first
    with raises_param("limits.theta_min", "10 to 90 in degrees"):
        Limits(theta_min=2.0, theta_max=1.0)


# ------------------------------------------------------------------ check helpers
def test_check_alpha():
    assert check_alpha([0.1, 3.0]) == pytest.approx([0.1, 3.0])
    for bad in (0.0, math.pi, -1.0, [1.0, 4.0]):
        with raises_param("alpha", "inside (0, pi)"):
            check_alpha(bad)
    with raises_param("alpha", "finite"):
        check_alpha([1.0, NAN])
    with raises_param("p.alpha", "finite"):
        check_alpha(NAN, "p.alpha")


def test_check_finite_array():
    assert check_finite_array([1, 2], "x") == pytest.approx([1.0, 2.0])
    with raises_param("x", "finite"):
        check_finite_array([1.0, float("inf")], "x")
    with raises_param("x", "numbers"):
        check_finite_array(["a", 1], "x")


# ------------------------------------------------------------------ errors
def test_error_classes():
    w = WorkspaceError(2, -0.5, 0.01, detail="pose 3")
    assert w.arm == 2 and w.discriminant == -0.5 and w.required == 0.01
    assert "right" in str(w) and "pose 3" in str(w) and w.exit_code == 3
    assert w.one_line() == f"{w.message}; {w.hint}"
    s = SolverError("forward model", 60, 1e-3)
    assert s.iterations == 60 and "60 iterations" in str(s) and s.exit_code == 1
    d = DataError("bad file")
    assert d.one_line() == "bad file" and d.exit_code == 2
    e = ParameterError("patient.a", -1, "must be > 0")
    assert str(e) == "invalid patient.a = -1: must be > 0"
    assert (e.name, e.value, e.reason) == ("patient.a", -1, "must be > 0")


# ------------------------------------------------------------------ strict types, plausibility
@pytest.mark.parametrize("cls, data, name, words", [
    (Patient, {"mass": True}, "patient.mass", ["not true/false"]),
    (Patient, {"mu": "0.2"}, "patient.mu", ["not a string"]),
    (Patient, {"a": [0.2]}, "patient.a", ["not a tuple"]),
    (Patient, {"a": {"x": 1}}, "patient.a", ["not a dict"]),
    (Patient, {"com_offset": {"x": 0.0, "y": 0.0}}, "patient.com_offset", ["pair"]),
    (Patient, {"com_offset": [0.0, 0.0, 0.0]}, "patient.com_offset", ["pair"]),
    (Patient, {"com_offset": [0.0, "0"]}, "patient.com_offset[1]", ["string"]),
    (Bed, {"pivot1": [-0.55, True]}, "bed.pivot1[1]", ["true/false"]),
    (Bed, {"sheet_wrap_deg": "720"}, "sheet_wrap_deg", ["string"]),
    (Limits, {"theta_rate_deg": False}, "theta_rate_deg", ["true/false"]),
    (Limits, {"clearance": [0.01]}, "limits.clearance", ["number"]),
])
def test_from_mapping_types_are_strict(cls, data, name, words):
    with raises_param(name, *words):
        cls.from_mapping(data)


def test_from_mapping_needs_a_table():
    with raises_param("patient", "table"):
        Patient.from_mapping([0.2, 0.1], "patient")


@pytest.mark.parametrize("cls, data, name, words", [
    (Patient, {"a": 20}, "patient.a", ["0.05 to 0.4 m", "centimetres given as metres"]),
    (Patient, {"a": 0.6}, "patient.a", ["full width"]),
    (Patient, {"a": 0.01, "b": 0.01}, "patient.a", ["0.05 to 0.4"]),
    (Patient, {"mass": 75000}, "patient.mass", ["grams given as kilograms"]),
    (Patient, {"mass": 5}, "patient.mass", ["20 to 250 kg"]),
    (Patient, {"mu": 20}, "patient.mu", ["percentage"]),
    (Patient, {"mu": 0.001}, "patient.mu", ["0.05 to 1.5"]),
    (Bed, {"arm1": 60}, "bed.arm1", ["centimetres"]),
    (Bed, {"roller2": 30}, "bed.roller2", ["millimetres"]),
    (Bed, {"pivot2": [55, 25]}, "bed.pivot2[0]", ["centimetres"]),
    (Bed, {"sheet_wrap": 1e6}, "bed.sheet_wrap", ["rad"]),
    (Limits, {"theta_rate": 20}, "limits.theta_rate", ["degrees given as radians", "theta_rate_deg"]),
    (Limits, {"theta_max": 160}, "limits.theta_max", ["degrees given as radians"]),
    # found by a hostile test: both were accepted, the arm range opened to 0.35 or 178 deg
    (Limits, {"theta_min_deg": 0.349}, "limits.theta_min_deg",
     ["radians given as degrees", "theta_min = 0.349", "theta_min_deg = 20", "10 to 90 deg"]),
    (Limits, {"theta_max": 3.1}, "limits.theta_max", ["90 to 170 in degrees"]),
    (Limits, {"alpha_min_deg": 0.436}, "limits.alpha_min_deg",
     ["radians given as degrees", "alpha_min = 0.436", "alpha_min_deg = 25", "2.5 to 180 deg"]),
    (Limits, {"alpha_max_deg": 1.745}, "limits.alpha_max_deg", ["radians given as degrees"]),
    (Limits, {"alpha_max": 100}, "limits.alpha_max", ["degrees given as radians"]),
    (Limits, {"alpha_min": 25}, "limits.alpha_min", ["degrees given as radians"]),
    (Limits, {"factor_of_safety": 50}, "limits.factor_of_safety", ["1 to 10"]),
    (Limits, {"edge_margin": 3}, "limits.edge_margin", ["centimetres"]),
    (Limits, {"arm_torque": 1e-6}, "limits.arm_torque", ["4 to 4000"]),
])
def test_implausible_values_name_the_likely_mistake(cls, data, name, words):
    with raises_param(name, "implausible", *words):
        cls.from_mapping(data)


def test_constructor_still_allows_normalised_bodies():
    """The model works with normalised bodies (slip.py: b = 1 m, 1 kg): only what a user
    enters (a mapping, a file) is checked for plausibility."""
    assert Patient(a=2.9, b=1.0, mass=1.0, mu=1.0).aspect == 2.9
    for cls in (Patient, Bed, Limits):
        assert cls.from_mapping(cls().to_dict()) == cls()


def test_toml_boolean_and_string_numbers_are_refused(tmp_path):
    f = tmp_path / "patient.toml"
    f.write_text("mass = true\n")
    with raises_param("patient.mass", "true/false"):
        Patient.from_toml(f)
    f.write_text('mu = "0.2"\n')
    with raises_param("patient.mu", "string"):
        Patient.from_toml(f)


def test_a_parameter_file_may_hold_its_keys_in_one_table_named_as_in_cradle_toml(tmp_path):
    """A limits file that began with [limits] (as cradle.toml's [bed]) was refused as
    "limits = {...}: unknown key" while the message listed the very keys it held."""
    g = tmp_path / "limits.toml"
    g.write_text("[limits]\ntheta_acc_deg = 2.0\nfactor_of_safety = 2\n")
    lim = Limits.from_toml(g)
    assert lim.theta_acc == pytest.approx(math.radians(2.0)) and lim.factor_of_safety == 2
    b = tmp_path / "bed.toml"
    b.write_text("[bed]\narm1 = 0.61\n")
    assert Bed.from_toml(b).arm1 == 0.61
    g.write_text("[limits]\ntheta_acc_deg = 2.0\n[bed]\narm1 = 0.6\n")   # two tables: refused
    with pytest.raises(ParameterError) as exc:
        Limits.from_toml(g)
    assert exc.value.name == "limits.toml.bed"
    g.write_text("[limits]\ntheta_acc = 1.0e-9\n")     # inside the table: checked as ever
    with pytest.raises(ParameterError) as exc:
        Limits.from_toml(g)
    assert exc.value.name == "limits.theta_acc"


def test_limits_less_conservative_than_the_defaults_are_each_named():
    """Limits.less_conservative: found by a hostile test, ``gamma_rate = 18`` (meant as 18
    deg/s) is 18 rad/s, inside the plausible band (5.7 times the default), and planned
    without a word. Each limit beyond its default in the unsafe direction is one line with
    its value, the default and the ratio; the defaults, and limits only more conservative,
    give none."""
    assert Limits().less_conservative() == []
    safer = Limits.from_mapping({"gamma_rate_deg": 18, "factor_of_safety": 2.0,
                                 "clearance": 0.02, "theta_min_deg": 30})
    assert safer.less_conservative() == []
    lines = Limits.from_mapping({"gamma_rate": 18.0, "factor_of_safety": 1.2,
                                 "com_acc": 0.1, "edge_margin": 0.015}).less_conservative()
    assert len(lines) == 4
    fos, gamma, com, edge = (next(x for x in lines if x.startswith(f"limits.{n} "))
                             for n in ("factor_of_safety", "gamma_rate", "com_acc", "edge_margin"))
    assert "below its default 1.5, 0.8 times it" in fos
    assert "18 rad/s (1031 deg/s) is above its default 3.142 rad/s (180 deg/s), 5.73 times" in gamma
    assert "write gamma_rate_deg = 18" in gamma
    assert "0.1 m/s^2 is above its default 0.05 m/s^2, 2 times" in com
    assert "0.015 m is below its default 0.03 m, 0.5 times" in edge
    # given in degrees already: no hint to write the _deg key
    (line,) = Limits.from_mapping({"theta_rate_deg": 200}).less_conservative()
    assert "200 deg/s" in line and "_deg =" not in line


@pytest.mark.parametrize("key, typed, words", [
    ("theta_max_deg", 1000, "implausible: expected 90 to 170 deg (a mistyped value?)"),
    ("theta_max_deg", 2.6, "radians given as degrees? write theta_max = 2.6"),
    ("theta_rate_deg", 1e6, "deg/s"),
    ("gamma_rate_deg", -5, "must be > 0"),
    ("alpha_max_deg", 1.745, "write alpha_max = 1.745 or alpha_max_deg = 100")])
def test_an_angle_typed_in_degrees_is_refused_as_typed(key, typed, words):
    """Found by a hostile test: ``theta_max_deg = 1000`` was refused as ``limits.theta_max
    = 17.453292519943297`` with a range in radians: the error names the key and the value
    as typed, and the range in degrees."""
    with pytest.raises(ParameterError) as info:
        Limits.from_mapping({key: typed}, source="limits.toml")
    err = info.value
    assert err.name == f"limits.{key}" and err.value == typed
    assert words in err.reason
    assert "rad" not in err.reason.replace("radians", "")

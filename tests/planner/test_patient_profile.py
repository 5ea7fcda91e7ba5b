"""Patient profiles (planner.patient_profile): clinician units, plausibility, identity."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner.errors import ParameterError
from planner.params import Patient
from planner.patient_profile import PatientProfile, load_patient
from runtime.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
ADULT = {"id": "P1", "chest_width_cm": 36.0, "chest_depth_cm": 22.0, "mass_kg": 75.0,
         "mu": 0.2, "mu_source": "table"}


def test_semi_axes_derived_in_metres():
    prof = PatientProfile.from_mapping({**ADULT, "com_offset_cm": [1.0, -0.5]})
    pat = prof.patient()
    assert (pat.a, pat.b, pat.mass, pat.mu) == (0.18, 0.11, 75.0, 0.2)
    assert pat.com_offset == (0.01, -0.005)
    assert prof.identity.id == "P1" and prof.id == "P1"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("patient-*.toml")))
def test_examples_load(path):
    prof = PatientProfile.from_toml(path)
    assert prof.identity.id and isinstance(prof.patient(), Patient)


@pytest.mark.parametrize("key,value,words", [
    ("chest_width_cm", 3600, "millimetres"),
    ("chest_width_cm", 0.36, "metres given as centimetres"),
    ("chest_depth_cm", 220, "millimetres"),
    ("chest_depth_cm", 0.22, "metres given as centimetres"),
    ("chest_depth_cm", 40.0, "swapped"),
    # inches were never suggested, and the hint read "write the full an adult's or a
    # child's chest depth" (found by a hostile test)
    ("chest_depth_cm", 8.7, "inches? (8.7 in = 22.1 cm), or half the depth? (the whole depth "
                            "would be 17.4 cm)"),
    ("mass_kg", 75000, "grams"),
    ("mass_kg", -3, "plausible range"),
    ("mu", 20, "plausible range"),
    ("mu_source", "guess", "entered, table, calibrated"),
    ("id", "", "non-empty"),
])
def test_implausible_values_name_the_mistake(key, value, words):
    with pytest.raises(ParameterError) as exc:
        PatientProfile.from_mapping({**ADULT, key: value}, source="p.toml")
    assert exc.value.exit_code == 2
    assert exc.value.name == f"p.toml.{key}" and words in exc.value.message


def test_unknown_and_missing_keys():
    with pytest.raises(ParameterError, match="unknown key"):
        PatientProfile.from_mapping({**ADULT, "a": 0.18})
    with pytest.raises(ParameterError, match="missing"):
        PatientProfile.from_mapping({k: v for k, v in ADULT.items() if k != "mu_source"})


def test_load_patient_tells_the_two_files_apart(tmp_path):
    si = tmp_path / "si.toml"
    si.write_text("a = 0.17\nb = 0.1\nmass = 70\nmu = 0.3\n")
    pat, ident = load_patient(si)
    assert ident is None and pat.a == 0.17
    pat, ident = load_patient(EXAMPLES / "patient-adult.toml")
    assert ident is not None and ident.id == "W3-B2-0417" and pat == Patient()


def test_plan_unit_mistake_exits_2_before_planning(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('id = "X"\nchest_width_cm = 3600\nchest_depth_cm = 22\nmass_kg = 75\n'
                   'mu = 0.2\nmu_source = "entered"\n')
    code = main(["plan", "turn", "--patient", str(bad), "-o", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2 and "did you give millimetres?" in err and len(err.splitlines()) == 1


def test_plan_records_the_patient_id(tmp_path, capsys):
    out = tmp_path / "turn.json"
    code = main(["plan", "turn", "--patient", str(EXAMPLES / "patient-adult.toml"),
                 "--knots", "40", "-o", str(out), "--json"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["patient_id"] == "W3-B2-0417" and doc["patient"]["a"] == 0.18
    from planner import Plan

    assert Plan.load(out).patient_id == "W3-B2-0417"


def test_a_centre_of_mass_outside_the_chest_is_named_in_centimetres(tmp_path):
    """com_offset_cm = [40, 0] was reported as patient.com_offset = (0.4, 0.0), in metres
    and without the file's name (found by a hostile test)."""
    from planner.errors import ParameterError
    from planner.patient_profile import PatientProfile

    text = (Path(__file__).parents[2] / "examples" / "patient-adult.toml").read_text()
    f = tmp_path / "p.toml"
    f.write_text(text + "com_offset_cm = [40, 0]\n" if "com_offset_cm" not in text
                 else text.replace("com_offset_cm = [0.0, 0.0]", "com_offset_cm = [40, 0]"))
    with pytest.raises(ParameterError) as info:
        PatientProfile.from_toml(f)
    assert info.value.name == "p.toml.com_offset_cm" and info.value.value == [40.0, 0.0]
    assert "36 cm wide" in info.value.reason


@pytest.mark.parametrize("body", [
    'id = "P1"\nmu_source = "table"\nchest_width_cm = 36\nchest_depth_cm = 22\nmass_kg = 75\nmu = 0.2\n',
    "a = 0.18\nb = 0.11\nmass = 75\nmu = 0.2\n",
])
def test_a_patient_file_under_a_table_is_told_so(tmp_path, body):
    """Found by a hostile test: a profile written under ``[patient]`` was told it missed the
    SI file's a, b, mass and mu."""
    from planner.patient_profile import load_patient

    f = tmp_path / "nested.toml"
    f.write_text("[patient]\n" + body)
    with pytest.raises(ParameterError, match=r"not in a table: remove the line \[patient\]"):
        load_patient(f)
    f.write_text(body)
    assert load_patient(f)[0].mass == 75.0

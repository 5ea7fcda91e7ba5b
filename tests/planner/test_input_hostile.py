"""Findings of a hostile test of the inputs: each is refused as bad input (exit 2, one line
naming the value and the reason), never planned with a guess nor an internal error."""

from __future__ import annotations

import argparse
import json
import math

import pytest
from test_cli import run  # main(argv) -> (exit code, stdout, stderr)

from planner import patient_profile
from planner.errors import DataError, ParameterError
from planner.params import PATIENT_FILE_KEYS, PATIENT_RANGES, Bed, Limits, Patient, read_toml
from planner.patient_profile import PatientProfile, load_patient
from runtime.cli import build_parser

ADULT = {"id": "P1", "chest_width_cm": 36.0, "chest_depth_cm": 22.0, "mass_kg": 75.0,
         "mu": 0.2, "mu_source": "table"}


def refused(argv, capsys, *words) -> str:
    """``argv`` exits 2 with one line on stderr holding ``words``; that line."""
    code, out, err = run(argv, capsys)
    assert (code, out) == (2, ""), err
    assert len(err.splitlines()) == 1 and "internal error" not in err, err
    for w in words:
        assert w in err, err
    return err


def toml(mapping: dict) -> str:
    """``mapping`` as TOML (strings, numbers, booleans, lists of them)."""
    return "".join(f"{k} = {json.dumps(v)}\n" for k, v in mapping.items())


# ---------------------------------------------------------------- 1. one range, refused at once
def test_profile_ranges_are_the_plan_loaders():
    assert patient_profile.CHEST_WIDTH_CM == (200 * PATIENT_RANGES["a"][0], 200 * PATIENT_RANGES["a"][1])
    assert patient_profile.CHEST_DEPTH_CM == (200 * PATIENT_RANGES["b"][0], 200 * PATIENT_RANGES["b"][1])
    assert patient_profile.MASS_KG == PATIENT_RANGES["mass"] == Patient._plausible["mass"]
    assert patient_profile.MU == PATIENT_RANGES["mu"]


@pytest.mark.parametrize("key,lo,hi", [("chest_width_cm", 10.0, 80.0), ("chest_depth_cm", 10.0, 80.0),
                                       ("mass_kg", 20.0, 250.0), ("mu", 0.05, 1.5)])
def test_profile_accepts_what_a_plan_carries_and_nothing_else(key, lo, hi):
    base = {**ADULT, "chest_width_cm": 80.0, "chest_depth_cm": 10.0}
    for v in (lo, hi):
        if key == "chest_depth_cm" and v == hi:
            continue                  # deeper than wide: refused as swapped
        prof = PatientProfile.from_mapping({**base, key: v}, source="p.toml")
        Patient.from_mapping(prof.patient().to_dict(), "patient")   # a plan can carry it
    for v in (lo * (1 - 1e-6), hi * (1 + 1e-6)):
        with pytest.raises(ParameterError) as exc:
            PatientProfile.from_mapping({**base, key: v}, source="p.toml")
        assert exc.value.name == f"p.toml.{key}" and exc.value.exit_code == 2


def test_child_profile_a_plan_could_not_carry_is_refused_before_planning(tmp_path, capsys):
    child = tmp_path / "p_child.toml"
    child.write_text(toml({**ADULT, "id": "child", "chest_width_cm": 20, "chest_depth_cm": 14,
                           "mass_kg": 15}))
    refused(["plan", "turn", "--patient", str(child), "-o", str(tmp_path / "child.json")],
            capsys, "p_child.toml.mass_kg", "20 to 250 kg")
    assert not (tmp_path / "child.json").exists()


# ---------------------------------------------------------------- 2. no string is a number
@pytest.mark.parametrize("key,value,words", [
    ("mass_kg", "120", "not a string"), ("mu", "0.3", "not a string"),
    ("chest_width_cm", "40", "not a string"), ("chest_depth_cm", "22", "not a string"),
    ("com_offset_cm", ["1", 0.0], "not a string"), ("mass_kg", True, "true/false"),
    ("mu", False, "true/false")])
def test_profile_refuses_strings_and_booleans_as_numbers(tmp_path, key, value, words):
    f = tmp_path / "p.toml"
    f.write_text(toml({**ADULT, key: value}))
    with pytest.raises(ParameterError) as exc:
        PatientProfile.from_toml(f)
    assert words in exc.value.reason and exc.value.name.startswith(f"p.toml.{key}")


def test_plan_refuses_a_profile_mass_in_quotes(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text(toml({**ADULT, "mass_kg": "120"}))
    refused(["plan", "turn", "--patient", str(f), "-o", str(tmp_path / "p.json")], capsys,
            "p.toml.mass_kg", "'120'", "not a string")


# ---------------------------------------------------------------- 3. no default patient
@pytest.mark.parametrize("text,missing", [("", "a, b, mass, mu"), ("# nothing\n", "a, b, mass, mu"),
                                          ("\n\n", "a, b, mass, mu"), ("mu = 0.9\n", "a, b, mass"),
                                          ("a = 0.2\nb = 0.1\nmass = 60\n", "mu")])
def test_si_patient_file_must_give_every_quantity(tmp_path, text, missing):
    f = tmp_path / "si.toml"
    f.write_text(text)
    with pytest.raises(ParameterError) as exc:
        load_patient(f)
    assert f"missing {missing}:" in exc.value.reason and exc.value.exit_code == 2


def test_complete_si_patient_file_still_loads(tmp_path):
    f = tmp_path / "si.toml"
    f.write_text("a = 0.17\nb = 0.1\nmass = 70\nmu = 0.3\n")
    assert load_patient(f) == (Patient(a=0.17, b=0.1, mass=70.0, mu=0.3), None)
    assert PATIENT_FILE_KEYS == ("a", "b", "mass", "mu")


@pytest.mark.parametrize("text", ["", "mu = 0.9\n"])
def test_plan_refuses_an_empty_or_partial_si_patient_file(tmp_path, capsys, text):
    f = tmp_path / "si.toml"
    f.write_text(text)
    refused(["plan", "turn", "--patient", str(f), "-o", str(tmp_path / "p.json")], capsys,
            "si.toml", "missing a, b, mass")


# ---------------------------------------------------------------- 4. one spelling per quantity
@pytest.mark.parametrize("cls,data,key,other", [
    (Limits, {"alpha_min": 0.4, "alpha_min_deg": 25}, "alpha_min_deg", "alpha_min"),
    (Limits, {"theta_max_deg": 150, "theta_max": 2.6}, "theta_max_deg", "theta_max"),
    (Bed, {"sheet_wrap": 25.0, "sheet_wrap_deg": 1440}, "sheet_wrap_deg", "sheet_wrap")])
def test_both_spellings_of_an_angle_are_refused(cls, data, key, other):
    with pytest.raises(ParameterError) as exc:
        cls.from_mapping(data, "f.toml")
    assert exc.value.name == f"f.toml.{key}" and f"{other} = " in exc.value.reason
    assert "not both" in exc.value.reason


@pytest.mark.parametrize("opt,text,keys", [
    ("--limits", "alpha_min = 0.4\nalpha_min_deg = 25\n", ("alpha_min_deg", "alpha_min =")),
    ("--bed", "sheet_wrap_deg = 1440\nsheet_wrap = 25.0\n", ("sheet_wrap_deg", "sheet_wrap ="))])
def test_plan_refuses_both_spellings(tmp_path, capsys, opt, text, keys):
    f = tmp_path / "f.toml"
    f.write_text(text)
    refused(["plan", "turn", opt, str(f), "-o", str(tmp_path / "p.json")], capsys, *keys)


# ---------------------------------------------------------------- 5. no abbreviated option
def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for p in action.choices.values():
                yield from _parsers(p)


def test_no_parser_reads_abbreviations():
    parsers = list(_parsers(build_parser()))
    assert len(parsers) > 10 and all(p.allow_abbrev is False for p in parsers)


@pytest.mark.parametrize("argv,word", [
    (["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40", "--alpha", "0.698"],
     "--alpha"),
    (["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha", "0.698"], "--alpha"),
    (["plan", "turn", "--angle", "0.52", "-o", "{tmp}/p.json"], "--angle"),
    (["plan", "turn", "--angle-deg", "30", "--angle", "0.52", "-o", "{tmp}/p.json"], "--angle"),
    (["compare-table", "--conf", "x.toml"], "--conf")])
def test_abbreviated_options_are_usage_errors(tmp_path, capsys, argv, word):
    refused([a.format(tmp=tmp_path) for a in argv], capsys, word)


def test_short_flags_still_group(capsys):
    code, out, _ = run(["-vv", "slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40",
                        "--json"], capsys)
    assert code == 0 and "phi_max_deg" in out


# ---------------------------------------------------------------- 6. malformed, not internal
@pytest.mark.parametrize("text,words", [
    ("[" * 200000 + "]" * 200000, "nested thousands deep"),
    ('{"a": ' * 100000 + "1" + "}" * 100000, "nested thousands deep"),
    ('{"schema_version": 1' + "0" * 5000 + "}", "thousands of digits")])
def test_pathological_plan_file_is_bad_input(tmp_path, capsys, text, words):
    f = tmp_path / "plan.json"
    f.write_text(text)
    refused(["check", str(f)], capsys, "plan.json", words)


DOTTED_PARTS = 2000
"""Dotted keys of 2000 parts, not 100 000: tomllib's memory grows with the square of the parts
(100 000 took more than 24 GB before tomllib was spared them); 2000 still ended in an
internal error (RecursionError) before."""
DEEP = {"arrays": "a = " + "[" * 100000 + "]" * 100000 + "\n",
        "tables": "a = " + "{b = " * 100000 + "1" + "}" * 100000 + "\n",
        "dotted": "x" + ".x" * DOTTED_PARTS + " = 1\n",
        "quoted-dotted": '"x"' + '."x"' * DOTTED_PARTS + " = 1\n",
        "headers": "[x" + ".x" * DOTTED_PARTS + "]\n",
        "shallow-arrays": "a = " + "[" * 100 + "]" * 100 + "\n"}


@pytest.mark.parametrize("kind", list(DEEP))
@pytest.mark.parametrize("argv", [["plan", "turn", "--patient", "{f}", "-o", "{tmp}/p.json"],
                                  ["plan", "turn", "--limits", "{f}", "-o", "{tmp}/p.json"],
                                  ["--config", "{f}", "plan", "turn", "-o", "{tmp}/p.json"]])
def test_deeply_nested_toml_is_bad_input(tmp_path, capsys, kind, argv):
    f = tmp_path / "deep.toml"
    f.write_text(DEEP[kind])
    refused([a.format(f=f, tmp=tmp_path) for a in argv], capsys, "deep.toml", "more than 32 deep")


@pytest.mark.parametrize("opt", ["--patient", "--limits", "--bed"])
def test_integer_of_thousands_of_digits_is_bad_input(tmp_path, capsys, opt):
    f = tmp_path / "big.toml"
    f.write_text("mass = 1" + "0" * 5000 + "\n")
    refused(["plan", "turn", opt, str(f), "-o", str(tmp_path / "p.json")], capsys, "big.toml",
            "thousands of digits")


def test_ordinary_nesting_and_dotted_keys_still_read(tmp_path):
    f = tmp_path / "ok.toml"
    f.write_text('a.b.c = 1\n[t.u.v]\nw = [[1.5, 2.5], [3, 4]]\nx = "1.2.3.4"\n')
    assert read_toml(f) == {"a": {"b": {"c": 1}}, "t": {"u": {"v": {"w": [[1.5, 2.5], [3, 4]],
                                                                   "x": "1.2.3.4"}}}}
    f.write_text("x" + ".x" * 31 + " = 1\n")
    read_toml(f)
    f.write_text("x" + ".x" * 32 + " = 1\n")
    with pytest.raises(DataError, match="more than 32 deep"):
        read_toml(f)


# ---------------------------------------------------------------- 7. an explicit --config is read
@pytest.mark.parametrize("argv", [["check", "{plan}"], ["show", "{plan}", "-o", "{tmp}/s.png"],
                                  ["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40"],
                                  ["slip-curve", "-o", "{tmp}/c.png"], ["compare-table"],
                                  ["check", "{plan}", "--config", "{cfg}"]])
@pytest.mark.parametrize("content", [None, "not = = toml\n"])
def test_explicit_config_missing_or_malformed_is_refused_by_every_command(
        tmp_path, capsys, turn_plan_file, shared_compare_table, argv, content):
    cfg = tmp_path / "cfg.toml"
    if content is not None:
        cfg.write_text(content)
    args = [a.format(plan=turn_plan_file, tmp=tmp_path, cfg=cfg) for a in argv]
    if "--config" not in args:
        args = ["--config", str(cfg), *args]
    refused(args, capsys, "cfg.toml", "not found" if content is None else "not valid TOML")
    assert not (tmp_path / "s.png").exists() and not (tmp_path / "c.png").exists()


def test_without_config_the_default_locations_stay_optional(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "none"))
    code, out, err = run(["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40",
                          "--json"], capsys)
    assert code == 0 and err == "" and "phi_max_deg" in out


# ---------------------------------------------------------------- 8. unknown switch values
@pytest.mark.parametrize("name", ["CRADLE_NLP_CODEGEN", "CRADLE_FUNCTION_CACHE",
                                  "CRADLE_FUNCTION_CODEGEN"])
def test_unrecognised_switch_value_is_warned_about(capsys, monkeypatch, name):
    monkeypatch.setenv(name, "maybe")
    code, out, err = run(["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40",
                          "--json"], capsys)
    assert code == 0 and "phi_max_deg" in out
    assert len(err.splitlines()) == 1
    assert f"{name}='maybe'" in err and "0, no, false, off, 1, yes, true, on" in err


@pytest.mark.parametrize("value", ["0", "off", " TRUE ", "1", ""])
def test_recognised_switch_values_are_quiet(capsys, monkeypatch, value):
    monkeypatch.setenv("CRADLE_NLP_CODEGEN", value)
    code, _, err = run(["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40",
                        "--json"], capsys)
    assert code == 0 and err == ""


def test_profile_edge_patient_is_within_the_plan_ranges():
    """A profile's extreme patient (the smallest chest) is what a plan file carries."""
    prof = PatientProfile.from_mapping({**ADULT, "chest_width_cm": 10.0, "chest_depth_cm": 10.0,
                                        "mass_kg": 20.0, "mu": 0.05})
    pat = prof.patient()
    assert (pat.a, pat.b, pat.mass, pat.mu) == (0.05, 0.05, 20.0, 0.05)
    assert math.isclose(pat.a, PATIENT_RANGES["a"][0])


def test_two_outputs_of_one_name_are_refused_before_anything_is_written(turn_plan_file, tmp_path,
                                                                        capsys):
    """Found by a hostile test: ``show -o same.png --gif same.png`` and ``slip-curve -o
    c.png --csv c.png`` exited 2 but left one of the two under that name."""
    from planner.cli import main

    same = tmp_path / "same.png"
    assert main(["show", str(turn_plan_file), "-o", str(same), "--gif", str(same)]) == 2
    assert "two outputs" in capsys.readouterr().err and not same.exists()
    c = tmp_path / "c.png"
    assert main(["slip-curve", "-o", str(c), "--csv", str(tmp_path / "." / "c.png")]) == 2
    assert not c.exists()


def test_a_plan_with_a_key_given_twice_is_refused(turn_plan_file, tmp_path, capsys):
    """Found by a hostile test: ``"mu": 0.9,`` added before the real ``"mu": 0.2,`` loaded
    and checked VALID (json keeps the last value; the checksum is over the parsed document)."""
    from planner import planfile
    from planner.cli import main
    from planner.errors import DataError

    text = turn_plan_file.read_text()
    assert text.count('"mu": ') >= 1
    edited = tmp_path / "dup.json"
    edited.write_text(text.replace('"mu": ', '"mu": 0.9, "mu": ', 1))
    with pytest.raises(DataError, match="given twice"):
        planfile.load(edited)
    assert main(["check", str(edited)]) == 2
    assert "'mu' is given twice" in capsys.readouterr().err
    assert planfile.load(turn_plan_file)["mu"] > 0       # the plan itself still loads


def test_the_plan_says_which_angle_it_plans(tmp_path, capsys):
    """Found by a hostile test: ``--angle-deg 0.5236`` (radians typed as degrees) planned a
    half-degree turn, and neither the progress line nor the result line said the angle. A
    turn below a degree is refused with the likely mistake named; the plan names its angle."""
    from planner.cli import main as plan_main

    out = tmp_path / "half.json"
    assert plan_main(["plan", "turn", "--side", "left", "--angle-deg", "0.5236", "--knots",
                      "10", "-o", str(out)]) == 2
    assert "radians given as degrees? 0.5236 rad is 30 deg" in capsys.readouterr().err
    assert not out.exists()
    assert plan_main(["plan", "turn", "--side", "left", "--angle-deg", "12.5", "--knots",
                      "10", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "planning turn left 12.5 deg" in cap.err
    assert "final inclination 12.5 deg" in cap.out


def test_outputs_are_checked_before_the_work_and_named_as_given(turn_plan_file, tmp_path,
                                                                capsys):
    """Found by a hostile test: ``show -o out`` failed with "Format 'part' is not supported"
    (the temporary name's suffix), ``plan -o /proc/x`` only after the whole plan, naming a
    temporary file, and ``-o ''`` said "it is a directory"."""
    from planner.cli import main as plan_main

    out = tmp_path / "out"
    assert plan_main(["show", str(turn_plan_file), "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()
    assert plan_main(["plan", "turn", "--side", "left", "--angle-deg", "30", "-o",
                      "/proc/cradle-x.json"]) == 2
    cap = capsys.readouterr()
    assert "takes no new file" in cap.err and "planning" not in cap.err and ".part" not in cap.err
    assert plan_main(["plan", "turn", "-o", ""]) == 2
    assert "no file name given" in capsys.readouterr().err
    assert not [p for p in tmp_path.iterdir() if "part" in p.name]


def test_plan_json_error_is_the_only_line_on_stderr(tmp_path, capsys):
    """With --json an error is one JSON line on stderr (README); the planner's progress lines
    (the largest-turn search) came before it (found by a hostile test)."""
    from planner.cli import main as plan_main

    patient = tmp_path / "low_mu.toml"
    patient.write_text("a = 0.18\nb = 0.11\nmass = 75.0\nmu = 0.1\n")
    code = plan_main(["plan", "turn", "--side", "left", "--angle-deg", "80", "--patient",
                      str(patient), "--fos", "2", "-o", str(tmp_path / "p.json"), "--json"])
    assert code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and json.loads(err[0])["exit_code"] == 3
    d = json.loads(err[0])
    assert "the largest turn that can be planned" in d["error"]
    # the largest angle and the binding limits as fields of their own (a hostile test: only
    # inside the message's text before)
    assert d["binding"] == ["no_slip_-"] and 25.0 < d["largest_angle_deg"] < 35.0
    assert f"is {d['largest_angle_deg']:.1f} deg" in d["error"]


def test_plan_is_never_written_over_a_file_that_is_not_a_plan(turn_plan_file, tmp_path, capsys):
    """Found by a hostile test: ``cradle plan ... -o run.jsonl`` replaced a run's flight
    recorder by the plan (exit 0). A file that is not a plan is refused before the planning
    and left as it was; an earlier plan and an empty file are replaced as before."""
    import shutil

    log = tmp_path / "run.jsonl"
    log.write_text('{"t": 0.0, "p_ref": [0, 0.1, 0, 1.7]}\n{"t": 0.01, "p_ref": [0, 0.1, 0, 1.7]}\n')
    before = log.read_bytes()
    code, _, err = run(["plan", "turn", "--knots", "10", "-o", str(log)], capsys)
    assert code == 2 and "is not a plan" in err and "planning" not in err
    assert log.read_bytes() == before
    old = shutil.copy(turn_plan_file, tmp_path / "old.json")
    empty = tmp_path / "empty.json"
    empty.write_text("")
    for target in (old, empty):
        code, _, _ = run(["plan", "turn", "--angle-deg", "10", "--knots", "10", "-o",
                          str(target)], capsys)
        assert code == 0


def test_a_picture_animation_or_table_is_never_written_over_a_plan_or_log(turn_plan_file,
                                                                          tmp_path, capsys):
    """Found by a hostile test: ``cradle show p.json -o z.png --gif p.json`` replaced the
    plan it had just read by the animation, and ``slip-curve --csv run.jsonl`` a run log by
    the table, exit 0. Now exit 2, the file as it was; an earlier picture or table is
    replaced as before."""
    import shutil

    plan = shutil.copy(turn_plan_file, tmp_path / "p.json")
    log = tmp_path / "run.jsonl"
    log.write_text('{"t": 0.01, "p_ref": [0, 0.1, 0, 1.7]}\n')
    profile = tmp_path / "patient.toml"
    profile.write_text("mu = 0.2\n")
    before = {p: p.read_bytes() for p in (plan, log, profile)}
    for argv in (["show", str(plan), "-o", str(tmp_path / "z.png"), "--gif", str(plan),
                  "--frames", "3"],
                 ["slip-curve", "--mu", "0.2", "-o", str(tmp_path / "c.png"), "--csv", str(log)],
                 ["slip-curve", "--mu", "0.2", "-o", str(profile)]):
        code, _, err = run(argv, capsys)
        assert code == 2 and "which would be lost" in err, (argv, err)
    assert all(p.read_bytes() == b for p, b in before.items())
    assert not (tmp_path / "z.png").exists() and not (tmp_path / "c.png").exists()
    for _ in range(2):       # a picture and a table of an earlier run: replaced
        code, _, err = run(["slip-curve", "--mu", "0.2", "-o", str(tmp_path / "c.png"),
                            "--csv", str(tmp_path / "c.csv")], capsys)
        assert code == 0, err


@pytest.mark.parametrize("argv", [
    ["plan", "turn", "--patient", "", "-o", "p.json"],
    ["plan", "turn", "--limits", "", "-o", "p.json"],
    ["plan", "turn", "--bed", "", "-o", "p.json"],
    ["plan", "supine", "--from-log", "", "-o", "p.json"],
    ["plan", "supine", "--from-plan", "", "-o", "p.json"],
])
def test_an_empty_value_is_refused_not_taken_for_the_default(argv, tmp_path, capsys,
                                                             monkeypatch):
    """Found by a hostile test: ``--patient ''`` (a shell variable left unset) planned for the
    default patient, ``--from-log ''`` from a made-up 30-degree pose, exit 0. Now a usage
    error naming the option, exit 2, nothing written."""
    from planner.cli import main as plan_main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exited:     # argparse's usage error
        plan_main(argv)
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {argv[2]}: an empty value" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "p.json").exists()


def test_with_json_a_usage_error_is_one_json_line(tmp_path, capsys):
    """Found by a hostile test: ``--json`` with a value argparse refuses printed a line of
    text; a script reading the JSON error got none."""
    from planner.cli import main as plan_main

    with pytest.raises(SystemExit) as exited:     # argparse's usage error
        plan_main(["plan", "turn", "--json", "--angle-deg", "abc", "-o", str(tmp_path / "x.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exited.value.code == 2 and len(err) == 1
    d = json.loads(err[0])
    assert d["exit_code"] == 2 and d["command"] == "plan" and "--angle-deg" in d["error"]
    # and without --json, the line of text as before
    with pytest.raises(SystemExit):
        plan_main(["plan", "turn", "--angle-deg", "abc", "-o", str(tmp_path / "x.json")])
    assert capsys.readouterr().err.startswith("cradle plan: error: argument --angle-deg")

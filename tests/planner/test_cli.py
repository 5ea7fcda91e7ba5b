"""The ``cradle`` command line (planner.cli): output, files, and one-line errors."""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import slip
from planner.commandline import floats
from runtime.cli import main  # the whole cradle command

CRADLE = Path(sys.executable).with_name("cradle")


def run(argv, capsys):
    """Run main(argv); returns (exit code, stdout, stderr) whether it returns or exits."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def test_slip_limit_json(capsys):
    code, out, err = run(["slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "40",
                          "--json"], capsys)
    assert code == 0 and err == ""
    data = json.loads(out)
    assert set(data) == {"phi_max_deg"}
    expect = math.degrees(float(slip.phi_max(2.9, 0.2, math.radians(40))))
    assert data["phi_max_deg"] == pytest.approx(expect, abs=1e-6)


def test_slip_limit_text_and_fos(capsys):
    code, out, _ = run(["slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "40",
                        "--fos", "1.5"], capsys)
    assert code == 0
    expect = math.degrees(float(slip.phi_max(2.9, 0.2, math.radians(40), fos=1.5)))
    assert f"phi = {expect:.3f} deg" in out
    assert "FoS = 1.5" in out


def test_slip_limit_no_slip_is_null(capsys):
    code, out, _ = run(["slip-limit", "--aspect", "1", "--mu", "0.2", "--alpha-deg", "60",
                        "--json"], capsys)
    assert code == 0
    assert json.loads(out) == {"phi_max_deg": None}


BASE = ["slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "40"]


def test_a_sheet_angle_that_reads_as_radians_is_warned_of(capsys):
    """Found by a hostile test: --alpha-deg 0.7 (0.7 rad = 40 deg) answered "no slip for any
    phi" without a word; the answer stands (0.7 deg is a valid angle) with a warning."""
    code, out, err = run(["slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg",
                          "0.7"], capsys)
    assert code == 0 and "no slip for any phi" in out
    assert "radians given as degrees? (0.7 rad = 40.1 deg)" in err
    code, out, err = run(BASE, capsys)
    assert code == 0 and "radians" not in err


def test_a_turn_angle_that_reads_as_radians_is_warned_of(capsys, tmp_path):
    """Found by a hostile test: --angle-deg 1.2 (1.2 rad meant, 68.8 deg) planned a
    1.2-degree turn without a word (below 1 it is refused naming radians). It is planned as
    asked, with a warning that names the turn in radians; a turn of 30 deg has none."""
    code, out, err = run(["plan", "turn", "--angle-deg", "1.2", "--knots", "40", "-o",
                          str(tmp_path / "a.json")], capsys)
    assert code == 0 and "if 1.2 rad was meant, that is 68.8 deg (--angle-deg 68.8)" in err
    code, out, err = run(["plan", "turn", "--angle-deg", "30", "--knots", "40", "-o",
                          str(tmp_path / "b.json")], capsys)
    assert code == 0 and "rad was meant" not in err


def _with(flag, value):
    argv = list(BASE)
    i = argv.index(flag)
    argv[i + 1] = value
    return argv


@pytest.mark.parametrize("argv,word", [
    (["plan", "turn", "--dx", "0.1", "-o", "p.json"], "--dx"),          # was silently ignored
    (["plan", "recenter", "--angle-deg", "30", "-o", "p.json"], "--angle-deg"),
    # was silently ignored, the file's task reading the side (a transfer to the right "left")
    (["plan", "transfer", "--side", "left", "--dx", "0.1", "-o", "p.json"], "--side"),
    (["plan", "recenter", "--side", "right", "-o", "p.json"], "--side"),
    (_with("--mu", "-1"), "mu"),
    (_with("--mu", "nan"), "--mu"),
    (_with("--mu", "abc"), "--mu"),
    (_with("--alpha-deg", "190"), "alpha"),
    (_with("--alpha-deg", "0"), "alpha"),
    (_with("--aspect", "0.5"), "aspect"),
    (BASE + ["--fos", "0.5"], "fos"),
    (["slip-limit", "--aspect", "2.9", "--mu", "0.2"], "--alpha-deg"),
    (["slip-limit"], "required"),
    (["no-such-command"], "no-such-command"),
    ([], "required"),
    (["slip-curve", "--mu", "0.1,0.2,...", "-o", "x.png"], "--mu"),
    (["slip-curve", "--mu", "0.3,0.2,...,0.9", "-o", "x.png"], "--mu"),
])
def test_bad_arguments_exit_2_with_one_line(argv, word, capsys):
    code, out, err = run(argv, capsys)
    assert code == 2
    assert out == ""
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert word in lines[0]
    assert lines[0].startswith("cradle")


@pytest.mark.parametrize("command", [[], ["slip-limit"], ["slip-curve"], ["compare-table"],
                                     ["demo"]])
def test_help_exits_0(command, capsys):
    code, out, err = run(command + ["--help"], capsys)
    assert code == 0
    assert "usage: cradle" in out
    assert err == ""
    if command:
        assert command[0] in out


@pytest.mark.parametrize("text", ["0.1,,0.2", "0.1,0.2,", ",0.1", " , "])
def test_a_list_with_an_empty_item_is_refused(text):
    """Found by a hostile sweep: "--mu 0.1,,0.2" dropped the empty item without a word."""
    with pytest.raises(argparse.ArgumentTypeError, match="empty item"):
        floats(text)


def test_floats_progression():
    assert floats("0.1,0.2,...,0.9") == pytest.approx([0.1 * k for k in range(1, 10)], abs=1e-12)
    assert floats("0.5, 1.5") == [0.5, 1.5]
    assert floats("0.05,0.1,0.2,...,0.4") == pytest.approx([0.05, 0.1, 0.2, 0.3, 0.4])


@pytest.mark.parametrize("text, words", [
    ("0.5,0.6,...,0.65", "the end 0.65 is not on the progression 0.5, 0.6, 0.7, ..."),
    ("0.2,0.4,...,0.5", "the end 0.5 is not on the progression"),
    ("0.1,0.2,...,0.15", "the end 0.15 comes before the second value 0.2"),
    ("0.3,0.2,...,0.9", "the progression must increase"),
])
def test_a_progression_whose_end_it_does_not_reach_exactly_is_refused(text, words):
    """Found by a hostile test: 0.5,0.6,...,0.65 listed 0.7, beyond the end (1.5 steps
    rounded up), 0.2,0.4,...,0.5 stopped at 0.4, and 0.1,0.2,...,0.15 was told "must
    increase"."""
    with pytest.raises(argparse.ArgumentTypeError, match=re.escape(words)):
        floats(text)


def test_slip_curve_writes_png_and_csv(tmp_path, capsys):
    png, table = tmp_path / "tmp" / "fig.png", tmp_path / "tmp" / "out.csv"
    code, out, err = run(["slip-curve", "--aspect", "2.9", "--mu", "0.1,0.2,...,0.9",
                          "-o", str(png), "--csv", str(table)], capsys)
    assert code == 0, err
    assert str(png) in out and str(table) in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    with table.open() as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert len(header) == 10
    assert header[0] == "phi_deg" and header[2] == "alpha_max_deg_mu_0.2"
    assert all(len(r) == 10 for r in body)
    assert len(body) == 90  # phi = 0, 1, ..., 89 deg
    first = [float(v) for v in body[0]]
    assert first[0] == 0.0
    assert all(179.0 < v <= 180.0 for v in first[1:])
    row40 = next(r for r in body if float(r[0]) == 40.0)
    expect = math.degrees(float(slip.alpha_max(2.9, [0.2], [math.radians(40)])[0, 0]))
    assert float(row40[2]) == pytest.approx(expect, abs=1e-5)
    # the mu = 0.2 curve falls with phi from 13 to 50 deg; near 90 deg the body is
    # symmetric again and every alpha holds
    mu02 = np.array([float(r[2]) for r in body[13:51]])
    assert np.all(np.diff(mu02) < 0)
    assert float(body[-1][2]) > 170.0


def test_slip_curve_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, out, err = run(["slip-curve", "--mu", "0.2", "--phi-step-deg", "30",
                          "-o", str(blocker / "fig.png")], capsys)
    assert code == 2
    lines = err.strip().split("\n")
    assert len(lines) == 1 and "cannot write" in lines[0]
    assert "Traceback" not in err


@pytest.fixture
def compare_json(shared_compare_table):
    """``cradle compare-table --json``, the comparison itself computed once per run
    (tests/conftest.py shared_compare_table): the command prints it whole."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["compare-table", "--json"])
    assert code == 0
    data = json.loads(out.getvalue())
    assert data == shared_compare_table
    return data


def test_compare_table_json(compare_json):
    d = compare_json
    assert {"rows", "rms_deg_at_measured_mu", "fitted_mu", "rms_deg_at_fitted_mu"} <= set(d)
    rows = d["rows"]
    assert len(rows) == 9
    for r in rows:
        assert set(r) == {"alpha_deg", "measured_phi_max_deg", "model_phi_max_deg", "error_deg"}
        assert r["error_deg"] == pytest.approx(r["model_phi_max_deg"] - r["measured_phi_max_deg"],
                                               abs=2e-3)
    assert [r["alpha_deg"] for r in rows] == [40, 45, 50, 55, 60, 65, 70, 80, 85]
    rms = math.sqrt(sum(r["error_deg"] ** 2 for r in rows) / len(rows))
    assert d["rms_deg_at_measured_mu"] == pytest.approx(rms, abs=1e-2)
    assert d["rms_deg_at_fitted_mu"] <= d["rms_deg_at_measured_mu"]
    assert d["fitted_mu"] > 0


def test_compare_table_model_values(compare_json):
    model = np.degrees(slip.phi_max(2.9, 0.2, np.radians([r["alpha_deg"]
                                                          for r in compare_json["rows"]])))
    got = [r["model_phi_max_deg"] for r in compare_json["rows"]]
    assert got == pytest.approx(model, abs=1e-3)


# ------------------------------------------------------------------ the installed script
def _script(*args):
    env = dict(os.environ)
    env.pop("CRADLE_DEBUG", None)
    return subprocess.run([str(CRADLE), *args], capture_output=True, text=True, timeout=120,
                          env=env)


@pytest.mark.skipif(not CRADLE.exists(), reason="cradle script not installed in this venv")
def test_installed_script_good_and_bad():
    ok = _script("slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "40", "--json")
    assert ok.returncode == 0, ok.stderr
    expect = math.degrees(float(slip.phi_max(2.9, 0.2, math.radians(40))))
    assert json.loads(ok.stdout)["phi_max_deg"] == pytest.approx(expect, abs=1e-6)
    for args in (("slip-limit", "--aspect", "2.9", "--mu", "-1", "--alpha-deg", "40"),
                 ("slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "190"),
                 ("bogus",)):
        bad = _script(*args)
        assert bad.returncode == 2
        assert "Traceback" not in bad.stderr
        assert len(bad.stderr.strip().split("\n")) == 1
        assert bad.stdout == ""


def test_version(capsys):
    code, out, _ = run(["--version"], capsys)
    assert code == 0 and out.startswith("cradle ")


# ------------------------------------------------------------------ bounded option values
@pytest.mark.parametrize("argv, words", [
    (["slip-curve", "--phi-step-deg", "0", "-o", "x.png"], ["--phi-step-deg", "outside"]),
    (["slip-curve", "--phi-step-deg", "-1", "-o", "x.png"], ["outside"]),
    (["slip-curve", "--phi-step-deg", "1e-9", "-o", "x.png"], ["outside"]),
    # a hostile test: 0.01 ran about 9 minutes, a Ctrl-C seen only after 28-35 s
    (["slip-curve", "--phi-step-deg", "0.01", "-o", "x.png"], ["outside"]),
    (["slip-curve", "--mu", "0.1,0.2,...,1e9", "-o", "x.png"], ["more than 100"]),
    (["slip-curve", "--mu", "1e300", "-o", "x.png"], ["--mu", "[0.01, 2]"]),
    (["slip-limit", "--aspect", "1e308", "--mu", "0.2", "--alpha-deg", "40"], ["--aspect"]),
    (["slip-limit", "--aspect", "2", "--mu", "1e300", "--alpha-deg", "40"], ["--mu"]),
    (["plan", "turn", "--knots", "0", "-o", "p.json"], ["--knots", "outside"]),
    (["plan", "turn", "--knots", "-3", "-o", "p.json"], ["--knots", "outside"]),
    (["plan", "turn", "--knots", "100000", "-o", "p.json"], ["--knots", "outside"]),
    (["plan", "turn", "--knots", "1.5", "-o", "p.json"], ["--knots", "whole number"]),
    (["plan", "turn", "--fos", "1e9", "-o", "p.json"], ["--fos"]),
    (["plan", "transfer", "--dx", "1e9", "-o", "p.json"], ["--dx"]),
    (["plan", "turn", "--angle-deg", "0", "-o", "p.json"], ["--angle-deg"]),
    (["show", "p.json", "--fps", "0", "-o", "x.png"], ["--fps", "outside"]),
    (["schedule", "s.toml", "--time-scale", "0"], ["--time-scale"]),
    (["schedule", "s.toml", "--time-scale", "nan"], ["--time-scale"]),
])
def test_degenerate_option_values_are_usage_errors(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(argv, capsys)
    assert code == 2 and out == ""
    lines = err.strip().split("\n")
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not list(tmp_path.iterdir())          # nothing written


def test_floats_bounds_its_work():
    assert floats("0.1,0.2,...,0.5") == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    for bad in ("0.1,0.2,...,1e9", ",".join(["1"] * 101), "0.1,0.2,...,nan", "1e999",
                "0," * 5000):
        with pytest.raises(Exception) as info:
            floats(bad)
        assert type(info.value).__name__ == "ArgumentTypeError"


def test_failed_companion_leaves_no_picture(tmp_path, capsys):
    """slip-curve -o ok.png --csv <unwritable>: neither file under its final name."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    png = tmp_path / "ok.png"
    code, out, err = run(["slip-curve", "--mu", "0.2", "--phi-step-deg", "30", "-o", str(png),
                          "--csv", str(blocker / "x.csv")], capsys)
    assert code == 2 and "cannot write" in err and str(blocker / "x.csv") in err
    assert ".part" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]     # no ok.png, no temporaries
    code, out, err = run(["slip-curve", "--mu", "0.2", "--phi-step-deg", "30",
                          "-o", str(blocker / "x.png"), "--csv", str(tmp_path / "ok.csv")], capsys)
    assert code == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    code, out, err = run(["slip-curve", "--mu", "0.2", "--phi-step-deg", "30", "-o", str(png),
                          "--csv", str(tmp_path / "ok.csv")], capsys)
    assert code == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "ok.csv", "ok.png"]


def test_show_failing_gif_leaves_no_picture(turn_plan_file, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, out, err = run(["show", str(turn_plan_file), "-o", str(tmp_path / "plan.png"),
                          "--gif", str(blocker / "a.gif")], capsys)
    assert code == 2 and "cannot write" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("reader", ["head -1", "true"])
def test_json_output_into_a_closed_pipe_is_not_an_error(reader):
    """``cradle slip-limit ... --json | head -1``: the reader goes away early (``true``: before
    anything is written); no internal error, no traceback, exit 0 (cradle's own status, not
    the reader's). The pipe does not depend on the command: slip-limit answers in a second,
    where compare-table searched for ~15 s before writing the same kind of JSON."""
    cradle = f"{sys.executable} -m runtime.cli slip-limit --aspect 2.9 --mu 0.2 --alpha-deg 40 --json"
    proc = subprocess.run(["bash", "-c", f"{cradle} | {reader}; exit ${{PIPESTATUS[0]}}"],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ("{" if reader.startswith("head") else "")
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert proc.stderr == ""


def test_json_output_into_a_full_disk_says_so():
    """``--json > /dev/full``: the result cannot be written; one line on stderr says so (the
    exit code is the command's own: it did its work), no traceback."""
    cradle = f"{sys.executable} -m runtime.cli slip-limit --aspect 2.9 --mu 0.2 --alpha-deg 40 --json"
    proc = subprocess.run(["bash", "-c", f"{cradle} > /dev/full"], capture_output=True,
                          text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert proc.returncode == 0
    assert proc.stderr == ("cradle: cannot write the JSON result to standard output: "
                           "No space left on device\n")


@pytest.mark.parametrize("value", ["-1e1", "-2.5E-3", "-.5", "-20"])
def test_a_negative_number_with_an_exponent_is_a_value(value):
    """argparse took "-1e1" for an option ("expected one argument"); -20 and -.5 it knew."""
    from planner.commandline import Parser

    p = Parser(prog="t")
    p.add_argument("--by-deg", type=float)
    assert p.parse_args(["--by-deg", value]).by_deg == float(value)


def test_plan_warns_of_each_limit_less_conservative_than_its_default(tmp_path, capsys):
    """``gamma_rate = 18`` in a limits file (meant as degrees, read as radians: 5.7 times the
    default roller speed) planned VALID without a word; now the plan still runs (the value
    is plausible) but stderr names the limit, the default and the _deg key."""
    lim = tmp_path / "limits.toml"
    lim.write_text("gamma_rate = 18.0\n")
    code, out, err = run(["plan", "turn", "--angle-deg", "10", "--limits", str(lim), "-o",
                          str(tmp_path / "p.json")], capsys)
    assert code == 0
    warning = [line for line in err.splitlines() if "limits.gamma_rate" in line]
    assert len(warning) == 1
    assert "WARNING" in warning[0] and "5.73 times" in warning[0]
    assert "gamma_rate_deg = 18" in warning[0]


@pytest.mark.parametrize("text", ["1_5", "1_000", "_1"])
def test_a_number_with_an_underscore_is_refused(text):
    """Found by a hostile test: Python reads ``1_5`` as 15, and ``--by-deg 1_5`` (a typo)
    jogged 15 degrees."""
    from planner.commandline import number

    with pytest.raises(argparse.ArgumentTypeError, match="no '_' in a number"):
        number(text)
    assert number("1.5") == 1.5 and number("-2e-3") == -2e-3


def test_json_output_holds_no_nan(capsys):
    """Found by following the docs: ``cradle check --json`` of an invalid plan printed
    ``"t_s": NaN``, which is not JSON (strict parsers refuse it). Every non-finite number
    of a --json result is null."""
    import numpy as np

    from planner.commandline import emit

    emit({"t_s": float("nan"), "x": [1.0, float("inf"), np.float64(-np.inf)],
          "a": np.array([0.5, np.nan]), "n": 3, "ok": True}, True, "")
    out = capsys.readouterr().out

    def refuse(constant):
        raise ValueError(constant)

    assert json.loads(out, parse_constant=refuse) == {
        "t_s": None, "x": [1.0, None, None], "a": [0.5, None], "n": 3, "ok": True}

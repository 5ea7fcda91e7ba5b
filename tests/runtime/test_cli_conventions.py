"""The ``cradle`` command's conventions, walked over every command: each number an option
takes names its unit in its help, one concept has one option name (and one help text)
in every command, the README lists every command, and the numbers the commands print are
labelled with their unit or say they are dimensionless."""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import re
from pathlib import Path

import pytest

from planner.cli import plan_text, violation_text
from runtime.cli import build_parser, main
from runtime.commands import schedule_summary_text, schedule_text
from runtime.commissioning import plan_summary_text
from runtime.schedule import Schedule, ScheduleRunner, Step

README = Path(__file__).resolve().parents[2] / "README.md"
UNIT = re.compile(r"\[[^\]]+\]")
NUMERIC_TYPES = {"number", "integer", "floats"}


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(p: argparse.ArgumentParser):
    for a in p._actions:
        if a.option_strings and a.help != argparse.SUPPRESS and not isinstance(
                a, (argparse._HelpAction, argparse._VersionAction)):
            yield a


def test_every_numeric_option_names_its_unit():
    bare = [f"{name} {a.option_strings[-1]}" for name, p in _commands().items()
            for a in _options(p)
            if getattr(a.type, "__name__", None) in NUMERIC_TYPES and not UNIT.search(a.help or "")]
    assert not bare, f"numeric options without a [unit] in their help: {bare}"


def test_every_option_has_help_and_dashed_names():
    missing = [f"{name} {a.option_strings[-1]}" for name, p in _commands().items()
               for a in _options(p) if not a.help]
    assert not missing, f"options without help: {missing}"
    for name, p in _commands().items():
        for a in _options(p):
            for opt in a.option_strings:
                assert re.fullmatch(r"-[a-z]|--[a-z][a-z0-9-]*", opt), (name, opt)


# an option given to several commands means the same there: the same help text
SAME_HELP = ("--tracker", "--motors", "--scenario", "--limits", "--config", "--log-level",
             "--verbose", "--device", "--yes")


@pytest.mark.parametrize("option", SAME_HELP)
def test_one_concept_one_option(option):
    helps = {name: a.help for name, p in _commands().items() for a in _options(p)
             if option in a.option_strings}
    assert helps, option
    texts = set(helps.values())
    if option == "--yes":     # execute moves a plan, schedule starts a programme
        texts = {t.split(" without asking")[1] for t in texts}
    assert len(texts) == 1, helps


def test_bed_is_the_geometry_and_device_the_bed_that_runs():
    cmds = _commands()
    plan_bed = next(a for a in _options(cmds["plan"]) if "--bed" in a.option_strings)
    assert "bed TOML" in plan_bed.help
    for name in ("execute", "schedule"):
        shown = {o for a in _options(cmds[name]) for o in a.option_strings}
        assert "--device" in shown and "--bed" not in shown
    # the serial bed's commands all take the same ports
    for name in ("execute", "schedule", "status", "home", "jog", "clear-faults"):
        shown = {o for a in _options(cmds[name]) for o in a.option_strings}
        assert {"--tracker", "--motors", "--config", "--json"} <= shown, name


def test_the_readme_lists_every_command():
    text = README.read_text()
    listed = set(re.findall(r"^cradle (?:--config \S+ )?([a-z-]+)", text, re.M))
    missing = sorted(set(_commands()) - listed)
    assert not missing, f"README.md's command list leaves out: {missing}"


@pytest.mark.parametrize("name", sorted(_commands()))
def test_every_command_help_runs(name):
    out = io.StringIO()
    with pytest.raises(SystemExit) as info, contextlib.redirect_stdout(out):
        main([name, "--help"])
    assert info.value.code == 0 and f"usage: cradle {name}" in out.getvalue()
    assert "--log-level" in out.getvalue()


# ------------------------------------------------------------------ printed numbers
UNITS = ("mm", "m", "deg", "deg/s", "s", "ms", "N", "kg", "h", "min", "%", "times real time",
         "control ticks", "turns", "re-centrings", "limit violations", "log lines", "step",
         "run(s)", "frames", "trips", "of", "overdue", "deg)", "without FoS", "with FoS")
DIMENSIONLESS = ("mu =", "mu >=", "mu <=", "a/b =", "FoS =", "FoS", "without", "dimensionless",
                 "residual", "mu", "step", "with FoS >=")
NUMBER = re.compile(r"(?<![\w./=-])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.])")


def unlabelled(text: str) -> list[str]:
    """The numbers in ``text`` followed by no unit and not preceded by a dimensionless
    name (paths and times of day aside)."""
    bad = []
    for m in NUMBER.finditer(text):
        after = text[m.end():m.end() + 20].lstrip(" (")
        before = text[max(0, m.start() - 14):m.start()]
        if any(after.startswith(u) for u in UNITS) or any(d in before for d in DIMENSIONLESS):
            continue
        bad.append(f"{m.group()!r} in ...{text[max(0, m.start() - 30):m.end() + 20]}...")
    return bad


def _out(argv) -> str:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert main(argv) in (0, 4), err.getvalue()
    return out.getvalue()


def test_the_detector_finds_a_bare_number():
    found = unlabelled("exceeds by 0.05 at t = 1.20 s")
    assert len(found) == 1 and found[0].startswith("'0.05' in")
    assert unlabelled("final error 1.2 mm, mu = 0.2, 3 of 4 turns") == []


def test_slip_limit_and_table_numbers_are_labelled(shared_compare_table):
    # the comparison itself computed once per run (tests/conftest.py shared_compare_table)
    assert not unlabelled(_out(["slip-limit", "--aspect", "2.9", "--mu", "0.2", "--alpha-deg", "40"]))
    table = _out(["compare-table"]).splitlines()
    # the table's rows are columns under a header with their unit: [deg] in the title
    assert "[deg]" in table[0]
    assert not unlabelled("\n".join(table[-2:]))


def test_check_and_plan_numbers_are_labelled(turn_plan_file, turn_plan):
    assert not unlabelled(_out(["check", str(turn_plan_file)]))
    s = turn_plan.summary
    text = plan_text(s, "plan.json")
    assert not unlabelled(text)
    assert f"duration {s['duration_s']:.2f} s" in text and "dimensionless" in text
    assert not unlabelled(plan_summary_text(turn_plan.doc))


def test_violations_carry_their_unit():
    assert violation_text({"limit": "theta_rate_1", "excess": 0.05, "t_s": 1.2}) == \
        "theta_rate_1: exceeds its limit by 5 % of the limit at t = 1.20 s"
    assert violation_text({"limit": "slip", "excess": 0.0021, "t_s": math.nan}) == \
        "slip: the replayed patient slides 2.10 mm in all"
    for v in ({"limit": "clearance", "excess": 0.5, "t_s": 0.3},
              {"limit": "replay_unconverged", "excess": 1e-3, "t_s": 2.0}):
        assert not unlabelled(violation_text(v)), violation_text(v)


def test_schedule_numbers_are_labelled(tmp_path, planner):
    schedule = Schedule((Step("supine", math.radians(30), 600.0), Step("left", math.radians(30), 600.0)),
                        7200.0)
    runner = ScheduleRunner(schedule, time_scale=1e9, log_dir=tmp_path, planner=planner)
    runner.request_stop("operator stop (SIGINT)")
    d = runner.run().to_dict()
    d["log_dir"] = str(tmp_path)
    text = schedule_text(d)
    assert text.startswith("schedule stopped: operator stop (SIGINT) after 0.00 h of bed time")
    assert not unlabelled(text.replace(str(tmp_path), "DIR"))
    summary = schedule_summary_text(schedule)
    assert summary == "2 step(s) (supine for 10 min, left 30 deg for 10 min) repeated for 2 h"
    assert not unlabelled(summary)

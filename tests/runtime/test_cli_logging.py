"""Diagnostics through :mod:`logging` (planner.commandline.run): on stderr at the level
asked for (``--log-level``, ``-v``/``-vv``, before or after the command's name), nothing
extra by default, and never on stdout, where ``--json`` output goes."""

from __future__ import annotations

import contextlib
import io
import json
import logging

import pytest
from cradle_in_process import run_cradle

from runtime.cli import main


@pytest.fixture(autouse=True)
def _no_configuration(tmp_path, monkeypatch):
    """No cradle.toml in the working directory or the user's configuration folder."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))


@pytest.mark.parametrize("flags", [
    pytest.param(["-vv"], id="vv-after"),
    pytest.param(["--log-level", "debug"], id="log-level-after"),
    pytest.param(["BEFORE", "-v", "-v"], id="vv-before"),
])
def test_a_diagnostic_appears_at_the_debug_level(tmp_path, flags):
    argv = ["execute", str(tmp_path / "missing.json")]
    argv = ([*flags[1:], *argv] if flags[0] == "BEFORE" else [*argv, *flags])
    code, out, err = run_cradle(argv)
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert any(ln.startswith("cradle INFO runtime.config: no configuration file") for ln in lines), err
    assert any(ln.startswith("cradle DEBUG ") for ln in lines), err
    assert lines[-1].startswith("cradle execute: error: ") and "missing.json" in lines[-1]


def test_nothing_extra_by_default(tmp_path):
    code, out, err = run_cradle(["execute", str(tmp_path / "missing.json")])
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("cradle execute: error: ")


def test_info_level_leaves_out_debug(tmp_path):
    """-v shows which configuration was read (found by following the docs: README says -v
    shows it, and -v showed nothing: every diagnostic was at the debug level)."""
    code, out, err = run_cradle(["execute", str(tmp_path / "missing.json"), "-v"])
    assert code == 2 and "DEBUG" not in err and err.count("\n") == 2
    assert err.startswith("cradle INFO runtime.config: no configuration file")


def test_json_stdout_stays_json_at_the_debug_level(turn_plan_file):
    """``execute --dry-run --json -vv`` on the virtual bed: stdout is one JSON document,
    the diagnostics are all on stderr; without -vv stderr is empty."""
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--dry-run", "--json", "-vv"])
    assert code == 0, err
    d = json.loads(out)
    assert d["verified"] is True and d["motors_driven"] is False
    assert "cradle DEBUG" in err and "cradle DEBUG" not in out
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--dry-run", "--json"])
    assert code == 0 and err == "" and json.loads(out)["bed"] == "sim"


def test_the_handler_is_removed_after_the_command(tmp_path):
    before = [list(logging.getLogger(n).handlers) for n in ("planner", "runtime")]
    run_cradle(["execute", str(tmp_path / "missing.json"), "-vv"])
    assert [list(logging.getLogger(n).handlers) for n in ("planner", "runtime")] == before


def test_unknown_log_level_is_a_usage_error(tmp_path):
    with pytest.raises(SystemExit) as info, contextlib.redirect_stderr(io.StringIO()) as err:
        main(["execute", "plan.json", "--log-level", "chatty"])
    assert info.value.code == 2 and "--log-level" in err.getvalue()

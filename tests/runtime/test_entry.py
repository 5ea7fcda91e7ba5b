"""The console script's entry point (runtime/entry.py): a Ctrl-C while ``cradle`` imports
its modules or builds its parser is one line and exit 130, never a traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from runtime import entry

CHILD = ("import sys; from runtime.entry import main; sys.stderr.write('ready\\n'); "
         "sys.stderr.flush(); sys.exit(main(['plan', 'turn', '--angle-deg', '80', '--fos', '3', "
         "'-o', 'x.json']))")
"""The console script's two lines (the import of :mod:`runtime.entry`, light, is the only
part outside the guard), with a line to say the guard is reached."""


@pytest.fixture(autouse=True)
def _sigint_handler_restored():
    """entry.main installs the process's handlers (it is the top of a process): put the
    test process's own back after each test."""
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def test_an_interrupt_before_the_command_runs_is_one_line_and_130(monkeypatch, capsys):
    import runtime.cli

    def interrupted(argv=None):
        raise KeyboardInterrupt
    monkeypatch.setattr(runtime.cli, "main", interrupted)
    assert entry.main(["plan", "turn"]) == 130
    err = capsys.readouterr().err
    assert err == "cradle: interrupted\n"


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.15, 0.3, 0.45, 0.6])
def test_ctrl_c_at_any_moment_of_a_plan_is_exit_130_and_no_output(tmp_path, delay_s):
    """A real SIGINT at several moments after the entry point is imported, into a request
    whose largest-turn search takes about a second (the import of the command takes about
    0.1 s, building the parser as long again, then the NLP, the solves and the checks):
    before, the first 0.2 s ended in a KeyboardInterrupt traceback (exit -2 or 1), and later,
    CasADi turning the KeyboardInterrupt into an exception of its own, in a saved plan
    (exit 0) or an internal error (exit 70): measured on a plain turn, 6 and 4 of 24."""
    _interrupted_plan(tmp_path, signal.SIGINT, delay_s)
    assert not (tmp_path / "x.json").exists()


def _interrupted_plan(tmp_path, sig: int, delay_s: float) -> None:
    """:data:`CHILD` in ``tmp_path``, sent ``sig`` ``delay_s`` seconds after its guard is
    reached (the signal's default disposition in the child): exit 130, one line, no
    traceback."""
    p = subprocess.Popen([sys.executable, "-c", CHILD], cwd=tmp_path, stderr=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(sig, signal.SIG_DFL))
    assert p.stderr is not None
    assert p.stderr.readline() == "ready\n"
    time.sleep(delay_s)
    os.kill(p.pid, sig)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1] in ("cradle: interrupted",
                                            "cradle plan: interrupted")


@pytest.mark.parametrize("delay_s", [0.05, 0.3, 0.6])
def test_sigterm_ends_a_plan_as_a_ctrl_c_does_and_leaves_no_file(tmp_path, delay_s):
    """Found by a hostile test: SIGTERM (``timeout``, a process manager) killed ``cradle
    plan`` outright, exit 143 (a code the README does not give), no word, and now and then
    its temporary output beside the plan (``.x.json.XXXX.tmp``, 430 kB, never renamed). It
    is taken as a Ctrl-C: one line, exit 130, nothing left in the folder."""
    _interrupted_plan(tmp_path, signal.SIGTERM, delay_s)
    assert list(tmp_path.iterdir()) == []


def test_once_the_command_has_returned_a_ctrl_c_does_not_change_its_exit_code(monkeypatch):
    """A second Ctrl-C that comes after a fast controlled stop has ended the command (a
    virtual schedule at a large time scale is over in 50 ms) killed the exiting process
    (exit -2 instead of 5): SIGINT is ignored once the command has returned."""
    import runtime.cli

    monkeypatch.setattr(runtime.cli, "main", lambda argv=None: 5)
    previous = signal.getsignal(signal.SIGINT)
    try:
        assert entry.main(["schedule", "x.toml"]) == 5
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)       # ignored: no KeyboardInterrupt
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_ctrl_c_lost_during_the_imports_still_ends_the_command(monkeypatch, capsys):
    """The Ctrl-C arrives once the console script's guard is in place and is swallowed
    where Python can only print it: the command is not run, one line and exit 130."""
    import runtime.cli
    from planner import interrupts

    ran = []
    monkeypatch.setattr(runtime.cli, "main", lambda argv=None: ran.append(argv) or 3)
    real_install = interrupts.install

    def install_then_ctrl_c():
        done = real_install()
        interrupts._requested = True       # on_sigint's note; the KeyboardInterrupt lost
        return done
    monkeypatch.setattr(interrupts, "install", install_then_ctrl_c)
    assert entry.main(["plan", "turn"]) == 130
    assert ran == []
    assert capsys.readouterr().err == "cradle: interrupted\n"

"""A Ctrl-C inside IPOPT is not lost (planner.interrupts): CasADi catches the
KeyboardInterrupt raised in an NLP function and ends the solve as failed; around the solver
call, interruptible() raises it once the solver has returned."""

from __future__ import annotations

import importlib.machinery
import os
import signal
import time

import casadi as ca
import pytest

from planner.interrupts import interruptible


class SelfInterrupting(ca.Callback):
    """f(x) = (x - 1)^2 that sends this process a SIGINT on its third evaluation: the
    KeyboardInterrupt is raised inside IPOPT's loop, as a Ctrl-C during a plan's solve."""

    def __init__(self):
        ca.Callback.__init__(self)
        self.calls = 0
        self.construct("self_interrupting", {"enable_fd": True})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def eval(self, arg):
        self.calls += 1
        if self.calls == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return [(arg[0] - 1) ** 2]


def solve_with_a_sigint():
    f = SelfInterrupting()
    x = ca.MX.sym("x")
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f(x)},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                       "hessian_approximation": "limited-memory"}})
    solver(x0=5.0)
    return solver.stats()["return_status"]


def test_casadi_swallows_a_ctrl_c_inside_ipopt():
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert solve_with_a_sigint() == "NonIpopt_Exception_Thrown"     # no KeyboardInterrupt


def test_around_the_solver_the_ctrl_c_is_raised_after_it_returns(tmp_path):
    from planner import interrupts, planfile

    with pytest.raises(KeyboardInterrupt):
        with interruptible():
            solve_with_a_sigint()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    # outside a command (the API, a notebook) nothing is remembered after it: before, every
    # later save raised KeyboardInterrupt (test_public_api's after this module, one worker)
    assert not interrupts.requested()
    planfile.write_atomically(tmp_path / "p.json", "{}", "plan")
    assert (tmp_path / "p.json").read_text() == "{}"


def test_a_program_s_own_sigint_handler_is_left_alone():
    seen = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        with interruptible():
            os.kill(os.getpid(), signal.SIGINT)
        assert seen == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, old)


def test_a_ctrl_c_that_ended_the_call_in_another_exception_is_raised_as_the_interrupt():
    """What a SIGINT becomes inside a call may be another exception (a compiler that the
    terminal's Ctrl-C killed too: CalledProcessError; CasADi's RuntimeError): the caller's
    ``except`` of those must not take the user's interrupt for a failure."""
    import subprocess
    import time

    with pytest.raises(KeyboardInterrupt):
        try:
            with interruptible():
                try:
                    os.kill(os.getpid(), signal.SIGINT)    # the terminal signals us ...
                    time.sleep(1.0)
                except KeyboardInterrupt:    # ... inside the call, which makes it a failure
                    raise subprocess.CalledProcessError(-2, "gcc") from None
        except (OSError, subprocess.SubprocessError, RuntimeError):
            pytest.fail("the Ctrl-C was taken for a failed compile")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    with pytest.raises(subprocess.CalledProcessError):                     # no SIGINT: as is
        with interruptible():
            raise subprocess.CalledProcessError(1, "gcc")


def test_after_a_ctrl_c_no_output_is_committed(tmp_path, monkeypatch):
    """A Ctrl-C remembered (planner.interrupts.on_sigint): the plan, the picture and the
    table writers raise KeyboardInterrupt instead of renaming their temporary file, and
    remove it; nothing is left under the final name or beside it."""
    from planner import interrupts, planfile
    from planner.commandline import write_csv

    monkeypatch.setattr(interrupts, "_requested", True)
    with pytest.raises(KeyboardInterrupt):
        planfile.write_atomically(tmp_path / "p.json", "{}", "plan")
    with pytest.raises(KeyboardInterrupt):
        write_csv(tmp_path / "t.csv", ["a"], [[1]])
    import matplotlib

    matplotlib.use("Agg")
    from planner.plots import pyplot, save_figure

    with pytest.raises(KeyboardInterrupt):
        save_figure(pyplot().figure(), tmp_path / "f.png")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("failure", ["runtime", "system", "infeasible", "done"])
def test_a_ctrl_c_that_casadi_turned_into_an_error_is_exit_130(monkeypatch, capsys, failure):
    """CasADi turns a KeyboardInterrupt raised inside its calls into a RuntimeError or a
    SystemError, which the planner could take for a failed solve (then exit 3, or a plan
    saved with exit 0) or report as an internal error (exit 70). Once a Ctrl-C has been
    received, the command's end is 'interrupted', exit 130, whatever it became."""
    import argparse

    from planner import commandline, interrupts
    from planner.feasibility import PlanInfeasible

    def command(args):
        interrupts._requested = True          # as on_sigint does
        if failure == "runtime":
            raise RuntimeError("KeyboardInterruptException")
        if failure == "system":
            raise SystemError("DM.__array__ returned a result with an exception set")
        if failure == "infeasible":
            raise PlanInfeasible("turn by 30.0 deg", ["solver"])
        return 0

    monkeypatch.setattr(interrupts, "_requested", False)
    args = argparse.Namespace(command="plan", func=command, json=False)
    assert commandline._run_command(args) == 130
    assert capsys.readouterr().err == "cradle plan: interrupted\n"


def test_after_a_ctrl_c_no_result_is_printed(monkeypatch, capsys):
    """compare-table --json printed its whole result after a swallowed Ctrl-C (exit 130)."""
    from planner import interrupts
    from planner.commandline import emit

    monkeypatch.setattr(interrupts, "_requested", True)
    with pytest.raises(KeyboardInterrupt):
        emit({"a": 1}, True, "a = 1")
    assert capsys.readouterr().out == ""


def test_a_second_ctrl_c_right_after_the_first_is_not_raised_again(monkeypatch):
    """Two Ctrl-Cs 1-10 ms apart: the second interrupted the handling of the first (two
    'interrupted' lines, exit -2). Within REPEAT_WINDOW_S of the first it is only noted."""
    from planner import interrupts

    monkeypatch.setattr(interrupts, "_requested", False)
    with pytest.raises(KeyboardInterrupt):
        interrupts.on_sigint(signal.SIGINT, None)
    interrupts.on_sigint(signal.SIGINT, None)          # no KeyboardInterrupt
    monkeypatch.setattr(interrupts, "_first_at", interrupts._first_at - 2 * interrupts.REPEAT_WINDOW_S)
    with pytest.raises(KeyboardInterrupt):             # much later: raised again
        interrupts.on_sigint(signal.SIGINT, None)


class InterruptedExtensionLoader(importlib.machinery.ExtensionFileLoader):
    """An extension's loader whose initialisation is a Python method (as a C extension's
    init calls back into Python): a real SIGINT arrives while it runs."""

    def __init__(self):
        super().__init__("fake_extension", "fake_extension.so")
        self.finished = False

    def create_module(self, spec):
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 0.2      # Python code runs: the handler is called
        while time.monotonic() < deadline:
            sum(range(100))
        self.finished = True
        return None


def test_a_ctrl_c_while_a_c_extension_initialises_is_raised_after_it(monkeypatch):
    """A KeyboardInterrupt thrown into a C extension's initialisation (pybind11's ruckig)
    aborted the process ("terminate called without an active exception", exit -6, 1 in 150
    Ctrl-Cs at 0.08-0.23 s into cradle plan; exit -11 in the test suite). It is put off
    while the extension initialises and raised soon after, and the Ctrl-C is remembered."""
    from planner import interrupts

    monkeypatch.setattr(interrupts, "_requested", False)
    previous = signal.signal(signal.SIGINT, interrupts.on_sigint)
    loader = InterruptedExtensionLoader()
    try:
        with pytest.raises(KeyboardInterrupt):
            loader.create_module(None)                       # not interrupted inside ...
            assert interrupts.requested()
            time.sleep(1.0)                                  # ... but right after
            pytest.fail("the Ctrl-C was not raised after the extension's initialisation")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert loader.finished
    assert interrupts.in_extension_import(None) is False


def test_a_ctrl_c_before_a_command_inside_the_console_script_s_is_not_forgotten(monkeypatch):
    """A Ctrl-C that Python could only report (raised in a weak reference's callback of the
    import system) while the console script imported the command was forgotten by the
    command's own :func:`command` block: the plan ran to its end (exit 3 instead of 130)."""
    from planner import interrupts

    monkeypatch.setattr(interrupts, "_requested", False)
    monkeypatch.setattr(interrupts, "_commands", 0)
    with interrupts.command():                 # the console script's
        interrupts._requested = True           # on_sigint ran; its KeyboardInterrupt was lost
        with interrupts.command():             # the command's
            assert interrupts.requested()
    assert interrupts._commands == 0
    with interrupts.command():                 # a later command of the same process
        assert not interrupts.requested()


def test_a_line_is_written_with_its_newline_in_one_write():
    """say() hands the stream the line and its newline in one write: print() wrote them
    apart, and a Ctrl-C between the two left the progress line open, so that the command's
    "cradle plan: interrupted" ended that line instead of standing on its own (found by a
    fresh clone's run of test_ctrl_c_at_any_moment_of_a_plan_is_exit_130_and_no_output)."""
    from planner.commandline import progress, say

    class Recorder:
        def __init__(self):
            self.writes = []

        def write(self, text):
            self.writes.append(text)

        def flush(self):
            pass

    r = Recorder()
    say("one line", r)
    assert r.writes == ["one line\n"]
    import contextlib
    import io
    import sys

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        progress("searching the largest turn")
    assert err.getvalue() == "  ... searching the largest turn\n"
    assert sys.stderr is not err

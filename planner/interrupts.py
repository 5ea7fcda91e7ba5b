"""Ctrl-C is not lost inside a solver.

CasADi calls the NLP's functions from IPOPT's C++ loop; a ``KeyboardInterrupt`` raised
there (Python's default SIGINT handler) is caught by CasADi, logged as a warning
("KeyboardInterruptException") and the solve ends with ``NonIpopt_Exception_Thrown``, a
failed solve like any other. Measured on ``cradle plan turn``: a Ctrl-C during the first
IPOPT solve made the planner try its second guess and save a VALID plan (exit 0); during
the largest-turn search it counted as a candidate that does not solve, and the search went
on. :func:`interruptible` notes a SIGINT that arrives while it is active and raises the
``KeyboardInterrupt`` once the solver has returned, also when the call ended in an exception
(what the SIGINT became: CasADi's ``RuntimeError``, or the C compiler that a Ctrl-C at the
terminal killed too, :mod:`planner.nlp_codegen`, :mod:`planner.function_codegen`: measured
before, a Ctrl-C during the first run's compile of the model's functions was taken for a
failed compile and the plan went on, exit 0).
"""

from __future__ import annotations

import importlib.machinery
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

_requested = False
"""Whether a SIGINT has reached :func:`on_sigint` (or :func:`interruptible`) in this
process: it stays so."""


REPEAT_WINDOW_S = 1.0
"""Further SIGINTs within this time of the first [s] are noted, not raised again: the
command is already ending (found by a hostile test: a second Ctrl-C 1-10 ms after the first
interrupted the handling of the first, two "interrupted" lines and exit -2)."""
_first_at = 0.0


def on_sigint(signum, frame) -> None:
    """The command line's SIGINT handler (:func:`install`): Python's default (a
    ``KeyboardInterrupt``), and the Ctrl-C remembered. CasADi turns a ``KeyboardInterrupt``
    raised inside its calls into a ``RuntimeError`` or a ``SystemError``, which code around
    it may take for a failed computation and go on (measured: of 24 Ctrl-Cs at 0.2-1.0 s into
    ``cradle plan``, 6 saved the plan with exit 0 and 4 ended in an internal error, exit 70);
    remembered, it still ends the command (:func:`requested`) and no output is committed
    after it (:func:`before_commit`)."""
    global _requested, _first_at, _deferred
    now = time.monotonic()
    if in_extension_import(frame):
        if not _requested:
            _first_at = now
        _requested = True
        _deferred = True
        _deliver_again()
        return
    if _deferred:
        _deferred = False
    elif _requested and now - _first_at < REPEAT_WINDOW_S:
        return
    if not _requested:
        _first_at = now
    _requested = True
    signal.default_int_handler(signum, frame)


DEFER_S = 0.02
"""How long after a SIGINT that came during a C extension's initialisation it is delivered
again [s] (:func:`in_extension_import`)."""
_deferred = False
"""Whether the next SIGINT is the one :func:`on_sigint` put off (it raises, however soon)."""


def in_extension_import(frame) -> bool:
    """Whether ``frame`` (the Python code a signal interrupted) runs inside the import of a
    C extension module: its initialisation (``create_module`` / ``exec_module`` of an
    :class:`importlib.machinery.ExtensionFileLoader`) calls back into Python, and a
    ``KeyboardInterrupt`` raised there is thrown through C++ that cannot take it. Measured: a
    Ctrl-C 0.15 s into ``cradle plan``, while ``ruckig`` (pybind11) was being imported, ended
    the process with "terminate called without an active exception" (SIGABRT, exit -6) in 1
    of 150 runs, and with a segmentation fault (exit -11) in the test suite."""
    f = frame
    while f is not None:
        code = f.f_code
        if code.co_name in ("create_module", "exec_module") and \
                isinstance(f.f_locals.get("self"), importlib.machinery.ExtensionFileLoader):
            return True
        f = f.f_back
    return False


def _deliver_again() -> None:
    """SIGINT to this process again in :data:`DEFER_S` (from a daemon thread), when the
    extension's import has most likely returned; :func:`on_sigint` puts it off again if not."""
    timer = threading.Timer(DEFER_S, os.kill, (os.getpid(), signal.SIGINT))
    timer.daemon = True
    timer.start()


PYTHON_DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
"""The signals that end a command as a Ctrl-C does (:func:`install`), each with the handler
Python starts with. SIGTERM too: found by a hostile test in session 23, ``timeout -s TERM``
on ``cradle plan`` or ``cradle show`` killed them outright (exit 143, a code the README does
not give, no word said) and left their temporary files (``.s.json.XXXX.tmp``, a 0-byte
``.gif``) beside the output; handled as a Ctrl-C, the temporary files are removed, one line
is said and the exit code is 130."""


def install() -> tuple[int, ...]:
    """:func:`on_sigint` as the handler of each signal of :data:`PYTHON_DEFAULTS` whose
    handler is still Python's own (the main thread of a process that has not chosen another:
    an executor's operator stop installs its own for the motion). The signals it installed
    it for."""
    if threading.current_thread() is not threading.main_thread():
        return ()
    done = []
    for sig, default in PYTHON_DEFAULTS.items():
        if signal.getsignal(sig) is default:
            signal.signal(sig, on_sigint)
            done.append(sig)
    return tuple(done)


_commands = 0
"""How many :func:`command` blocks are open (the console script's around the command's own)."""


@contextmanager
def command() -> Iterator[None]:
    """Around one command: no Ctrl-C remembered at its start (unless it is inside another
    :func:`command`, the console script's, :mod:`runtime.entry`, whose Ctrl-C during the
    imports is the command's too), :func:`on_sigint` installed (:func:`install`) and, if it
    was installed here, Python's default handler back at the end (a command run in a process
    that goes on, a test, leaves no trace). Before, each command forgot a Ctrl-C received
    while the console script imported it: one that Python could only report, raised in a
    weak reference's callback of the import system ("Exception ignored in"), was then lost
    and the plan ran to its end (1 of 400 Ctrl-Cs at 0.08-0.23 s, exit 3 instead of 130)."""
    global _requested, _deferred, _commands
    if _commands == 0:
        _requested = False
        _deferred = False
    _commands += 1
    installed = install()
    try:
        yield
    finally:
        _commands -= 1
        for sig in installed:
            if signal.getsignal(sig) is on_sigint:
                signal.signal(sig, PYTHON_DEFAULTS[sig])


def requested() -> bool:
    """Whether a Ctrl-C has been received (:func:`on_sigint`)."""
    return _requested


def before_commit() -> None:
    """Called before an output is renamed to its final name: after a Ctrl-C, raise
    ``KeyboardInterrupt`` instead (the temporary file is removed, no output is left)."""
    if _requested:
        raise KeyboardInterrupt


_DEFAULTS = (signal.default_int_handler, on_sigint)


@contextmanager
def interruptible() -> Iterator[None]:
    """Around a solver call: a SIGINT received meanwhile raises ``KeyboardInterrupt``
    after the call returns (only where Python's default SIGINT handler or
    :func:`on_sigint` is installed, in the main thread; elsewhere a no-op: a handler of the
    program's own, e.g. the executor's operator stop, keeps its meaning)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # SIGINT where a default handler is installed; SIGTERM where a command made it a Ctrl-C
    previous = {sig: signal.getsignal(sig) for sig in PYTHON_DEFAULTS}
    watched = [sig for sig, h in previous.items()
               if h in _DEFAULTS and (sig == signal.SIGINT or h is on_sigint)]
    if signal.SIGINT not in watched:
        yield
        return
    received: list[int] = []

    def note(signum, frame):
        received.append(signum)
        on_sigint(signum, frame)

    for sig in watched:
        signal.signal(sig, note)
    try:
        yield
    except Exception as exc:    # what the SIGINT turned into (a failed solve, a killed compiler)
        if received:
            raise KeyboardInterrupt from exc
        raise
    finally:
        for sig in watched:
            signal.signal(sig, previous[sig])
        if received and _commands == 0:
            _forget()
    if received:
        raise KeyboardInterrupt


def _forget() -> None:
    """Outside a command (:func:`command`: the API, a notebook) the ``KeyboardInterrupt``
    that :func:`interruptible` raises is the whole answer to a Ctrl-C: nothing is remembered
    after it. Found by a test-order failure: a Ctrl-C during a solve in a notebook left
    :func:`requested` true for good, and every later ``plan.save()`` or ``run.save()``
    raised ``KeyboardInterrupt`` in :func:`before_commit` until the kernel restarted."""
    global _requested, _deferred
    _requested = False
    _deferred = False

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

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def interruptible() -> Iterator[None]:
    """Around a solver call: a SIGINT received meanwhile raises ``KeyboardInterrupt``
    after the call returns (only where Python's default SIGINT handler is installed, in
    the main thread; elsewhere a no-op: a handler of the program's own, e.g. the
    executor's operator stop, keeps its meaning)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    received: list[int] = []

    def note(signum, frame):
        received.append(signum)
        signal.default_int_handler(signum, frame)

    signal.signal(signal.SIGINT, note)
    try:
        yield
    except Exception as exc:    # what the SIGINT turned into (a failed solve, a killed compiler)
        if received:
            raise KeyboardInterrupt from exc
        raise
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if received:
        raise KeyboardInterrupt

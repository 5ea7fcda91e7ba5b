"""SIGINT and SIGTERM as the operator's stop during ``cradle execute`` and ``cradle
schedule``; SIGHUP (the terminal they run in closed: a window shut, an SSH session
dropped) and SIGTSTP (Ctrl-Z) likewise: a suspended executor would stop commanding a
moving bed and leave it to the controller's watchdog, so Ctrl-Z stops the bed instead of
the program.

:class:`OperatorStop` installs handlers for these signals (a context manager: the previous
handlers are restored on exit). The first signal asks the executor's supervisor for a
controlled stop, ``request_stop("operator stop (SIGINT)")``, at the next tick (through
:meth:`OperatorStop.tick_hook`, or at once once a tick has bound the supervisor); the run
then ends like any other controlled stop: a jerk-limited deceleration from the measured
joints to a hold, the reason in the log and the summary, exit 5. Further signals during
the stop are noted and ignored: they never skip or shorten it (no ``KeyboardInterrupt``
is raised). A signal before the first tick (while the plan is replayed or the sensors
are awaited) stops the run at its first tick, before the joints have moved.

SIGHUP: before, a closed terminal killed the process at once, mid-motion (measured: the
virtual bed's run log ended in "tracking" at tick 151, exit -1; on the serial bed only the
controller's watchdog would have held the motors). A process started with SIGHUP ignored
(``nohup``) keeps it ignored: it was asked to outlive its terminal. Output to the closed
terminal is dropped (:func:`planner.commandline.progress`), so the stop is not cut short
by a failed write.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGTSTP)


class OperatorStop:
    """See the module docstring. ``progress`` is told about each signal; ``on_stop`` (if
    given) is called with the reason at the first one (e.g. to end a schedule's dwell)."""

    def __init__(self, progress: Callable[[str], None] | None = None,
                 on_stop: Callable[[str], None] | None = None):
        self.progress = progress or (lambda m: None)
        self.on_stop = on_stop
        self.reason: str | None = None
        self.signals: list[str] = []
        self._supervisor = None
        self._previous: dict = {}

    def _handler(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        self.signals.append(name)
        if self.reason is None:
            self.reason = f"operator stop ({name})"
            self.progress(f"{name}: operator stop requested, stopping the bed")
            if self._supervisor is not None:
                self._supervisor.request_stop(self.reason)
            if self.on_stop is not None:
                self.on_stop(self.reason)
        else:
            self.progress(f"{name}: the controlled stop is already under way")

    def tick_hook(self, executor, t: float) -> None:
        """For ``Executor(tick_hook=...)``: binds the supervisor and passes a pending stop."""
        self._supervisor = executor.supervisor
        # also over another stop's request (a slip's, while the bed holds for its re-plan):
        # the operator's stop is then the one the executor sees, and it is final
        if self.reason is not None and executor.supervisor.stop_requested != self.reason:
            executor.supervisor.request_stop(self.reason)

    def __enter__(self) -> OperatorStop:
        self._previous = {sig: signal.signal(sig, self._handler) for sig in SIGNALS
                          if not (sig == signal.SIGHUP
                                  and signal.getsignal(sig) is signal.SIG_IGN)}   # nohup
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


def leave_signals_to_the_main_thread() -> None:
    """Called first in a thread's target: this thread blocks :data:`SIGNALS`, so that a
    signal sent to the process is delivered to the main thread (Python runs every handler
    there anyway). In a process that runs the tick QP it is needed: while OSQP solves, the
    main thread holds SIGINT back (:mod:`runtime.qp`), and one delivered to another thread
    would meet OSQP's Ctrl-C listener, which takes it."""
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)


def chain(*hooks):
    """One tick hook calling each of ``hooks`` (None skipped) in order."""
    hooks = tuple(h for h in hooks if h is not None)

    def hook(executor, t):
        for h in hooks:
            h(executor, t)

    return hook

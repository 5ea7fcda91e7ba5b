"""Progress lines of a real-time run, printed by a thread of their own.

The control loop reports progress (a stop, a re-plan, the time every two seconds) through a
callable that writes to the terminal. A write to a terminal blocks when the terminal does
not take it: output stopped with Ctrl-S (XOFF), a pager that is not read, a slow remote
session. From the loop, that would hold the tick until the terminal moves again, and on the
serial bed the motor controller's 100 ms watchdog would stop the bed. :class:`BackgroundLines`
queues each line at once and hands it to the real callable from its own thread, in order.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

CLOSE_WAIT_S = 2.0
"""How long :meth:`BackgroundLines.close` waits for the queued lines to be written [s]; a
terminal that takes none in that time keeps the rest (the thread is a daemon)."""


class BackgroundLines:
    """``put(line)`` never waits; a daemon thread calls ``write(line)`` for each, in order.
    :meth:`close` lets the thread write what is queued (at most :data:`CLOSE_WAIT_S`)."""

    def __init__(self, write: Callable[[str], None]):
        self._write = write
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, daemon=True, name="progress-lines")
        self._thread.start()

    def put(self, line: str) -> None:
        """Queue ``line`` (returns at once)."""
        self._queue.put(line)

    def _run(self) -> None:
        from .operator_stop import leave_signals_to_the_main_thread

        leave_signals_to_the_main_thread()
        while (line := self._queue.get()) is not None:
            try:
                self._write(line)
            except Exception:     # a progress line is never worth a failure  # noqa: BLE001
                pass

    def close(self, timeout: float = CLOSE_WAIT_S) -> bool:
        """End the thread after the queued lines; whether it ended within ``timeout`` [s]."""
        self._queue.put(None)
        self._thread.join(timeout)
        return not self._thread.is_alive()

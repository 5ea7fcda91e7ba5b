"""The ``cradle`` console script's entry point: :func:`runtime.cli.main`, imported and run
inside a guard. Importing the command and building its parser take about two tenths of a
second; a Ctrl-C in that time ended the process with a ``KeyboardInterrupt``
traceback and exit -2 (killed by SIGINT) or 1 instead of the one line and exit 130 that
a Ctrl-C later gets (:func:`planner.commandline.run`). SIGTERM is taken as a Ctrl-C
(:data:`planner.interrupts.PYTHON_DEFAULTS`). Only the interpreter's own start-up, before
this module runs, is left outside the guard. Once the command has returned, SIGINT and
SIGTERM are ignored: the exit code is the command's."""

from __future__ import annotations

import signal
import sys

from planner import interrupts

INTERRUPTED = 130
"""Exit code of a Ctrl-C outside a motion (the README's exit codes; 128 + SIGINT)."""


def main(argv: list[str] | None = None) -> int:
    """Import and run the ``cradle`` command; a Ctrl-C before :func:`planner.commandline.run`
    takes over is one line on stderr and exit :data:`INTERRUPTED`."""
    code = INTERRUPTED
    try:
        # a Ctrl-C is remembered from here on, whatever an import makes of it (one raised
        # where Python can only print it, a weak reference's callback, is still the command's)
        with interrupts.command():
            from runtime.cli import main as cradle_main

            if interrupts.requested():
                raise KeyboardInterrupt
            code = cradle_main(argv)
    except KeyboardInterrupt:     # importing, or building the parser (run() takes the rest)
        print("cradle: interrupted", file=sys.stderr)
    except Exception:             # a C extension's import failing on the KeyboardInterrupt
        if not interrupts.requested():
            raise
        print("cradle: interrupted", file=sys.stderr)
    finally:
        # the command has ended (a motion's controlled stop too): a Ctrl-C now, while the
        # interpreter exits, no longer changes its exit code (a second Ctrl-C pressed 50 ms
        # after the one that stopped a fast virtual schedule killed it, exit -2 instead of 5)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

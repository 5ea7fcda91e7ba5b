"""What every ``cradle`` command shares: the argument parser that reports a usage error as
one line, the number and list types of the options, the output helpers and the error
handling of :func:`run` (one line on stderr and an exit code, never a traceback; set
``CRADLE_DEBUG=1`` to see one for an internal error).

Exit codes: 0 done, 2 bad arguments or files, 3 a request the bed cannot do, 4 an invalid
or refused plan, 5 an execution that ended in a controlled stop, 70 an internal error,
130 interrupted.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import traceback
from pathlib import Path

from .errors import CradleError, DataError

EXIT_INTERNAL = 70


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def floats(text: str) -> list[float]:
    """Parse ``0.1,0.2,...,0.9`` style lists: values, or a start,next,...,end progression."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if "..." in parts:
        i = parts.index("...")
        if i < 2 or i != len(parts) - 2:
            raise argparse.ArgumentTypeError(f"{text!r}: write a progression as a,b,...,z")
        a, b, z = float(parts[i - 2]), float(parts[i - 1]), float(parts[-1])
        step = b - a
        if step <= 0 or z < b:
            raise argparse.ArgumentTypeError(f"{text!r}: the progression must increase")
        n = int(round((z - a) / step))
        values = [float(p) for p in parts[: i - 2]] + [round(a + k * step, 12) for k in range(n + 1)]
    else:
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} must list finite numbers")
    return values


def number(text: str) -> float:
    """An option's finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def emit(obj, as_json: bool, text: str) -> None:
    """Print ``obj`` as JSON when ``as_json``, else ``text``."""
    print(json.dumps(obj, indent=2) if as_json else text)


def write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    """Write ``rows`` under ``header`` to ``path`` (a :class:`DataError` if it cannot)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)
    except OSError as exc:
        raise DataError(f"cannot write {path}: {exc}", hint="choose a writable path") from None


def progress(msg: str) -> None:
    """Progress of long work, on stderr."""
    print(f"  ... {msg}", file=sys.stderr, flush=True)


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``parser`` and run the chosen command's ``func``: its exit code,
    or the project error's one line and code, or 130 on Ctrl-C, or :data:`EXIT_INTERNAL`."""
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CradleError as exc:
        if getattr(args, "json", False):   # one JSON line on stderr
            print(json.dumps({"error": exc.one_line(), "exit_code": exc.exit_code,
                              "command": args.command}), file=sys.stderr)
        else:
            print(f"cradle {args.command}: error: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"cradle {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an internal error: one line, traceback on request
        if os.environ.get("CRADLE_DEBUG"):
            traceback.print_exc()
        print(f"cradle {args.command}: internal error: {type(exc).__name__}: {exc} "
              "(set CRADLE_DEBUG=1 for a traceback and report it)", file=sys.stderr)
        return EXIT_INTERNAL


def top_parser() -> tuple[Parser, argparse._SubParsersAction]:
    """The ``cradle`` parser without commands, and the sub-parser action to add them to."""
    parser = Parser(prog="cradle", description="Software of the robotic rehabilitation bed.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    return parser, sub

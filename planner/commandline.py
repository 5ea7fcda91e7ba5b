"""What every ``cradle`` command shares: the argument parser that reports a usage error as
one line, the number and list types of the options, the output helpers and the error
handling of :func:`run` (one line on stderr and an exit code, never a traceback; set
``CRADLE_DEBUG=1`` to see one for an internal error).

Exit codes: 0 done, 1 a numerical search that did not converge (e.g. ``cradle slip-limit``
finding no limit), 2 bad arguments or files, 3 a request the bed cannot do, 4 an invalid
or refused plan, 5 an execution that ended in a controlled stop (whether or not the
summary's reader stayed to read it), 70 an internal error, 130 interrupted.

Diagnostics. The library's modules log through :mod:`logging` (``logging.getLogger
(__name__)``: loggers ``planner.*`` and ``runtime.*``); :func:`run` sends them to stderr
(never to stdout, where ``--json`` output goes), warnings and errors only unless
``--log-level LEVEL`` or ``-v`` (info) / ``-vv`` (debug) is given, before or after the
command's name (:func:`add_common_options`). What the user asked for (results, progress,
the one-line error) is printed as before, not logged.
"""

from __future__ import annotations

import argparse
import csv
import errno
import json
import logging
import math
import os
import re
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import CradleError, DataError

EXIT_INTERNAL = 70
LOG_LEVELS = ("debug", "info", "warning", "error")
LOG_FORMAT = "cradle %(levelname)s %(name)s: %(message)s"
logger = logging.getLogger(__name__)


NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
"""What a negative number on the command line looks like: -20, -2.5, -.5, -1e1, -2.5E-3."""


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2, and reads no
    abbreviated option (``--angle`` was read as ``--angle-deg``: a value in radians taken as
    degrees)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        # a negative number with an exponent is a value, not an option (argparse's own
        # pattern knows only -20 and -.5: "--by-deg -1e1" was "expected one argument")
        self._negative_number_matcher = NEGATIVE_NUMBER

    json_errors = False
    """Whether a usage error is one JSON line (``--json`` was on the command line; set by
    :func:`run` for the parse): a script reading ``--json`` errors got a line of text
    (found by a hostile test)."""

    def error(self, message):  # noqa: D401 - argparse API
        if Parser.json_errors:
            self.exit(2, json.dumps({"error": message, "exit_code": 2,
                                     "command": self.prog.removeprefix("cradle ")}) + "\n")
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")

    def _get_values(self, action, arg_strings):
        # argparse drops a lone "--" given as an option's value ("--aspect=--") and hands
        # the command an empty list instead of a number: refuse it as a usage error
        if action.option_strings and action.nargs is None and arg_strings == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected a value, not '--'")
        # an empty value is never an option's value: "--patient ''" (a shell variable left
        # unset) planned for the default patient, "--from-log ''" from a made-up 30-degree
        # pose, "--log ''" ran unrecorded, all exit 0 (found by a hostile test); the outputs
        # that refuse it themselves, naming what they write, keep their own message
        if action.option_strings and action.nargs is None and arg_strings == [""] \
                and action.dest not in SAYS_EMPTY_ITSELF:
            self.error(f"argument {'/'.join(action.option_strings)}: an empty value (a shell "
                       "variable left unset?): give one, or leave the option out")
        return super()._get_values(action, arg_strings)


SAYS_EMPTY_ITSELF = ("output", "output_dir", "log_dir")
"""Options whose empty value the command refuses itself, naming what it would have written
(:func:`planner.files.output_path`, ``--output-dir``, ``--log-dir``)."""


MAX_LIST = 100
"""Most values a list option (:func:`floats`) may hold: the work it asks for stays bounded."""


def floats(text: str) -> list[float]:
    """Parse ``0.1,0.2,...,0.9`` style lists: values, or a start,next,...,end progression;
    at most :data:`MAX_LIST` values (counted before a progression is expanded)."""
    if len(text) > 20 * MAX_LIST:
        raise argparse.ArgumentTypeError(f"a list of more than {MAX_LIST} values is too long")
    parts = [p.strip() for p in text.split(",")]
    if "" in parts:   # "0.1,,0.2" or a trailing comma: a value left out, not to be guessed
        raise argparse.ArgumentTypeError(f"{text!r} has an empty item: separate the values "
                                         f"by single commas, e.g. 0.1,0.2,0.3")
    try:
        if "..." in parts:
            i = parts.index("...")
            if i < 2 or i != len(parts) - 2:
                raise argparse.ArgumentTypeError(f"{text!r}: write a progression as a,b,...,z")
            a, b, z = float(parts[i - 2]), float(parts[i - 1]), float(parts[-1])
            if not all(math.isfinite(v) for v in (a, b, z)):
                raise argparse.ArgumentTypeError(f"{text!r} must list finite numbers")
            step = b - a
            if step <= 0:
                raise argparse.ArgumentTypeError(f"{text!r}: the progression must increase")
            if z < b:
                raise argparse.ArgumentTypeError(f"{text!r}: the end {z:g} comes before the "
                                                 f"second value {b:g}")
            n = (z - a) / step
            if not n <= MAX_LIST:
                raise argparse.ArgumentTypeError(f"{text!r}: the progression has about {n:.3g} "
                                                 f"values, more than {MAX_LIST}")
            # the end must be on the progression (found by a hostile test: 0.5,0.6,...,0.65
            # rounded 1.5 steps up and listed 0.7, past the end asked for)
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                raise argparse.ArgumentTypeError(
                    f"{text!r}: the end {z:g} is not on the progression {a:g}, {b:g}, "
                    f"{a + 2 * step:g}, ... (steps of {step:g})")
            values = [float(p) for p in parts[: i - 2]] + [round(a + k * step, 12)
                                                           for k in range(int(round(n)) + 1)]
        else:
            values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} must list finite numbers")
    if len(values) > MAX_LIST:
        raise argparse.ArgumentTypeError(f"{text!r} lists {len(values)} values, more than {MAX_LIST}")
    return values


def bounded(lo: float, hi: float, unit: str = "", lo_open: bool = False):
    """An option type: a finite number in ``[lo, hi]`` (``(lo, hi]`` when ``lo_open``)."""
    left = "(" if lo_open else "["

    def parse(text: str) -> float:
        v = number(text)
        if not ((lo < v) if lo_open else (lo <= v)) or not v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is outside {left}{lo:g}, {hi:g}]{unit}")
        return v

    parse.__name__ = "number"
    return parse


def integer(lo: int, hi: int):
    """An option type: a whole number in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is outside [{lo}, {hi}]")
        return v

    parse.__name__ = "integer"
    return parse


def number(text: str) -> float:
    """An option's finite number, as it is written in a document: Python's ``float`` also
    reads ``1_5`` as 15 (found by a hostile test: ``--by-deg 1_5``, a typo, jogged 15
    degrees), which is refused."""
    if "_" in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (no '_' in a number)")
    try:
        v = float(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def json_safe(obj):
    """``obj`` with every non-finite float (NaN, an infinity) as None: JSON has no such
    numbers, and Python's ``NaN`` in the output is refused by strict parsers (found by
    following the docs: ``cradle check --json`` of an invalid plan printed ``"t_s": NaN``).
    NumPy scalars and arrays are taken as their Python numbers and lists."""
    import math

    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):   # NumPy
        return json_safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def emit(obj, as_json: bool, text: str) -> None:
    """Print ``obj`` as JSON when ``as_json``, else ``text``; dropped if stdout has gone (a
    terminal that closed, a reader that left the pipe: ``cradle execute --json | head -1``),
    and the command's exit code still tells (before, a closed pipe made every command exit
    0, a controlled stop's 5 included). Where stdout is there but cannot take it (a file on
    a full disk: ``--json > /dev/full``), one line on stderr says so: the result is lost,
    which the exit code alone does not tell. After a Ctrl-C nothing is printed (the result
    of an interrupted command, ``compare-table --json > t.json``, was printed in full:
    found by a hostile test)."""
    from . import interrupts

    interrupts.before_commit()
    try:
        print(json.dumps(json_safe(obj), indent=2, allow_nan=False) if as_json else text,
              flush=True)
    except OSError as exc:
        drop_output(sys.stdout)
        if exc.errno not in (errno.EPIPE, errno.EIO):   # not a reader or a terminal gone
            say(f"cradle: cannot write the {'JSON ' if as_json else ''}result to standard "
                f"output: {exc.strerror or exc}")


def write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    """Write ``rows`` under ``header`` to ``path`` (a :class:`DataError` if it cannot)."""
    from . import interrupts
    from .files import not_over_data, output_path, temporary_beside

    path = not_over_data(output_path(path, "the table"), "the table")  # never a device or data
    tmp = temporary_beside(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)
        interrupts.before_commit()
        os.replace(tmp, path)
    except OSError as exc:
        raise DataError(f"cannot write {path}: {exc}", hint="choose a writable path") from None
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def written_together(*paths: str | Path | None) -> Iterator[list[Path | None]]:
    """Temporary names for the output files ``paths`` (None: no such output), in the same
    folders and with the same suffixes; when the block ends they are all renamed to their
    final names, and on an error all removed: a command that fails leaves none of its
    outputs under a final name (not a picture without its companion CSV)."""
    from . import interrupts
    from .files import not_over_data, output_path, temporary_beside

    finals = [None if p is None else not_over_data(output_path(p, "the output"), "the output")
              for p in paths]
    given = [os.path.abspath(x) for x in finals if x is not None]
    twice = next((x for i, x in enumerate(given) if x in given[:i]), None)
    if twice is not None:       # two outputs of one name: the last would win
        raise DataError(f"two outputs are both {twice}", hint="give each output its own name")
    temps = [None if f is None else temporary_beside(f) for f in finals]
    try:
        try:
            yield temps
        except DataError as exc:       # name the final file, not the temporary one
            msg = exc.message
            for t, f in zip(temps, finals):
                if t is not None:
                    msg = msg.replace(str(t), str(f))
            raise DataError(msg, hint=exc.hint) from None
        interrupts.before_commit()     # after a Ctrl-C, none of them
        for t, f in zip(temps, finals):
            if t is not None:
                try:
                    os.replace(t, f)   # type: ignore[arg-type]
                except OSError as exc:
                    raise DataError(f"cannot write {f}: {exc}", hint="choose a writable path") from None
    finally:
        for t in temps:
            if t is not None and t.exists():
                t.unlink()


def say(line: str, stream=None) -> None:
    """``line`` on ``stream`` (default stderr); dropped once it cannot be written (the
    terminal closed: :func:`drop_output`), never an exception (it is called from the
    executor's loop and from signal handlers)."""
    stream = sys.stderr if stream is None else stream
    try:
        # the line and its newline in one write: print() writes them apart, and a Ctrl-C
        # between the two left the line open, so that "cradle plan: interrupted" ended it
        # (found by a fresh clone's run of tests/runtime/test_entry.py, 1 of 6 moments)
        stream.write(line + "\n")
        stream.flush()
    except (OSError, ValueError):   # EIO (a closed terminal), EPIPE (a closed pipe), closed
        drop_output(stream)


def progress(msg: str) -> None:
    """Progress of long work, on stderr (:func:`say`)."""
    say(f"  ... {msg}")


def drop_output(stream) -> None:
    """From now on ``stream``'s file descriptor (stdout or stderr) writes to ``/dev/null``:
    where it went is gone (a closed terminal answers EIO, a closed pipe EPIPE), and what
    follows (the stop's messages, the summary, the log handler, Python's flush at exit)
    must not fail on it."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def add_common_options(parser: argparse.ArgumentParser, sub: argparse._SubParsersAction) -> None:
    """``--log-level`` and ``-v/--verbose`` on ``parser`` and on each of ``sub``'s commands
    (so that ``cradle -v plan ...`` and ``cradle plan ... -v`` both work; on a command they
    default to what was given before it)."""
    for p, default_level, default_v in ((parser, None, 0),
                                        *((c, argparse.SUPPRESS, argparse.SUPPRESS)
                                          for c in sub.choices.values())):
        p.add_argument("--log-level", choices=LOG_LEVELS, default=default_level,
                       help="diagnostics on stderr from this level up (default: warning)")
        p.add_argument("-v", "--verbose", action="count", default=default_v,
                       help="more diagnostics on stderr: -v info, -vv debug")


def log_level(args) -> int:
    """The :mod:`logging` level ``args`` ask for: ``--log-level``, else ``-v`` (INFO) or
    ``-vv`` (DEBUG), else WARNING."""
    name = getattr(args, "log_level", None)
    if name:
        return int(getattr(logging, name.upper()))
    v = getattr(args, "verbose", 0) or 0
    return logging.DEBUG if v >= 2 else logging.INFO if v == 1 else logging.WARNING


@contextmanager
def logging_to_stderr(level: int) -> Iterator[logging.Handler]:
    """Diagnostics of ``planner.*`` and ``runtime.*`` from ``level`` up to the stderr of the
    moment, for the block (the handler is removed afterwards: in-process callers and tests
    are left as they were)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    loggers = [logging.getLogger(name) for name in ("planner", "runtime")]
    saved = [(lg.level, lg.propagate) for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(level)
        lg.propagate = False
    try:
        yield handler
    finally:
        for lg, (lvl, prop) in zip(loggers, saved):
            lg.removeHandler(handler)
            lg.setLevel(lvl)
            lg.propagate = prop


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``parser`` and run the chosen command's ``func``: its exit code,
    or the project error's one line and code, or 130 on Ctrl-C, or :data:`EXIT_INTERNAL`.
    Diagnostics: :func:`logging_to_stderr` at :func:`log_level`."""
    Parser.json_errors = "--json" in (sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    from . import function_codegen, interrupts

    function_codegen.REPORT = progress       # a first run compiles the model's functions
    # a Ctrl-C is remembered, whatever CasADi makes of it
    with interrupts.command(), logging_to_stderr(log_level(args)):
        logger.debug("cradle %s: %s", args.command,
                  {k: v for k, v in vars(args).items() if k != "func"})
        return _run_command(args)


def warn_unknown_switches(env=None) -> None:
    """A warning for each of :data:`planner.switches.SWITCHES` set to something else than
    what it accepts (``CRADLE_NLP_CODEGEN=maybe`` was taken as the default, silently)."""
    from .switches import OFF, ON, SWITCHES, switch

    env = os.environ if env is None else env
    for name in SWITCHES:
        value = env.get(name, "")
        if value.strip() and switch(name, env) is None:
            logger.warning("%s=%r is not one of %s (or empty): the default is used", name,
                           value, ", ".join(OFF + ON))


def _run_command(args) -> int:
    from . import interrupts

    code = _command_code(args)
    if interrupts.requested() and code != INTERRUPTED:
        # a Ctrl-C that CasADi turned into an error, or that a broad handler took for a
        # failure: the command was interrupted (no output committed after it, before_commit)
        return _interrupted(args)
    return code


INTERRUPTED = 130
"""Exit code of a command that Ctrl-C ended (128 + SIGINT)."""


def _interrupted(args) -> int:
    print(f"cradle {args.command}: interrupted", file=sys.stderr)
    return INTERRUPTED


def _command_code(args) -> int:
    from . import interrupts

    try:
        warn_unknown_switches()
        if getattr(args, "config", None) is not None:    # an explicit file must be there
            from .params import read_toml

            read_toml(args.config, "configuration file")
        return int(args.func(args) or 0)
    except CradleError as exc:
        logger.debug("%s", type(exc).__name__, exc_info=True)
        if interrupts.requested():         # what a Ctrl-C became inside CasADi
            return _interrupted(args)
        if getattr(args, "json", False):   # one JSON line on stderr
            print(json.dumps({"error": exc.one_line(), "exit_code": exc.exit_code,
                              "command": args.command, **exc.details()}), file=sys.stderr)
        else:
            print(f"cradle {args.command}: error: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return _interrupted(args)
    except BrokenPipeError:       # the reader went away (cradle ... --json | head): not an error
        drop_output(sys.stdout)   # no second error when Python flushes at exit
        return 0
    except Exception as exc:  # an internal error: one line, traceback on request
        if interrupts.requested():       # a Ctrl-C that CasADi turned into an exception
            logger.debug("interrupted", exc_info=True)
            return _interrupted(args)
        if os.environ.get("CRADLE_DEBUG"):
            traceback.print_exc()
        else:
            logger.debug("internal error", exc_info=True)
        message = (f"internal error: {type(exc).__name__}: {exc} (set CRADLE_DEBUG=1 or "
                   "--log-level debug for a traceback and report it)")
        if getattr(args, "json", False):   # one JSON line on stderr, as for any error
            print(json.dumps({"error": message, "exit_code": EXIT_INTERNAL,
                              "command": args.command}), file=sys.stderr)
        else:
            print(f"cradle {args.command}: {message}", file=sys.stderr)
        return EXIT_INTERNAL


def top_parser() -> tuple[Parser, argparse._SubParsersAction]:
    """The ``cradle`` parser without commands, and the sub-parser action to add them to."""
    parser = Parser(prog="cradle", description="Software of the robotic rehabilitation bed.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    return parser, sub

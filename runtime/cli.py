"""The ``cradle`` command: the planner's commands (:mod:`planner.cli`) and the runtime's
(:mod:`runtime.commands`) under one parser, run with the shared error handling of
:func:`planner.commandline.run` (one line on stderr and an exit code, never a traceback).
The console script ``cradle`` is :func:`main`.
"""

from __future__ import annotations

import argparse
import os
import sys

from planner import cli as planner_cli
from planner.commandline import Parser, add_common_options, run, top_parser

from . import commands as runtime_commands
from .commands import SUMMARY_KEYS

__all__ = ["SUMMARY_KEYS", "build_parser", "main"]


def version() -> str:
    """The installed version of the ``cradle-bed`` distribution."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("cradle-bed")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: print ``cradle VERSION`` and exit 0; the version is looked up only
    then (reading the distribution's metadata costs about 60 ms, every command paid it)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show the program's version number and exit"):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0,
                         help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser._print_message(f"cradle {version()}\n", sys.stdout)
        parser.exit()


def build_parser() -> Parser:
    """Every ``cradle`` command."""
    parser, sub = top_parser()
    parser.add_argument("--version", action=_VersionAction)
    planner_cli.add_commands(sub)
    runtime_commands.add_commands(sub)
    config_help = ("the bed's configuration (default: ./cradle.toml, then "
                   "$XDG_CONFIG_HOME/cradle/cradle.toml or ~/.config/cradle/cradle.toml)")
    parser.add_argument("--config", metavar="FILE", help=config_help)
    for command in sub.choices.values():    # before or after the command's name
        command.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                             help=config_help)
    add_common_options(parser, sub)
    plan = sub.choices["plan"]
    runtime_commands.add_port_options(plan)        # for --from-bed
    plan.set_defaults(func=runtime_commands.with_bed_config(plan.get_default("func")))
    for name in ("check", "show"):
        command = sub.choices[name]
        command.set_defaults(func=runtime_commands.noting_the_configured_patient(
            command.get_default("func")))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``cradle`` with ``argv`` (default: the process's arguments); the exit code.

    NumPy's BLAS gets one thread (set before NumPy is first imported, which this module
    does not do): the tick's matrices are 4 x 4, and a BLAS worker thread would be one that
    a SIGINT can land on while the tick QP holds it back from the main thread
    (:mod:`runtime.qp`: OSQP's Ctrl-C listener would then take it)."""
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    return run(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""``cradle`` run in the test's own process: one helper for every test module that runs the
command line in-process (faster than a subprocess, and a monkeypatched function is seen).

Importable from any test module: pytest puts ``tests/`` on ``sys.path`` (the rootdir
conftest's folder, no ``__init__.py`` files)."""

from __future__ import annotations

import contextlib
import io


def run_cradle(argv: list[str]) -> tuple[int, str, str]:
    """``cradle argv`` through :func:`runtime.cli.main` in this process: ``(exit code,
    stdout, stderr)``, whether ``main`` returns its code or exits (argparse's usage errors
    raise ``SystemExit(2)``; ``SystemExit(None)`` is 0, a message 1, as the interpreter
    would exit)."""
    from runtime.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return code, out.getvalue(), err.getvalue()

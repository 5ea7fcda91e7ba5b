"""The model's CasADi functions as compiled C, once per bed and source, kept on disk.

:mod:`planner.function_cache` keeps the model's symbolic functions (the bed model, the
forward model, the stage rows, the joint accelerations, the executor's tick function, the
slip observer's observation); CasADi evaluates them with its SX virtual machine. Generated
as C (``casadi.CodeGenerator``) and compiled with the system's C compiler
(:func:`planner.nlp_codegen.compiler`, :data:`planner.nlp_codegen.CFLAGS`; about 0.4-1 s a
kind, once), the same expressions run about three times faster (measured on the plan's
check, 1217 samples of a 60-degree turn: 0.146 s interpreted, 0.051 s compiled). They are
loaded back as ``casadi.external`` functions of the same names, inputs and outputs, and
called exactly as the interpreted ones were: numerically only (a compiled function has no
symbolic derivatives; the NLP and the tick function are built from the symbolic ones).

The library of a kind sits beside its serialized functions, under the same key
(:func:`planner.function_cache.cache_key`: the bed, the model's sources, the module that
builds them, the CasADi version): ``functions-<kind>-<key>-<sha>.so`` and its index
``functions-<kind>-<key>.so.json``. It is safe against a stale or corrupted cache as the
NLP's library is (:mod:`planner.nlp_codegen`): the key changes with the sources, the
library's SHA-256 is checked before it is loaded, the file name carries it (the dynamic
loader never hands back another library of the same path), and every loaded function is
compared with the interpreted one at fixed test points (:func:`agrees`); a library, index
or folder another user owns or may write is not loaded
(:func:`planner.nlp_codegen.private`); anything wrong and the library is compiled again.
Without a C compiler, when the compile fails, or with ``$CRADLE_FUNCTION_CODEGEN=0``, the
interpreted functions are used: never a wrong answer.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from .interrupts import interruptible

ENV = "CRADLE_FUNCTION_CODEGEN"
"""Environment variable: ``0`` keeps the interpreted functions (the reference); otherwise
they are compiled whenever a C compiler is found."""

COMPILE_TIMEOUT_S = 120.0
"""Longest compile of one kind's functions [s] (measured: 0.4-1.0 s)."""

TEST_POINTS = 1
"""Random test points at which each compiled function is compared with the interpreted."""

TOLERANCE = 1e-12
"""Largest difference at a test point, relative to ``1 + |value|`` [-] (measured: 0, the
compiled code performs the same operations in the same order)."""

REPORT: Callable[[str], None] | None = None
"""Where a compile is said when the caller passes no ``progress`` (a callable of one line;
the command line sets its progress lines, :func:`planner.commandline.run`); None: nowhere."""

STATUS: dict[str, str] = {}
"""How each kind's functions were got in this process: ``"cache"``, ``"compiled"``, or
why they are interpreted."""


def enabled() -> bool:
    """Whether the functions are compiled: ``$CRADLE_FUNCTION_CODEGEN`` is not ``0`` and a
    C compiler is found."""
    from .nlp_codegen import compiler
    from .switches import switch

    if switch(ENV) is False:
        return False
    return compiler() is not None


def _index(root: Path, stem: str) -> Path:
    return root / f"{stem}.so.json"


def _test_point(fn: ca.Function, rng) -> list[np.ndarray]:
    """Inputs of ``fn`` drawn in (0.2, 1.8), scalars shifted by 1.6 (angles near pi/2 and
    beyond, where the model's rows are defined)."""
    args = [rng.uniform(0.2, 1.8, fn.sparsity_in(i).shape) for i in range(fn.n_in())]
    return [x + 1.6 if x.size == 1 else x for x in args]


def agrees(compiled: dict[str, ca.Function], reference: dict[str, ca.Function]) -> bool:
    """Whether every compiled function has the reference's inputs and outputs and gives its
    values at :data:`TEST_POINTS` fixed random points (NaN where it is NaN)."""
    with interruptible():   # a Ctrl-C here is not taken for a bad cache
        try:
            rng = np.random.default_rng(20261222)
            for name, ref in reference.items():
                fn = compiled[name]
                if (fn.n_in(), fn.n_out()) != (ref.n_in(), ref.n_out()) or any(
                        fn.sparsity_in(i) != ref.sparsity_in(i) for i in range(ref.n_in())) or any(
                        fn.sparsity_out(i) != ref.sparsity_out(i) for i in range(ref.n_out())):
                    return False
                for _ in range(TEST_POINTS if ref.n_in() else 1):
                    args = _test_point(ref, rng)
                    for a, b in zip(ref.call(args), fn.call(args)):
                        a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
                        nan = np.isnan(a)
                        if not np.array_equal(nan, np.isnan(b)):
                            return False
                        err = np.abs(a[~nan] - b[~nan]) / (1.0 + np.abs(a[~nan]))
                        if err.size and not (np.all(np.isfinite(err)) and err.max() <= TOLERANCE):
                            return False
            return True
        except Exception:  # noqa: BLE001 - any failure to load or evaluate: not this library
            return False


def _load(root: Path, stem: str, reference: dict[str, ca.Function]) -> dict | None:
    """The compiled functions of ``stem`` if its index, checksum and test points agree."""
    from .nlp_codegen import indexed_library

    lib = indexed_library(root, _index(root, stem))
    if lib is None:
        return None
    with interruptible():   # a Ctrl-C here is not taken for a bad cache
        try:
            compiled = {name: ca.external(fn.name(), str(lib)) for name, fn in reference.items()}
        except Exception:  # noqa: BLE001 - a foreign library, a missing symbol
            return None
    return compiled if agrees(compiled, reference) else None


def _compile(functions: dict[str, ca.Function], cc: str, work: Path) -> Path:
    from .nlp_codegen import CFLAGS

    gen = ca.CodeGenerator("functions.c", {"with_header": False})
    for fn in functions.values():
        gen.add(fn)
    gen.generate(str(work) + os.sep)
    out = work / "functions.so"
    subprocess.run([cc, *CFLAGS, str(work / "functions.c"), "-o", str(out), "-lm"],
                   check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
    return out


def compiled_functions(stem: str, functions: dict[str, ca.Function],
                       progress=None) -> dict[str, ca.Function]:
    """``functions`` (name -> SX ``casadi.Function``) compiled: read from the cache
    directory under ``stem`` (``functions-<kind>-<key>``) when a valid library is there,
    else compiled and written to it; the interpreted ``functions`` themselves when
    compiling is off (:func:`enabled`), fails or its result does not agree.
    :data:`STATUS` records which; ``progress(line)`` (else :data:`REPORT`) hears of a compile."""
    from .nlp_codegen import cache_dir, compiler, private, store_library

    kind = stem.split("-", 1)[-1].rsplit("-", 1)[0]
    if not enabled():
        STATUS[kind] = "interpreted (no C compiler, or $CRADLE_FUNCTION_CODEGEN=0)"
        return functions
    root = cache_dir()
    found = _load(root, stem, functions)
    if found is not None:
        STATUS[kind] = "cache"
        return found
    cc = compiler()
    if cc is None:      # enabled() found one; it may have gone since
        STATUS[kind] = "interpreted (no C compiler)"
        return functions
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not private(root):
            STATUS[kind] = f"interpreted (the cache folder {root} is another user's or " \
                           "writable by others)"
            return functions
        say = progress or REPORT
        if say is not None:
            say(f"compiling the model's {kind} functions (once, ~1 s)")
        # a Ctrl-C meanwhile (the compiler killed with us) is the user's, not a failed compile
        with tempfile.TemporaryDirectory(dir=root, prefix="build-") as tmp, interruptible():
            store_library(root, stem, _index(root, stem), _compile(functions, cc, Path(tmp)))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        STATUS[kind] = f"interpreted (compile failed: {exc})"
        return functions
    found = _load(root, stem, functions)
    if found is None:
        STATUS[kind] = "interpreted (the compiled functions failed their check)"
        return functions
    STATUS[kind] = "compiled"
    return found

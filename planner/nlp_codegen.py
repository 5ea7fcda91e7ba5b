"""The NLP's functions as compiled C, built once per bed and cached across runs.

:class:`planner.nlp.RepositioningNLP` with ``compiled=True`` does not expand its NLP to SX
(generating C from the expanded NLP is not viable: tens of MB of C, gcc for many minutes);
the un-expanded (MX) NLP's functions — objective, constraints and their derivatives, as
IPOPT calls them — are generated as C (``nlpsol(...).generate_dependencies``), compiled to
a shared library with the system's C compiler and handed to IPOPT
(``nlpsol(name, "ipopt", "lib.so")``).

The library is cached in :func:`cache_dir` under a key (:func:`cache_key`): the bed
geometry, the knot count, :data:`FORMULATION` and the CasADi version. It is safe against a
stale or corrupted cache:

* a stale library has another key (the key hashes the NLP's source files, :data:`SOURCES`;
  bump :data:`FORMULATION` too when the NLP changes);
* the library's SHA-256 is stored in an index next to it and checked before loading;
* a loaded library's objective and constraints are compared with the MX NLP's at a test
  point (:func:`agrees`) — a key collision or a forgotten version bump is caught here —
  and its Jacobian and Hessian, assembled block by block (:mod:`planner.nlp_blocks`,
  compiled beside the solver's own functions), against central differences of its own
  constraints and Lagrangian (:func:`derivatives_agree`);
* both files are written atomically (a temporary file, then :func:`os.replace`);
* a library, an index or a cache folder that another user owns or may write is not loaded
  (:func:`private`): the library is code this process runs.

On any failure to load, the library is rebuilt; if no C compiler is found (``$CC``,
``gcc``, ``cc``) or the compile fails, :func:`compiled_library` returns ``None`` and the
NLP takes the interpreted (expanded SX) path — never a wrong answer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from .interrupts import interruptible

FORMULATION = "nlp-4"
"""Version of the NLP's formulation: bump it when the NLP changes (its variables,
constraints, objective or parameter layout), so that a cached library is not re-used."""

CFLAGS = ("-O1", "-fPIC", "-shared")
"""Compiler flags (gcc -O1: ~15-20 s for N = 100; -O2/-O3 take much longer)."""

COMPILE_NOTE = {"ipopt": "~20 s", "fatrop": "about a minute"}
"""What a compile costs, as the progress line says it (measured: IPOPT's NLP at 30 knots
~20 s; fatrop's stage-wise NLP at 30 knots 12 MB of C, gcc -O1 50 s)."""

ENV_CODEGEN = "CRADLE_NLP_CODEGEN"
"""Environment variable: ``1`` compiles the NLP (the default when a C compiler is found),
``0`` keeps the interpreted path."""


def cache_dir() -> Path:
    """``$CRADLE_CACHE_DIR``, else ``$XDG_CACHE_HOME/cradle``, else ``~/.cache/cradle``."""
    if os.environ.get("CRADLE_CACHE_DIR"):
        return Path(os.environ["CRADLE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cradle"


def compiler() -> str | None:
    """The C compiler: ``$CC``, ``gcc`` or ``cc`` on the path, else ``None``."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def codegen_default() -> bool:
    """Whether a :class:`planner.nlp.RepositioningNLP` is compiled unless told: ``$CRADLE_NLP_CODEGEN``
    (``0``/``1``), else whenever a C compiler is found."""
    from .switches import switch

    on = switch(ENV_CODEGEN)
    return compiler() is not None if on is None else on


SOURCES = ("nlp.py", "nlp_blocks.py", "fold.py", "constraints.py", "params.py", "model/*.py")
"""The planner's source files the NLP is built from (their text is part of the cache key, so
an edit there cannot re-use a stale library even if :data:`FORMULATION` was not bumped)."""


def _sources_digest() -> str:
    root = Path(__file__).parent
    h = hashlib.sha256()
    for pattern in SOURCES:
        for path in sorted(root.glob(pattern)):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def cache_key(bed, n_intervals: int, solver: str = "ipopt") -> str:
    """Hash of the bed geometry, the knot count, :data:`FORMULATION`, the source of the NLP
    (:data:`SOURCES`) and the CasADi version; for another ``solver`` than IPOPT (fatrop:
    its own, stage-wise NLP, :mod:`planner.nlp_fatrop`) also the solver's name and the
    source of its NLP."""
    doc = {"bed": dataclasses.asdict(bed), "N": int(n_intervals), "formulation": FORMULATION,
           "sources": _sources_digest(), "casadi": ca.__version__}
    if solver != "ipopt":
        doc.update(solver=solver, solver_source=hashlib.sha256(
            (Path(__file__).parent / f"nlp_{solver}.py").read_bytes()).hexdigest())
    text = json.dumps(doc, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def private(*paths: Path) -> bool:
    """Whether each of ``paths`` (a cached file, its index, their folder) exists, belongs to
    this user (or root) and is writable by nobody else. A library in the cache is code this
    process runs and a serialized function is physics it trusts: one that another user could
    have written is not loaded (the checksum beside it would be theirs too)."""
    uid = os.getuid() if hasattr(os, "getuid") else None
    try:
        for path in paths:
            st = path.stat()
            if uid is not None and st.st_uid not in (uid, 0):
                return False
            if st.st_mode & 0o022:
                return False
    except OSError:
        return False
    return True


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def agrees(lib: str, nlp_def: dict, n_p: int, tol: float = 1e-9, own: bool = False) -> bool:
    """Whether the library's ``nlp_f`` and ``nlp_g`` equal the MX NLP's at a fixed test point;
    ``own``: and whether its ``nlp_jac_g`` and ``nlp_hess_l`` (the functions of one's own,
    :func:`custom_functions`) are their derivatives there (:func:`derivatives_agree`)."""
    with interruptible():   # a Ctrl-C here is not taken for a bad cache
        try:
            w, p = nlp_def["x"], nlp_def["p"]
            ref = ca.Function("ref", [w, p], [nlp_def["f"], nlp_def["g"]])
            rng = np.random.default_rng(20261216)
            w0 = rng.uniform(0.1, 1.0, int(w.numel()))
            p0 = rng.uniform(0.5, 1.5, n_p)
            f_ref, g_ref = (np.asarray(v).ravel() for v in ref(w0, p0))
            f_lib = np.asarray(ca.external("nlp_f", lib)(w0, p0)).ravel()
            g_lib = np.asarray(ca.external("nlp_g", lib)(w0, p0)).ravel()
            if f_lib.shape != f_ref.shape or g_lib.shape != g_ref.shape:
                return False
            ref_v, lib_v = np.concatenate([f_ref, g_ref]), np.concatenate([f_lib, g_lib])
            # the test point is arbitrary: some rows are NaN there (out of their domain), and
            # must be NaN in both
            nan = np.isnan(ref_v)
            if not np.array_equal(nan, np.isnan(lib_v)) or nan.mean() > 0.5:
                return False
            err = np.abs(lib_v[~nan] - ref_v[~nan]) / (1.0 + np.abs(ref_v[~nan]))
            if not (np.all(np.isfinite(err)) and err.max() <= tol):
                return False
            return not own or derivatives_agree(lib, w0, p0, rng)
        except Exception:  # noqa: BLE001 - any failure to load or evaluate: not this library
            return False


DERIVATIVE_TOL = 1e-5
"""Relative tolerance of :func:`derivatives_agree`'s central differences."""


def derivatives_agree(lib: str, w0: np.ndarray, p0: np.ndarray, rng) -> bool:
    """Whether the library's ``nlp_jac_g`` and ``nlp_hess_l`` are the derivatives of its
    ``nlp_g`` and of its Lagrangian at ``(w0, p0)``, along one random direction ``d``: the
    Jacobian's ``J d`` against the central difference of ``g``, the Hessian's ``H d``
    against that of ``grad f + J^T lam`` (step 1e-6; rows that are NaN there are skipped).
    Four calls of each function: it catches a library whose derivatives belong to another
    formulation, which its ``f`` and ``g`` alone would not show."""
    jac, grad = ca.external("nlp_jac_g", lib), ca.external("nlp_grad_f", lib)
    hess = ca.external("nlp_hess_l", lib)
    d = rng.uniform(-1.0, 1.0, len(w0))
    eps = 1e-6
    lam = rng.uniform(-1.0, 1.0, int(jac.size1_out(0)))

    def g_and_grad_lag(w):
        g, J = jac(w, p0)
        return np.asarray(g).ravel(), (np.asarray(grad(w, p0)[1]).ravel()
                                       + np.asarray(ca.mtimes(J.T, lam)).ravel())

    (g_hi, l_hi), (g_lo, l_lo) = g_and_grad_lag(w0 + eps * d), g_and_grad_lag(w0 - eps * d)
    J = jac(w0, p0)[1]
    H = hess(w0, p0, 1.0, lam)
    H = H + H.T - ca.diag(ca.diag(H))
    for fd, exact in (((g_hi - g_lo) / (2 * eps), np.asarray(ca.mtimes(J, d)).ravel()),
                      ((l_hi - l_lo) / (2 * eps), np.asarray(ca.mtimes(H, d)).ravel())):
        ok = np.isfinite(fd) & np.isfinite(exact)
        if ok.mean() < 0.5:
            return False
        scale = 1.0 + np.abs(exact[ok]).max()
        if np.abs(fd[ok] - exact[ok]).max() > DERIVATIVE_TOL * scale:
            return False
    return True


def _index(root: Path, key: str) -> Path:
    return root / f"nlp-{key}.json"


def indexed_library(root: Path, index_path: Path) -> Path | None:
    """The library in ``root`` that the index ``index_path`` names (``{"lib", "sha256"}``),
    if it is there, in ``root`` itself, private (:func:`private`, with the index and the
    folder) and of that checksum; else None. (Whether it computes the right things is the
    caller's test.)"""
    try:
        index = json.loads(index_path.read_text())
        lib = root / str(index["lib"])
        if lib.parent != root or not lib.is_file() or not private(root, index_path, lib):
            return None
        return lib if _sha256(lib) == index["sha256"] else None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def store_library(root: Path, prefix: str, index_path: Path, built: Path) -> Path:
    """Put the freshly built library ``built`` into the cache folder ``root`` as
    ``<prefix>-<its checksum>.so`` (only its owner may write it, whatever the umask), write
    the index ``index_path`` naming it (atomically) and remove the older libraries of
    ``prefix``; returns the library's path. The file name carries the checksum: a process
    never loads two different libraries from one path (the dynamic loader would hand back
    the first)."""
    digest = _sha256(built)
    lib = root / f"{prefix}-{digest[:16]}.so"
    os.chmod(built, 0o755)
    os.replace(built, lib)
    _atomic_write(index_path, json.dumps({"lib": lib.name, "sha256": digest}).encode())
    for old in root.glob(f"{prefix}-*.so"):
        if old != lib:
            try:
                old.unlink(missing_ok=True)
            except OSError:
                pass
    return lib


def _load(root: Path, key: str, nlp_def: dict, n_p: int, own: bool = False) -> str | None:
    """The cached library of ``key`` if its index, checksum and test point all agree."""
    lib = indexed_library(root, _index(root, key))
    return str(lib) if lib is not None and agrees(str(lib), nlp_def, n_p, own=own) else None


CUSTOM_FUNCTIONS = ("jac_g", "hess_lag", "grad_f")
"""``nlpsol`` options that hand IPOPT a function of one's own (looked up in a library by the
function's own name, ``nlp_jac_g``, ``nlp_hess_l``, ``nlp_grad_f``). ``generate_dependencies``
leaves such a function out (it generates only the functions the solver made itself), so
:func:`_compile` generates it beside them, into the same library."""


def custom_functions(solver_options: dict | None) -> list:
    """The functions of one's own among ``solver_options`` (:data:`CUSTOM_FUNCTIONS`)."""
    return [v for k, v in (solver_options or {}).items() if k in CUSTOM_FUNCTIONS]


def _compile(solver, name: str, cc: str, workdir: Path, out: Path, timeout_s: float,
             extra=()) -> None:
    """The solver's generated functions, and the functions ``extra`` (each under its own
    name), compiled into the one shared library ``out``."""
    cwd = os.getcwd()
    sources = [workdir / f"{name}.c"]
    try:
        os.chdir(workdir)
        solver.generate_dependencies(f"{name}.c")
        if extra:
            gen = ca.CodeGenerator(f"{name}_own.c")
            for fn in extra:
                gen.add(fn)
            gen.generate()
            sources.append(workdir / f"{name}_own.c")
    finally:
        os.chdir(cwd)
    subprocess.run([cc, *CFLAGS, *map(str, sources), "-o", str(out), "-lm"],
                   check=True, capture_output=True, timeout=timeout_s)


def remove_stale_builds(root: Path, max_age_s: float) -> list[Path]:
    """Remove the build folders (``build-*``) under ``root`` older than ``max_age_s`` [s]:
    left behind by a compile that was killed (a signal ends the process before its
    temporary folder is cleaned up; 12 MB of C each). A folder younger than that may be
    another process's compile under way and is kept. Returns the folders removed."""
    removed = []
    now = time.time()
    for d in root.glob("build-*"):
        try:
            if d.is_dir() and not d.is_symlink() and now - d.stat().st_mtime > max_age_s:
                shutil.rmtree(d, ignore_errors=True)
                removed.append(d)
        except OSError:
            continue
    return removed


def compiled_library(bed, n_intervals: int, nlp_def: dict, n_p: int,
                     progress=lambda msg: None, timeout_s: float = 600.0,
                     compile_missing: bool = True, solver: str = "ipopt",
                     solver_options: dict | None = None,
                     own_functions=None) -> tuple[str | None, str]:
    """The path of the cached, checked shared library of the NLP ``nlp_def`` (MX, parameters of
    size ``n_p``) for ``bed`` and ``n_intervals``, compiled if need be; and how it was got:
    ``"cache"``, ``"compiled"`` or why there is none (then the path is ``None``). The
    functions are those the ``solver`` plugin of ``nlpsol`` asks for (built with
    ``solver_options``: fatrop's structure detection needs the symbolic NLP once, here);
    ``own_functions``: a callable giving ``nlpsol`` options of functions of one's own
    (:data:`CUSTOM_FUNCTIONS`: IPOPT's Jacobian and Hessian, :mod:`planner.nlp_blocks`),
    called only for a compile, compiled into the library beside the solver's and checked
    on every load (:func:`derivatives_agree`).

    The library's file name carries its checksum (``nlp-<key>-<sha>.so``) and the index
    ``nlp-<key>.json`` names it: a process never loads two different libraries from one path
    (the dynamic loader would hand back the first). ``compile_missing`` False: only a
    library already in the cache is used (none: ``None`` and why), nothing is compiled."""
    key = cache_key(bed, n_intervals, solver)
    root = cache_dir()
    own = own_functions is not None
    found = _load(root, key, nlp_def, n_p, own)
    if found is not None:
        return found, "cache"
    if not compile_missing:
        return None, "not in the cache (compiling not allowed here)"
    cc = compiler()
    if cc is None:
        return None, "no C compiler found"
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not private(root):
            return None, f"the cache folder {root} is another user's or writable by others"
        remove_stale_builds(root, timeout_s + 60.0)
        progress(f"compiling the NLP for this bed ({n_intervals} intervals, once; "
                 f"{COMPILE_NOTE.get(solver, '~20 s')})")
        options = {**(solver_options or {}), **(own_functions() if own else {})}
        generator = ca.nlpsol("nlp", solver, nlp_def, {"expand": False, **options})
        with tempfile.TemporaryDirectory(dir=root, prefix="build-") as tmp, interruptible():
            work = Path(tmp)
            built = work / "nlp.so"
            _compile(generator, "nlp", cc, work, built, timeout_s,
                     custom_functions(options))
            store_library(root, f"nlp-{key}", _index(root, key), built)
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        return None, f"compile failed: {exc}"
    found = _load(root, key, nlp_def, n_p, own)
    if found is None:
        return None, "the compiled library failed its check"
    return found, "compiled"

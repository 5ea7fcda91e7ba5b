"""The model's CasADi functions, built once per bed and source and kept on disk.

Every ``cradle`` process used to build the model's symbolic functions anew
(:class:`planner.model.functions.BedModel`, :class:`planner.model.forward.ForwardModel`,
:class:`planner.constraints.StageConstraints`, the planner's joint-acceleration function):
about 0.2 s of a 1.5 s ``cradle plan``, for the same expressions every time. They are now
serialized (``casadi.Function.serialize``) into the cache directory of
:func:`planner.nlp_codegen.cache_dir` and read back in about a tenth of that time.

One file per kind of functions and key, ``functions-<kind>-<key>.bin``: a JSON header line
(the kind and key it was written for, the names, their sizes and the SHA-256 of the key and
the payload), then the serialized functions. A file whose header names another kind or key
is not used (found by a hostile test: another bed's file copied in under this bed's name
passed its own checksum, and ``cradle plan`` planned and checked with the other bed's
physics, VALID, exit 0). The
key hashes the kind, the bed geometry, the model's source files
(:data:`planner.nlp_codegen.SOURCES`: an edit there cannot re-use a stale file) and those
of the module that builds them (the executor's tick function, the slip observer's
observation), the :data:`FORMAT` and the CasADi version. A file that is missing,
unreadable, truncated, corrupted (its checksum), of another layout or that CasADi cannot
read, or that another user owns or may write (:func:`planner.nlp_codegen.private`), is not
used: the functions are built, and the file written again (atomically:
temporary file, fsync, rename; a concurrent writer of the same key writes the same bytes).
A cache that cannot be written is no error: the built functions are used.

``$CRADLE_FUNCTION_CACHE=0`` builds every time (the reference; a test shows both give the
same values bit for bit) and interprets them. Where asked (``compiled``), the functions read
or built are handed on as compiled C (:mod:`planner.function_codegen`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import casadi as ca

from .interrupts import interruptible

FORMAT = "functions-2"
"""Version of the file layout: bump it when the layout changes."""
ENV = "CRADLE_FUNCTION_CACHE"
"""Environment variable: ``0`` builds the functions in every process (no cache)."""

_MEMORY: dict[str, dict[str, ca.Function]] = {}
"""What this process has loaded or built, by file name (a second model for the same bed in
one process, as the tests make, reads nothing)."""


def enabled() -> bool:
    """Whether the cache is used (``$CRADLE_FUNCTION_CACHE`` is not ``0``)."""
    from .switches import switch

    return switch(ENV) is not False


def cache_key(kind: str, bed, sources: tuple[str | Path, ...] = ()) -> str:
    """Hash of ``kind``, the bed geometry, the model's sources and the files ``sources``
    (the module that builds the functions, where it is not the model's), :data:`FORMAT`
    and the CasADi version."""
    from .nlp_codegen import _sources_digest

    extra = hashlib.sha256()
    for path in sources:
        extra.update(Path(path).read_bytes())
    doc = {"kind": kind, "bed": dataclasses.asdict(bed), "format": FORMAT,
           "sources": _sources_digest(), "extra": extra.hexdigest(), "casadi": ca.__version__}
    text = json.dumps(doc, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def cached_functions(kind: str, bed, build: Callable[[], dict[str, ca.Function]],
                     sources: tuple[str | Path, ...] = (),
                     compiled: bool = False) -> dict[str, ca.Function]:
    """The functions ``build()`` returns (a dict name -> ``casadi.Function``) for ``bed``:
    read from the cache when a valid file is there, else built and written to it.
    ``sources``: files besides the model's whose text the functions depend on (the module
    of ``build``, when it is not in :data:`planner.nlp_codegen.SOURCES`). ``compiled``:
    the same functions as compiled C where a C compiler is found
    (:func:`planner.function_codegen.compiled_functions`; for numeric calls only, a compiled
    function has no symbolic derivatives)."""
    if not enabled():
        return build()      # the reference: built here, interpreted
    from .nlp_codegen import cache_dir

    key = cache_key(kind, bed, sources)
    stem = f"functions-{kind}-{key}"
    path = cache_dir() / f"{stem}.bin"
    memo = _MEMORY.get(str(path))
    if memo is None:
        memo = _read(path, kind, key)
        if memo is None:
            memo = build()
            _write(path, memo, kind, key)
        _MEMORY[str(path)] = memo
    functions = dict(memo)
    if not compiled:
        return functions
    from . import function_codegen

    if not function_codegen.enabled():
        return function_codegen.compiled_functions(stem, functions)   # interpreted, says why
    key = str(path) + ".so"
    if key not in _MEMORY:          # compiled, or a compile that failed: not tried again here
        _MEMORY[key] = function_codegen.compiled_functions(stem, functions)
    return dict(_MEMORY[key])


def _checksum(kind: str, key: str, payload: bytes) -> str:
    """SHA-256 of what a file is for (``kind``, ``key``) and of its payload."""
    return hashlib.sha256(f"{kind}\n{key}\n".encode() + payload).hexdigest()


def _read(path: Path, kind: str, key: str) -> dict[str, ca.Function] | None:
    """The functions in ``path``, written for ``kind`` and ``key``; None if it is missing,
    for another kind or key, or anything else about it is wrong."""
    from .nlp_codegen import private

    with interruptible():   # a Ctrl-C here is not taken for a bad cache
        try:
            if not private(path.parent, path):
                return None
            data = path.read_bytes()
            head, _, payload = data.partition(b"\n")
            header = json.loads(head)
            if header.get("format") != FORMAT or header.get("kind") != kind or \
                    header.get("key") != key or _checksum(kind, key, payload) != header["sha256"]:
                return None
            out, at = {}, 0
            for name, size in zip(header["names"], header["sizes"]):
                blob = payload[at:at + size]
                at += size
                if len(blob) != size:
                    return None
                out[str(name)] = ca.Function.deserialize(blob.decode())
            return out if at == len(payload) else None
        except Exception:  # noqa: BLE001 - unreadable, truncated, foreign: not this cache
            return None


def _write(path: Path, functions: dict[str, ca.Function], kind: str, key: str) -> None:
    from .nlp_codegen import _atomic_write

    blobs = [f.serialize().encode() for f in functions.values()]
    payload = b"".join(blobs)
    header = {"format": FORMAT, "kind": kind, "key": key, "names": list(functions),
              "sizes": [len(b) for b in blobs], "sha256": _checksum(kind, key, payload)}
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        _atomic_write(path, json.dumps(header).encode() + b"\n" + payload)
    except OSError:
        pass      # a cache that cannot be written: the built functions serve this process

"""The plan file: JSON, human-readable and diffable, with a hash over its content.

Layout (schema version 1), SI units inside (``units`` says so):

    schema_version, units, patient, bed, limits, mu, fos, task, strategy,
    fingerprint            SHA-256 of the patient and bed parameters (who and where)
    patient_id             optional: the id of the patient profile the plan was made for
                           (planner.patient_profile); plans without it still load
    sheet                  sheet state at the start [m] (gamma = 0 there)
    knots                  the NLP's knots: t, p, pdot, pacc, beta1, q, qdot
    samples                at the control rate: t, p, q, qdot, qddot, margin, margin_with_fos,
                           tension (T1, T2 [N]), p_replayed (the checker's forward-model pose)
    summary                the figures of `cradle plan --json`
    check                  the checker's report
    sha256                 SHA-256 of the canonical JSON of everything above

Loading checks the schema, every required field, array shapes and the hash: a truncated,
corrupted or hand-edited file is refused with :class:`~planner.errors.DataError`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataError
from .files import PLAN_MAX_BYTES, read_input_text
from .params import Bed, Limits, Patient

SCHEMA_VERSION = 1
UNITS = {"length": "m", "angle": "rad", "time": "s", "mass": "kg", "force": "N",
         "torque": "N m", "p": "[x_c m, y_c m, phi rad, alpha rad]",
         "q": "[theta1 rad, theta2 rad, gamma1 rad, gamma2 rad]"}
OPTIONAL = ("patient_id",)
"""Fields a plan may carry besides :data:`REQUIRED`."""
REQUIRED = ("schema_version", "units", "patient", "bed", "limits", "mu", "fos", "task",
            "strategy", "fingerprint", "sheet", "knots", "samples", "summary", "check", "sha256")
STRATEGIES = ("optimal", "thesis")
SAMPLE_KEYS = ("t", "p", "q", "qdot", "qddot", "margin", "margin_with_fos", "tension",
               "p_replayed")


def fingerprint(patient: Patient, bed: Bed) -> str:
    """SHA-256 identifying the patient and bed parameters a plan was made for."""
    blob = json.dumps({"patient": patient.to_dict(), "bed": bed.to_dict()}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _jsonable(obj: Any):
    """``obj`` as plain JSON values: NumPy arrays and scalars as Python lists and numbers,
    non-finite floats as ``None`` (the plan's figures never hold one where it matters;
    JSON has none)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fiub" and (obj.dtype.kind != "f" or np.isfinite(obj).all()):
            return obj.tolist()          # Python floats, ints and bools, nested: no walk
        return _jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return None if not math.isfinite(v) else v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def readable_json(obj: Any, level: int = 0) -> str:
    """``obj`` (plain JSON values) as JSON text a person can read and diff: objects one key a
    line (sorted, indented by one space a level), a list of lists one inner list a line (a
    sample's ``q``, a knot's ``p``), every other list or value on one line. The same values
    as ``json.dumps(obj)``; non-finite floats are refused (ValueError). Written through the
    C encoder piece by piece: 3 to 4 times faster than ``json.dumps(obj, indent=1)``, whose
    encoder is the pure-Python one."""
    pad, inner = " " * level, " " * (level + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {readable_json(obj[k], level + 1)}" for k in sorted(obj)]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and obj and all(isinstance(v, (list, dict)) for v in obj):
        if all(isinstance(v, list) and v and not any(isinstance(x, (list, dict, str)) for x in v)
               for v in obj):     # rows of numbers: one call, then one row a line
            rows = json.dumps(obj, allow_nan=False)[2:-2].split("], [")
            return "[\n" + inner + "[" + ("],\n" + inner + "[").join(rows) + "]\n" + pad + "]"
        return ("[\n" + ",\n".join(inner + readable_json(v, level + 1) for v in obj)
                + "\n" + pad + "]")
    return json.dumps(obj, allow_nan=False)


def content_hash(doc: dict) -> str:
    """SHA-256 of the canonical JSON of ``doc`` without its ``sha256`` field."""
    body = {k: v for k, v in doc.items() if k != "sha256"}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def save(doc: dict, path: str | Path) -> Path:
    """Write the plan atomically (temporary file, fsync, rename): a crash never leaves a
    half-written plan under the final name."""
    doc = _jsonable(doc)
    doc["schema_version"] = SCHEMA_VERSION
    doc["units"] = UNITS
    doc["sha256"] = content_hash(doc)
    return write_atomically(path, readable_json(doc) + "\n", "plan")


def replaceable(path: str | Path, option: str = "-o") -> None:
    """Refuse (:class:`DataError`) to write a plan over ``path`` when a non-empty file there
    is not a plan (a plan is replaced: planning again under one name is the usual case).
    Found by a hostile test: ``cradle plan ... -o run.jsonl`` replaced a run's flight
    recorder by the plan, exit 0."""
    p = Path(path)
    try:
        if not p.is_file() or p.stat().st_size == 0:
            return
        doc = json.loads(read_input_text(p, "file", PLAN_MAX_BYTES))
        if isinstance(doc, dict) and "schema_version" in doc and "sha256" in doc:
            return
    except (DataError, OSError, ValueError, RecursionError):
        pass
    raise DataError(f"{p} exists and is not a plan: writing the plan there would lose it",
                    hint=f"give {option} a new name, or move that file")


def write_atomically(path: str | Path, text: str, what: str = "file") -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder, fsync'ed and
    renamed: a crash leaves the old file or none, never half of one. A :class:`DataError`
    naming ``what`` if it cannot be written."""
    from .files import output_path, shareable
    from .interrupts import before_commit

    out = output_path(path, what)     # a regular file (or none yet), never a device
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
        shareable(fd)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        before_commit()              # after a Ctrl-C, nothing is saved
        os.replace(tmp, out)
        tmp = None
    except OSError as exc:
        raise DataError(f"cannot write {what} {out}: {exc}", hint="choose a writable path") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return out


class _DuplicateKey(ValueError):
    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


def _object_without_duplicates(pairs: list) -> dict:
    """A JSON object's pairs as a dict, refusing a key given twice (``json`` keeps the last:
    found by a hostile test, a plan with ``"mu": 0.9`` before its real ``"mu": 0.2`` loaded,
    its checksum taken over the parsed document)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _looks_like_toml(text: str) -> bool:
    """Whether ``text``'s first line that is neither blank nor a comment is a TOML key or
    table (``name = value``, ``[table]``) rather than JSON."""
    import re

    for line in text.splitlines()[:50]:
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        return bool(re.match(r"^(\[{1,2}[A-Za-z0-9_.\- \"]+\]{1,2}|[A-Za-z0-9_\-\"]+\s*=)", line))
    return False


def load(path: str | Path) -> dict:
    """Read and verify a plan file; returns the document with arrays as NumPy arrays under
    ``knots`` and ``samples``."""
    p = Path(path)
    text = read_input_text(p, "plan file", PLAN_MAX_BYTES)
    try:
        doc = json.loads(text, object_pairs_hook=_object_without_duplicates)
    except _DuplicateKey as exc:
        raise DataError(f"{p} is not a valid plan: the key {exc.key!r} is given twice in one "
                        "object (an edit: the checksum covers the last one only)",
                        hint="re-create it with cradle plan; never edit a plan by hand") from None
    except json.JSONDecodeError as exc:
        if _is_run_log_text(text):   # (found by a hostile test: "truncated or corrupted")
            raise DataError(f"{p} is a run log (cradle execute --log), not a plan",
                            hint="give the plan file the run was made from") from None
        # (found by a hostile test: a byte-order mark, or a patient's TOML file, read as a
        # plan "truncated or corrupted at line 1, column 1")
        if text.startswith("\ufeff"):
            raise DataError(f"{p} starts with a byte-order mark (an editor's UTF-8 with BOM): "
                            "a plan is plain JSON", hint="re-create it with cradle plan; "
                            "never edit a plan by hand") from None
        if _looks_like_toml(text):
            raise DataError(f"{p} is a TOML file (a patient, limits, scenario, schedule or "
                            "configuration file?), not a plan",
                            hint="give the plan cradle plan wrote (-o FILE.json)") from None
        raise DataError(f"{p} is not a complete JSON plan (truncated or corrupted at line "
                        f"{exc.lineno}, column {exc.colno})", hint="re-create it with cradle plan") from None
    except RecursionError:      # arrays or objects nested thousands deep
        raise DataError(f"{p} is not a plan (arrays or objects nested thousands deep)",
                        hint="re-create it with cradle plan") from None
    except ValueError:          # an integer of more digits than Python converts (4300)
        raise DataError(f"{p} is not a plan (a number of thousands of digits)",
                        hint="re-create it with cradle plan") from None
    if not isinstance(doc, dict):
        raise DataError(f"{p} is not a plan (top level is not an object)",
                        hint="re-create it with cradle plan")
    missing = [k for k in REQUIRED if k not in doc]
    if missing:
        raise DataError(f"{p} is not a valid plan: missing {', '.join(missing)}",
                        hint="re-create it with cradle plan")
    if type(doc["schema_version"]) is not int or doc["schema_version"] != SCHEMA_VERSION:
        raise DataError(f"{p} has schema_version {doc['schema_version']!r:.40}, this cradle reads "
                        f"{SCHEMA_VERSION}", hint="re-create the plan with this version")
    try:
        actual = content_hash(doc)
    except (TypeError, ValueError, RecursionError) as exc:
        raise DataError(f"{p} holds values that are not plain JSON: {exc}", hint="re-create it") from None
    if actual != doc["sha256"]:
        raise DataError(f"{p} fails its SHA-256 check: it was edited or corrupted after it "
                        "was saved", hint="re-create it with cradle plan; never edit a plan by hand")
    try:
        samples, knots = _check_schema(doc)
    except (TypeError, ValueError, KeyError, RecursionError) as exc:
        raise DataError(f"{p} is not a valid plan: {exc}", hint="re-create it with cradle plan") from None
    doc["samples"] = samples
    doc["knots"] = knots
    return doc


SAMPLE_SHAPES = {"t": (), "p": (4,), "q": (4,), "qdot": (4,), "qddot": (4,), "margin": (),
                 "margin_with_fos": (), "tension": (2,), "p_replayed": (4,)}
"""The shape of one sample of each ``samples`` array (``()``: a number)."""
KNOT_SHAPES = {"t": (), "p": (4,), "pdot": (4,), "pacc": (4,), "beta1": (), "q": (4,),
               "qdot": (4,), "qddot": (4,), "phase": (), "q_jacobian": (4,), "sigma": ()}
"""The shape of one knot of each ``knots`` array (both strategies' keys; the thesis's adds
``phase``, ``q_jacobian`` and ``sigma``). A key not here, a knot of another shape or an array
of another length than ``knots.t`` is refused (found by an audit: a plan edited so, and
given a new checksum, was taken without a word)."""
FINITE_SAMPLES = ("t", "p", "q", "qdot", "qddot")
"""Sample arrays that must be finite everywhere (the others hold null where the replay
had no answer)."""


def _is_run_log_text(text: str) -> bool:
    """Whether ``text`` reads as a run log: JSON lines whose first is a tick record (a time
    ``t`` and a reference pose ``p_ref``)."""
    first = text.split("\n", 1)[0]
    try:
        rec = json.loads(first)
    except (json.JSONDecodeError, RecursionError, ValueError):
        return False
    return isinstance(rec, dict) and "t" in rec and "p_ref" in rec


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(value, name: str, inner: tuple[int, ...], finite: bool) -> np.ndarray:
    """``value`` as an array of shape ``(n, *inner)``, every entry a JSON number (never a
    bool or a string; null only where not ``finite``)."""
    if not isinstance(value, list):
        raise ValueError(f"{name} must be a list, not {type(value).__name__}")
    for i, row in enumerate(value):
        entries = row if inner else [row]
        if inner and (not isinstance(row, list) or len(row) != inner[0]):
            raise ValueError(f"{name}[{i}] must be a list of {inner[0]} numbers, not {row!r:.40}")
        for v in entries:
            if not (_is_number(v) or (v is None and not finite)):
                raise ValueError(f"{name}[{i}] holds {v!r:.40}, not a number")
    arr = np.asarray(value, dtype=float).reshape((len(value), *inner))
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} holds a non-finite value")
    return arr


def _check_schema(doc: dict) -> tuple[dict, dict]:
    """Check every field's type and shape (raising TypeError/ValueError/KeyError naming the
    field); the samples and knots as arrays."""
    from .tasks import Task

    for key in ("units", "patient", "bed", "limits", "task", "sheet", "knots", "samples",
                "summary", "check"):
        want = list if key == "sheet" else dict
        if not isinstance(doc[key], want):
            raise ValueError(f"{key} must be {'a list' if want is list else 'an object'}, "
                             f"not {type(doc[key]).__name__}")
    for key in ("mu", "fos"):
        if not (_is_number(doc[key]) and math.isfinite(doc[key]) and doc[key] > 0):
            raise ValueError(f"{key} must be a positive number, not {doc[key]!r:.40}")
    for key in ("fingerprint", "strategy"):
        if not isinstance(doc[key], str):
            raise ValueError(f"{key} must be a string, not {type(doc[key]).__name__}")
    if not isinstance(doc["summary"].get("valid"), bool):
        raise ValueError("summary.valid must be true or false")
    if len(doc["sheet"]) != 2:
        raise ValueError(f"sheet must hold 2 numbers, not {len(doc['sheet'])}")
    _numbers(doc["sheet"], "sheet", (), finite=True)
    samples_in = doc["samples"]
    extra = sorted(set(doc) - set(REQUIRED) - set(OPTIONAL)) or \
        sorted(set(samples_in) - set(SAMPLE_KEYS))
    if "patient_id" in doc and not (doc["patient_id"] is None or isinstance(doc["patient_id"], str)):
        raise ValueError("patient_id must be a string")
    if extra:
        raise ValueError(f"unknown field {extra[0]!r:.40}")
    missing = [k for k in SAMPLE_KEYS if k not in samples_in]
    if missing:
        raise ValueError(f"samples lack {', '.join(missing)}")
    samples = {k: _numbers(samples_in[k], f"samples.{k}", SAMPLE_SHAPES[k], k in FINITE_SAMPLES)
               for k in SAMPLE_KEYS}
    n = samples["t"].size
    if n < 2:
        raise ValueError(f"samples hold {n} sample(s); a plan needs at least 2")
    for k, arr in samples.items():
        if arr.shape[0] != n:
            raise ValueError(f"samples.{k} has {arr.shape[0]} rows, samples.t {n}")
    if not np.all(np.diff(samples["t"]) > 0):
        i = int(np.argmax(np.diff(samples["t"]) <= 0))
        raise ValueError(f"samples.t must increase: t[{i + 1}] = {samples['t'][i + 1]:g} s after "
                         f"t[{i}] = {samples['t'][i]:g} s")
    knots = {}
    unknown = sorted(set(doc["knots"]) - set(KNOT_SHAPES))
    if unknown:
        raise ValueError(f"unknown field 'knots.{unknown[0]:.40}'")
    for k, v in doc["knots"].items():
        knots[k] = _numbers(v, f"knots.{k}", KNOT_SHAPES[k], finite=False)
    if "t" in knots and knots["t"].size and not np.all(np.diff(knots["t"]) > 0):
        raise ValueError("knots.t must increase")
    for k, arr in knots.items():
        if "t" in knots and arr.shape[0] != knots["t"].shape[0]:
            raise ValueError(f"knots.{k} has {arr.shape[0]} rows, knots.t {knots['t'].shape[0]}")
    task = doc["task"]
    for k in ("angle", "dx", "x_start"):
        if k in task and not _is_number(task[k]):
            raise ValueError(f"task.{k} must be a number, not {task[k]!r:.40}")
    t = Task.from_dict(task)      # (its start a StartState, checked as a start)
    if "angle_deg" in task and not (_is_number(task["angle_deg"])
                                    and math.isclose(task["angle_deg"], math.degrees(t.angle))):
        raise ValueError("task.angle_deg must be the task's angle in degrees")
    patient = Patient.from_mapping(doc["patient"], "patient")
    bed = Bed.from_mapping(doc["bed"], "bed")
    limits = Limits.from_mapping(doc["limits"], "limits")
    if doc["units"] != UNITS:
        raise ValueError("units differ from this cradle's (SI units, see planner.planfile.UNITS)")
    if doc["strategy"] not in STRATEGIES:
        raise ValueError(f"strategy {doc['strategy']!r:.40} is not one of {', '.join(STRATEGIES)}")
    if doc["fingerprint"] != fingerprint(patient, bed):
        raise ValueError("fingerprint does not match the plan's own patient and bed")
    if not (math.isclose(doc["mu"], patient.mu, rel_tol=1e-12)
            and math.isclose(doc["fos"], limits.factor_of_safety, rel_tol=1e-12)):
        raise ValueError("mu and fos differ from the plan's own patient and limits")
    if "duration_s" in doc["summary"] and not _is_number(doc["summary"]["duration_s"]):
        raise ValueError("summary.duration_s must be a number")
    return samples, knots


def plan_objects(doc: dict) -> tuple[Patient, Bed, Limits]:
    """The patient, bed and limits a loaded plan was made with."""
    return (Patient.from_mapping(doc["patient"], "patient"), Bed.from_mapping(doc["bed"], "bed"),
            Limits.from_mapping(doc["limits"], "limits"))

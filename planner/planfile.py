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
from .params import Bed, Limits, Patient

SCHEMA_VERSION = 1
UNITS = {"length": "m", "angle": "rad", "time": "s", "mass": "kg", "force": "N",
         "torque": "N m", "p": "[x_c m, y_c m, phi rad, alpha rad]",
         "q": "[theta1 rad, theta2 rad, gamma1 rad, gamma2 rad]"}
REQUIRED = ("schema_version", "units", "patient", "bed", "limits", "mu", "fos", "task",
            "strategy", "fingerprint", "sheet", "knots", "samples", "summary", "check", "sha256")
SAMPLE_KEYS = ("t", "p", "q", "qdot", "qddot", "margin", "margin_with_fos", "tension",
               "p_replayed")


def fingerprint(patient: Patient, bed: Bed) -> str:
    """SHA-256 identifying the patient and bed parameters a plan was made for."""
    blob = json.dumps({"patient": patient.to_dict(), "bed": bed.to_dict()}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _jsonable(obj: Any):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return None if not math.isfinite(v) else v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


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
    return write_atomically(path, json.dumps(doc, indent=1, sort_keys=True, allow_nan=False), "plan")


def write_atomically(path: str | Path, text: str, what: str = "file") -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder, fsync'ed and
    renamed: a crash leaves the old file or none, never half of one. A :class:`DataError`
    naming ``what`` if it cannot be written."""
    out = Path(path)
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except OSError as exc:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise DataError(f"cannot write {what} {out}: {exc}", hint="choose a writable path") from None
    return out


def load(path: str | Path) -> dict:
    """Read and verify a plan file; returns the document with arrays as NumPy arrays under
    ``knots`` and ``samples``."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise DataError(f"plan file not found: {p}", hint="check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read plan {p}: {exc}", hint="check the file") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{p} is not a complete JSON plan (truncated or corrupted at line "
                        f"{exc.lineno}, column {exc.colno})", hint="re-create it with cradle plan") from None
    if not isinstance(doc, dict):
        raise DataError(f"{p} is not a plan (top level is not an object)",
                        hint="re-create it with cradle plan")
    missing = [k for k in REQUIRED if k not in doc]
    if missing:
        raise DataError(f"{p} is not a valid plan: missing {', '.join(missing)}",
                        hint="re-create it with cradle plan")
    if doc["schema_version"] != SCHEMA_VERSION:
        raise DataError(f"{p} has schema_version {doc['schema_version']!r}, this cradle reads "
                        f"{SCHEMA_VERSION}", hint="re-create the plan with this version")
    try:
        actual = content_hash(doc)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{p} holds values that are not plain JSON: {exc}", hint="re-create it") from None
    if actual != doc["sha256"]:
        raise DataError(f"{p} fails its SHA-256 check: it was edited or corrupted after it "
                        "was saved", hint="re-create it with cradle plan; never edit a plan by hand")
    try:
        samples = {k: np.asarray(doc["samples"][k], dtype=float) for k in SAMPLE_KEYS}
        n = samples["t"].size
        for k in ("p", "q", "qdot", "qddot", "p_replayed"):
            if samples[k].shape != (n, 4):
                raise ValueError(f"samples.{k} has shape {samples[k].shape}, expected ({n}, 4)")
        if not np.all(np.isfinite(samples["q"])):
            raise ValueError("samples.q holds a non-finite value")
        knots = {k: np.asarray(v, dtype=float) for k, v in doc["knots"].items()}
        Patient.from_mapping(doc["patient"], "patient")
        Bed.from_mapping(doc["bed"], "bed")
        Limits.from_mapping(doc["limits"], "limits")
    except (TypeError, ValueError, KeyError) as exc:
        raise DataError(f"{p} is not a valid plan: {exc}", hint="re-create it with cradle plan") from None
    doc["samples"] = samples
    doc["knots"] = knots
    return doc


def plan_objects(doc: dict) -> tuple[Patient, Bed, Limits]:
    """The patient, bed and limits a loaded plan was made with."""
    return (Patient.from_mapping(doc["patient"], "patient"), Bed.from_mapping(doc["bed"], "bed"),
            Limits.from_mapping(doc["limits"], "limits"))

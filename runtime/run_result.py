"""What a run leaves: its summary (the fields of ``cradle execute --json``) and its
per-tick log, saved and loaded as one JSON document."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from planner.errors import DataError
from planner.files import LOG_MAX_BYTES, read_input_text
from planner.planfile import write_atomically

from .recorder import clean_record


def max_slip_mm(log: list[dict]) -> float | None:
    """The largest slip [mm] of a run's log, from its ``slip_total`` records [m] (the
    virtual bed's truth); None when no record has one: on the real bed the slip of a
    patient is not measured (found by a hostile test: a serial run whose patient slid 30
    mm, by the emulator's account, reported "slip 0.000 mm")."""
    slips = [r["slip_total"] for r in log if r.get("slip_total") is not None]
    return 1e3 * float(max(slips)) if slips else None


def slip_text(slip_mm: float | None) -> str:
    """``slip X mm``, or that it was not measured (the real bed)."""
    return "slip not measured (the real bed)" if slip_mm is None else f"slip {slip_mm:.3f} mm"


RUN_KIND = "cradle-run"
RUN_SCHEMA_VERSION = 1


@dataclass
class ExecutionResult:
    """``summary``: final error [mm, deg], slip [mm], limit violations, halt reason, tick
    times [ms] ...; ``log``: one record per control tick (see :mod:`runtime.recorder`)."""

    summary: dict
    log: list[dict] = field(repr=False, default_factory=list)

    def save(self, path: str | Path) -> Path:
        """Write the run as one JSON document, atomically (a crash leaves the old file or
        none, never half of one); the path."""
        doc = {"kind": RUN_KIND, "schema_version": RUN_SCHEMA_VERSION,
               "summary": clean_record(self.summary), "log": [clean_record(r) for r in self.log]}
        return write_atomically(path, json.dumps(doc, separators=(",", ":")), "run")

    @classmethod
    def load(cls, path: str | Path) -> ExecutionResult:
        """Read a run saved by :meth:`save`."""
        p = Path(path)
        text = read_input_text(p, "run file", LOG_MAX_BYTES)
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DataError(f"cannot read the run {p}: {exc}", hint="check the file") from None
        if not (isinstance(doc, dict) and doc.get("kind") == RUN_KIND
                and doc.get("schema_version") == RUN_SCHEMA_VERSION
                and isinstance(doc.get("summary"), dict) and isinstance(doc.get("log"), list)
                and all(isinstance(r, dict) for r in doc["log"])):
            raise DataError(f"{p} is not a saved cradle run (schema {RUN_SCHEMA_VERSION})",
                            hint="save runs with ExecutionResult.save; logs of cradle execute "
                                 "--log are read by cradle replay")
        return cls(doc["summary"], doc["log"])


RunResult = ExecutionResult
"""The public name of a run's result."""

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

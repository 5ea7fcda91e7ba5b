"""A plan as an object: the document that is saved (:mod:`planner.planfile`) and, for a
plan just made, how it was made (the checker's report, the NLP solution, the attempts and
the timings). ``Plan.load`` / ``plan.save`` own the file; the executor and the checker
accept a ``Plan`` or its document."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import planfile
from .params import Bed, Limits, Patient
from .tasks import Task

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from .checker import CheckReport


@dataclass
class Plan:
    """``doc``: the plan document (patient, bed, limits, task, samples at the control rate
    in SI units, summary, check); ``report``: the replay check's report when the plan was
    just made or checked; ``nlp``: the NLP solution (None for the thesis strategy or a
    loaded plan); ``attempts``: NLP solves used; ``timings``: seconds per stage."""

    doc: dict
    report: CheckReport | None = None
    nlp: Any = None
    attempts: int = 1
    timings: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ file
    @classmethod
    def load(cls, path: str | Path) -> Plan:
        """Read and verify a plan file (:func:`planner.planfile.load`)."""
        return cls(planfile.load(path))

    def save(self, path: str | Path) -> Path:
        """Write the plan file atomically (:func:`planner.planfile.save`); the path."""
        return planfile.save(self.doc, path)

    # ------------------------------------------------------------------ contents
    @property
    def summary(self) -> dict:
        """The figures of ``cradle plan --json`` (``duration_s``, ``valid``, margins ...)."""
        return self.doc["summary"]

    @property
    def valid(self) -> bool:
        """Whether the plan passed its replay check when it was made."""
        return bool(self.summary["valid"])

    @property
    def duration_s(self) -> float:
        """Duration of the motion [s]."""
        return float(self.summary["duration_s"])

    @property
    def samples(self) -> dict[str, np.ndarray]:
        """The samples at the control rate: ``t`` [s], ``p`` (n, 4), ``q``, ``qdot``, ``qddot``."""
        return self.doc["samples"]

    @property
    def patient(self) -> Patient:
        return Patient.from_mapping(self.doc["patient"], "patient")

    @property
    def patient_id(self) -> str | None:
        """The id of the patient profile the plan was made for (None if made without one)."""
        return self.doc.get("patient_id")

    @property
    def bed(self) -> Bed:
        return Bed.from_mapping(self.doc["bed"], "bed")

    @property
    def limits(self) -> Limits:
        return Limits.from_mapping(self.doc["limits"], "limits")

    @property
    def task(self) -> Task:
        return Task.from_dict(self.doc["task"])

    def check(self) -> CheckReport:
        """Replay the plan through the forward model now (:func:`planner.checker.check_document`)."""
        from .checker import check_document

        self.report = check_document(self.doc)
        return self.report


def as_document(plan: Plan | dict) -> dict:
    """The plan document of a :class:`Plan` or of a document."""
    return plan.doc if isinstance(plan, Plan) else plan

"""The friction of one patient from the bed's own run logs (``cradle calibrate-mu``).

Every logged state the sheet held without slip needed ``|ln(T1/T2)| / (pi - alpha)`` of
friction (the log's ``friction_needed``, from the slip observer's geometric tensions,
:mod:`runtime.slip_observer`): the largest of them is a lower bound on mu. A run whose
observer detected slip had, at the onset, a state that needed at least mu (the capstan
condition holds with equality there): the largest ``friction_needed`` up to the detection is
an upper bound, and an estimate. States within :data:`ONSET_GUARD_TICKS` of a detection are
left out of the lower bound (the slide may have begun before it was seen).

What it assumes: the tensions are those of the quasi-static body on the sheet. A push, or a
centre of mass far off, moves the body by a force the model does not see, so a slip it
causes is taken for an onset at a smaller friction: measured by a hostile test, a run with
a 0.3 m shift of the centre of mass (true mu 0.2) gave ``mu <= 0.160``, a 200 N m push the
same. The error is on the safe side (a lower mu plans more cautiously), but such a run says
nothing about the sheet. The executor tells such an onset (its log's ``slip_explained``
false from the detection on: the alarm's state needed far more friction than any held
before it, or the model put the load on the other side, :mod:`runtime.slip_observer`):
its onset is then no estimate and no upper bound, and is named in a warning; the states
held before it still bound mu from below. A log of an executor before that field counts
every onset.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from planner.errors import DataError
from planner.params import PATIENT_RANGES

from .recorder import is_number

logger = logging.getLogger(__name__)

MEASUREMENT_TOLERANCE = 0.05
"""Relative uncertainty of a logged state's ``friction_needed`` [-]: it is measured through
the tracker and the model, so the interval is widened by this each way (``mu_low`` times
``1 - tol``, ``mu_high`` times ``1 + tol``; the estimate is the onsets' mean as measured).
Measured: the onset estimates within 3.2 % of the true friction in ``make bench`` (120
slipping runs, 90-110 % patient sizes, the demo's noise); found by a hostile test, without
a tolerance the interval left the truth out on both sides: a held state at twice the demo's
tracker noise read 0.1207 for a true 0.12 (``mu >= 0.121``, unsafe), onsets of a patient
30 % heavier than entered 0.0997 for 0.1 and of a 10 % larger one 0.0689 for 0.07."""
ONSET_GUARD_TICKS = 5
"""Ticks before a detection that do not count as held [-]."""
FRICTION_NEEDED_MAX = PATIENT_RANGES["mu"][1]
"""The most friction a state of a run log can have needed [-]: the largest friction
coefficient a patient may have (:data:`planner.params.PATIENT_RANGES`; skin or a garment on
a sheet is 0.1 to 0.6). A state held without slip, or the onset of a slip, needed at
most the sheet's mu, so a larger ``friction_needed`` there is no measurement (a corrupted
log: measured before, ``1e300`` gave a bound of 300 digits, exit 0)."""
MU_LOWEST = PATIENT_RANGES["mu"][0]
"""The lowest friction coefficient a patient may have (:data:`planner.params.PATIENT_RANGES`)
[-]: a lower bound below it says nothing about the patient."""


@dataclass
class FrictionInterval:
    """``mu_low`` (every run's held states; 0 without one), ``mu_high`` (None without an
    onset), both widened by :data:`MEASUREMENT_TOLERANCE`, ``mu_estimate`` (the mean of the
    onsets' estimates, None without one), ``runs``,
    ``onsets`` (per run with slip: the file and its estimate), ``unexplained`` (the onsets
    left out: the file and the time of a slip the model's tensions did not explain), the
    patient's fingerprint; all mu dimensionless. :attr:`bounded_below`: whether ``mu_low``
    says anything (at least :data:`MU_LOWEST`)."""

    mu_low: float
    mu_high: float | None
    mu_estimate: float | None
    runs: int
    patient_fingerprint: str
    onsets: list[dict] = field(default_factory=list)
    patient_id: str | None = None
    """The patient's id, as the runs name it (None: the runs name none)."""
    unexplained: list[dict] = field(default_factory=list)

    @property
    def bounded_below(self) -> bool:
        return self.mu_low >= MU_LOWEST

    def to_dict(self) -> dict:
        return {"mu_low": self.mu_low, "bounded_below": self.bounded_below,
                "mu_high": self.mu_high, "mu_estimate": self.mu_estimate,
                "runs": self.runs, "patient_fingerprint": self.patient_fingerprint,
                "patient_id": self.patient_id,
                "onsets": self.onsets, "unexplained_onsets": self.unexplained,
                "tolerance": MEASUREMENT_TOLERANCE,
                "source": "calibrated from run logs"}


def _run_header(path: str | Path, log: list[dict]) -> dict:
    head = log[0].get("run") if isinstance(log[0], dict) else None
    if not isinstance(head, dict) or not isinstance(head.get("patient_fingerprint"), str):
        raise DataError(f"{path} is not a run log of this cradle (its first record names no "
                        "patient)", hint="give logs written by cradle execute --log")
    if not any(is_number(r.get("friction_needed")) for r in log):
        # (all null: before, "no lower bound ... runs too short or too gentle", exit 0)
        raise DataError(f"{path} has no measured friction_needed (a log without the slip "
                        "observer, or one whose observer never had a measurement)",
                        hint="give logs written by cradle execute --log")
    return head


def _check_needed(path, log: list[dict], upto: int) -> None:
    """Refuse (:class:`DataError`) a ``friction_needed`` below 0 in ``log`` (it is
    ``|ln(T1/T2)| / (pi - alpha)``), or above :data:`FRICTION_NEEDED_MAX` in its first
    ``upto`` records (the states held and the onset). Its type is the tick's
    (:func:`runtime.recorder.check_tick`)."""
    for i, r in enumerate(log):
        v = r.get("friction_needed")
        if is_number(v) and (v < 0.0 or (i < upto and v > FRICTION_NEEDED_MAX)):
            raise DataError(f"{path} line {i + 1}: friction_needed = {v:g} is not a friction "
                            f"a state can need (0 to {FRICTION_NEEDED_MAX:g})",
                            hint="the log is corrupted")


def _check_detection_flags(path, log: list[dict]) -> None:
    """Refuse (:class:`DataError`) a log whose ``slip_detected`` flags cannot be the
    executor's: the executor writes the flag on every tick record that carries
    ``friction_needed``, it never goes back from true to false, and a bed holding for a
    re-plan or a relief move (``state`` ``holding (...)``) has detected a slip. Found by a
    hostile test: with the flags removed from a slipping run's log by hand, the run counted
    as one held without slip: its onset was lost (no upper bound, no estimate) and the
    states just before the detection (:data:`ONSET_GUARD_TICKS`) counted as held."""
    seen = False
    for i, r in enumerate(log):
        flag = r.get("slip_detected")
        where = f"{path} line {i + 1}"
        if "friction_needed" in r and not isinstance(flag, bool):
            raise DataError(f"{where}: friction_needed without its slip_detected flag (the "
                            "executor writes both on every tick)",
                            hint="give the logs as cradle execute --log wrote them")
        if seen and flag is False:
            raise DataError(f"{where}: slip_detected is false after a detection (a "
                            "detection is never taken back)", hint="the log is corrupted")
        if flag is False and str(r.get("state", "")).startswith("holding ("):
            raise DataError(f"{where}: the bed holds for a re-plan after a slip but "
                            "slip_detected is false", hint="the log is corrupted")
        seen = seen or flag is True


def _same_runs(logs) -> None:
    """Refuse a run given twice (the same file under two names, or a copy): each counts as
    one run."""
    seen = {}
    for path, log in logs:
        first = json.dumps(log[0], sort_keys=True)   # its wall-clock time tells the run
        if first in seen:
            raise DataError(f"{path} is the same run as {seen[first]}",
                            hint="give each run's log once")
        seen[first] = path


def friction_interval(logs: list[tuple[str | Path, list[dict]]]) -> FrictionInterval:
    """The interval of mu consistent with ``logs`` (``(name, records)`` of one patient)."""
    if not logs:
        raise DataError("no run logs given", hint="give one or more logs of cradle execute --log")
    fingerprints, ids = {}, {}
    for path, log in logs:
        head = _run_header(path, log)
        fingerprints[str(path)] = head["patient_fingerprint"]
        ids[str(path)] = head.get("patient_id")
    _same_runs(logs)
    if len(set(fingerprints.values())) > 1:
        names = ", ".join(f"{p} ({fp[:12]})" for p, fp in fingerprints.items())
        raise DataError(f"the logs are of different patients or beds: {names}",
                        hint="calibrate one patient at a time")
    # the same measurements and mu, but different patients by their ids (found by a hostile
    # test: two patients' runs were pooled as "this patient")
    named = {i for i in ids.values() if i is not None}
    if len(named) > 1 or (named and None in ids.values()):
        names = ", ".join(f"{p} ({'no id' if i is None else repr(i)})" for p, i in ids.items())
        raise DataError(f"the logs are of different patients by their ids: {names}",
                        hint="calibrate one patient at a time")
    mu_low = 0.0
    onsets, unexplained = [], []
    for path, log in logs:
        _check_detection_flags(path, log)
        needed = [r.get("friction_needed") for r in log]
        detected = next((i for i, r in enumerate(log) if r.get("slip_detected")), None)
        held_until = len(log) if detected is None else max(detected - ONSET_GUARD_TICKS, 0)
        _check_needed(path, log, len(log) if detected is None else detected + 1)
        held = [v for v in needed[:held_until] if is_number(v)]
        if held:
            mu_low = max(mu_low, max(held))
        if detected is not None:
            upto = [v for v in needed[:detected + 1] if is_number(v)]
            where = f"{path} line {detected + 1} (t = {log[detected].get('t')} s)"
            if not upto:       # the onset was lost: "no slip in these runs", exit 0
                raise DataError(f"{where}: a slip detected, but no state up to it has a "
                                "measured friction_needed", hint="the log is corrupted")
            if max(upto) < MU_LOWEST:
                # reported all the same (a sheet that held almost nothing is the safe side
                # to know of: a patient given it cannot be planned for), but said (found by a
                # hostile test: an estimate of 0.000, without a word)
                logger.warning("%s: a slip detected at states that needed at most mu = %.3f, "
                               "below any plausible patient's (%g): a push, or a corrupted "
                               "log? check the run before using its estimate", where,
                               max(upto), MU_LOWEST)
            explained = log[detected].get("slip_explained", True)
            if explained not in (True, False):
                raise DataError(f"{where}: slip_explained is {explained!r}, not true or false",
                                hint="the log is corrupted")
            if explained is False:
                logger.warning("%s: a slip the model's tensions did not explain (a push or a "
                               "shifted weight?): its onset is not counted as a friction "
                               "estimate", where)
                unexplained.append({"log": str(path), "t_s": log[detected].get("t")})
                continue
            onsets.append({"log": str(path), "t_s": log[detected].get("t"), "mu": max(upto)})
    mu_high = min((o["mu"] for o in onsets), default=None)
    estimate = sum(o["mu"] for o in onsets) / len(onsets) if onsets else None
    tol = MEASUREMENT_TOLERANCE
    if mu_high is not None and mu_high * (1.0 + tol) < mu_low * (1.0 - tol):
        raise DataError(f"the logs disagree: a state needing mu = {mu_low:.3f} held, but a "
                        f"slip began at {mu_high:.3f}",
                        hint="are these runs of one patient on the same sheet?")
    mu_low *= 1.0 - tol
    mu_high = None if mu_high is None else mu_high * (1.0 + tol)
    return FrictionInterval(float(mu_low), mu_high, estimate, len(logs),
                            next(iter(fingerprints.values())), onsets,
                            next(iter(named), None), unexplained)

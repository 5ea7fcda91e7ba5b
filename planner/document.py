"""The plan document (see :mod:`planner.planfile`): inputs, knots, samples, check and summary.

The summary's peaks are over the samples: ``peak_phi_rate_deg_s`` [deg/s],
``peak_phi_acc_deg_s2`` [deg/s^2], ``peak_phi_jerk_deg_s3`` [deg/s^3] of the planned pose;
where a strategy gives no pose rate, acceleration or jerk, they are the finite differences
(``numpy.gradient``) of the planned pose over the sample times. SI units everywhere else.
"""

from __future__ import annotations

import math

import numpy as np

from .checker import CheckReport
from .params import Bed, Limits, Patient
from .planfile import fingerprint
from .tasks import Task


def build_document(task: Task, patient: Patient, bed: Bed, limits: Limits, strategy: str,
                   sheet, knots: dict, samples, report: CheckReport, solve_time_s: float,
                   iterations: int, pd=None, pa=None, jerk=None) -> dict:
    """The plan document (see :mod:`planner.planfile`) with its summary."""
    t, p, q, qd, qa = samples
    duration = float(t[-1])
    if pd is None:
        pd = np.gradient(p, t, axis=0)
    if pa is None:
        pa = np.gradient(pd, t, axis=0)
    if jerk is None:
        jerk = np.gradient(pa, t, axis=0)
    summary = {
        "task": task.kind, "strategy": strategy, "duration_s": duration,
        "solve_time_s": float(solve_time_s), "iterations": int(iterations),
        "min_margin": report.min_margin, "min_margin_with_fos": report.min_margin_with_fos,
        "peak_phi_rate_deg_s": float(np.degrees(np.max(np.abs(pd[:, 2])))),
        "peak_phi_acc_deg_s2": float(np.degrees(np.max(np.abs(pa[:, 2])))),
        "peak_phi_jerk_deg_s3": float(np.degrees(np.max(np.abs(jerk[:, 2])))),
        "max_tension_n": report.max_tension_n, "valid": bool(report.valid),
        "final_p": [float(v) for v in p[-1]],
        "final_phi_deg": float(np.degrees(p[-1, 2])),
        "limits": {"phi_rate_deg_s": math.degrees(limits.phi_rate),
                   "phi_acc_deg_s2": math.degrees(limits.phi_acc),
                   "phi_jerk_deg_s3": math.degrees(limits.phi_jerk),
                   "com_speed_m_s": limits.com_speed, "com_acc_m_s2": limits.com_acc,
                   "factor_of_safety": limits.factor_of_safety},
    }
    return {
        "patient": patient.to_dict(), "bed": bed.to_dict(), "limits": limits.to_dict(),
        "mu": patient.mu, "fos": limits.factor_of_safety, "task": task.to_dict(),
        "strategy": strategy, "fingerprint": fingerprint(patient, bed), "sheet": list(sheet),
        "knots": {k: np.asarray(v) for k, v in knots.items()},
        "samples": {"t": t, "p": p, "q": q, "qdot": qd, "qddot": qa,
                    "margin": report.margin_per_sample, "margin_with_fos": report.margin_fos_per_sample,
                    "tension": report.tensions, "p_replayed": report.p_replayed},
        "summary": summary, "check": report.to_dict(),
    }

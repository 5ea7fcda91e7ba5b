"""cradle's planner: the one model of the physics (:mod:`planner.model`), every limit
(:mod:`planner.constraints`), the repositioning NLP, ruckig smoothing, the replay check and
the plan file.

The public API, in a few lines::

    from planner import Planner, Task, Patient
    plan = Planner().plan(Task.turn("left", angle_deg=30), Patient())
    plan.save("plan.json"); print(plan.summary["duration_s"])

Names are imported on first use, so ``import planner`` stays cheap.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Planner": "planner.planning", "PlanInfeasible": "planner.planning",
    "Plan": "planner.plan", "Task": "planner.tasks",
    "Patient": "planner.params", "Bed": "planner.params", "Limits": "planner.params",
    "CradleError": "planner.errors",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'planner' has no attribute {name!r}")

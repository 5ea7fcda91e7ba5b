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

from .lazy import lazy_exports

_EXPORTS = {
    "Planner": "planner.planning", "PlanInfeasible": "planner.planning",
    "Plan": "planner.plan", "Task": "planner.tasks",
    "Patient": "planner.params", "Bed": "planner.params", "Limits": "planner.params",
    "CradleError": "planner.errors",
}
__all__ = sorted(_EXPORTS)

__getattr__ = lazy_exports("planner", _EXPORTS, globals())

"""cradle's runtime: the executor (an OSQP correction each control tick under an
independent safety supervisor), the virtual bed, the serial devices and their emulators,
the flight recorder and the turning schedule.

The public API::

    from runtime import execute_on_virtual_bed, Scenario
    run = execute_on_virtual_bed(plan, Scenario.demo())
    print(run.summary["final_error_mm"])

Names are imported on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "execute_on_virtual_bed": "runtime.virtual_run", "Scenario": "runtime.sim.scenario",
    "Executor": "runtime.executor", "ExecutionResult": "runtime.run_result",
    "RunResult": "runtime.run_result", "SupervisorConfig": "runtime.supervisor",
    "PlanRefused": "runtime.supervisor",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'runtime' has no attribute {name!r}")

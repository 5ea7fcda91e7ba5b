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

from planner.lazy import lazy_exports

_EXPORTS = {
    "execute_on_virtual_bed": "runtime.virtual_run", "Scenario": "runtime.sim.scenario",
    "Executor": "runtime.executor", "ExecutionResult": "runtime.run_result",
    "RunResult": "runtime.run_result", "SupervisorConfig": "runtime.supervisor",
    "PlanRefused": "runtime.supervisor",
}
__all__ = sorted(_EXPORTS)

__getattr__ = lazy_exports("runtime", _EXPORTS, globals())

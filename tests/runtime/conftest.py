"""Fixtures of the runtime tests: one model and forward model for the virtual beds, and a
factory that puts an executor on a fresh virtual bed (each execution of the 6.8 s plan takes
about a second: the test modules share their runs in module-scoped fixtures). The default
30-degree left turn loaded as the executor sees it, ``plan_doc``, is in tests/conftest.py."""

from __future__ import annotations

import numpy as np
import pytest

from planner.model.forward import ForwardModel
from planner.model.functions import BedModel
from planner.planfile import plan_objects


@pytest.fixture(scope="session")
def sim_model(plan_doc) -> BedModel:
    return BedModel(plan_objects(plan_doc)[1])


@pytest.fixture(scope="session")
def sim_forward(sim_model) -> ForwardModel:
    return ForwardModel(sim_model)


@pytest.fixture(scope="session")
def make_run(plan_doc, sim_model, sim_forward):
    """``make_run(scenario=None, p_start=None, **executor_kwargs) -> (executor, bed)``:
    a virtual bed under ``scenario`` with the patient at ``p_start`` (default: the plan's
    start) and an executor on it, not yet run."""
    from runtime.executor import Executor
    from runtime.sim.scenario import Scenario
    from runtime.sim.virtual_bed import VirtualBed

    def make(scenario=None, p_start=None, doc=None, **kwargs):
        doc = plan_doc if doc is None else doc
        patient, _, limits = plan_objects(doc)
        start = np.asarray(doc["samples"]["p"][0], float) if p_start is None else p_start
        bed = VirtualBed(sim_model, patient, limits, scenario or Scenario(), start,
                         forward=sim_forward)
        return Executor(doc, bed, model=sim_model, **kwargs), bed

    return make


@pytest.fixture(scope="session")
def demo_qp_run(plan_doc):
    """``execute_on_virtual_bed(plan_doc, Scenario.demo(), "qp")``: the default turn on the
    demo scenario with the QP tracker, run once per session (test_executor,
    test_qp_on_the_demo and test_slip_observer read the same run; ~3 s each)."""
    from runtime.sim.scenario import Scenario
    from runtime.virtual_run import execute_on_virtual_bed

    return execute_on_virtual_bed(plan_doc, Scenario.demo(), "qp")


@pytest.fixture
def emulator(plan_doc, sim_model, sim_forward):
    """The default turn's patient hanging at the plan's start, the bed served on two ptys in
    this process (:class:`runtime.emulate.BedEmulator`); stopped after the test."""
    import sys

    from runtime.emulate import BedEmulator

    patient, bed, limits = plan_objects(plan_doc)
    # the emulated devices answer from threads of this process, beside the physics thread:
    # a short GIL switch interval keeps a reply from waiting behind it (with the default
    # 5 ms, a starved reply missed the driver's 4 x 20 ms and a run stopped on "motors
    # fault", 2 of about 45 runs of the tracker-noise test); and the objects the session has
    # made so far are frozen out of the garbage collector (gc.freeze, as the executor does
    # for its loop): a full collection over them held every thread of this process for up to
    # 62 ms in a run of tests/runtime/test_serial_bed.py alone, more after the whole suite,
    # and a run stopped on "READ_SENSORS after 4 attempts: no answer within 0.02 s" (1 of 5)
    import gc

    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    gc.collect()
    gc.freeze()
    emu = BedEmulator(patient=patient, bed=bed, limits=limits, model=sim_model,
                      forward=sim_forward, p_start=plan_doc["samples"]["p"][0]).start()
    try:
        yield emu
    finally:
        emu.stop()
        gc.unfreeze()
        sys.setswitchinterval(interval)


@pytest.fixture(autouse=True)
def _state_folder(tmp_path_factory, monkeypatch):
    """Logs and audit lines of serial-bed runs (runtime.commissioning.state_folder) go to a
    temporary XDG_STATE_HOME, never the user's; its rollers homed (``cradle home``'s record,
    as on a commissioned bed: a serial bed never homed is refused, tested with a
    configured log folder of its own in test_commissioning.py)."""
    from bed_processes import write_homing

    state = tmp_path_factory.mktemp("state")
    monkeypatch.setenv("XDG_STATE_HOME", str(state))
    write_homing(state / "cradle" / "logs")

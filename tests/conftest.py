"""Shared fixtures of the test suite: nominal parameters, one model per session, and the
airborne reference pose ``p0`` with its sheet state (rollers at gamma = 0)."""

from __future__ import annotations

import copy
import fcntl
import json
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from planner.model.forward import ForwardModel
from planner.model.functions import BedModel
from planner.params import Bed, Limits, Patient

# The interpreted (expanded SX) NLP is the reference: tests that compile it say so.
os.environ["CRADLE_NLP_CODEGEN"] = "0"

# Modest example counts and no deadline: the first CasADi evaluation is slow.
settings.register_profile(
    "cradle", max_examples=30, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
settings.load_profile("cradle")

REALTIME_MODULES = (
    "runtime/drivers/test_flock_of_birds.py", "runtime/drivers/test_motor_controller.py",
    "runtime/emulators/test_motor_emulator.py", "runtime/emulators/test_tracker_emulator.py",
    "runtime/test_cli_logging.py", "runtime/test_cli_runtime.py", "runtime/test_commissioning.py",
    "runtime/test_emulate.py", "runtime/test_emulate_signals.py", "runtime/test_schedule_serial.py",
    "runtime/test_serial_bed.py")
"""Test modules that run devices in real time (serial ports on ptys, emulator processes,
watchdogs, signals): marked ``realtime``, so that ``make test`` runs them on their own after
the rest (which it runs on both cores) and their timing is not disturbed."""


HEAVY_MODULES = (
    "test_notebooks.py", "planner/test_nlp_codegen.py", "runtime/test_slip_observer.py",
    "planner/test_envelope.py", "planner/test_show.py", "planner/test_planning.py",
    "runtime/test_cli_conventions.py", "planner/test_cli.py", "runtime/test_plan_from.py")
"""The test modules that take longest (the notebooks, the compiled NLP, the slip runs, ...),
longest first: collected before the others, each module's tests kept together, so that
``make test``'s two workers (``--dist worksteal``) start on them and end on short tests
(the idle worker takes the other's last tests) instead of one worker finishing a notebook
alone."""


def pytest_collection_modifyitems(config, items):
    root = os.path.dirname(__file__)
    rank = {}
    for item in items:
        rel = os.path.relpath(str(item.fspath), root).replace(os.sep, "/")
        if rel in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)
        rank[item.nodeid] = HEAVY_MODULES.index(rel) if rel in HEAVY_MODULES else len(HEAVY_MODULES)
    items.sort(key=lambda item: rank[item.nodeid])      # stable: the order within a module kept


def _once_per_run(tmp_path_factory, name: str, compute):
    """``compute()`` (a JSON value) once for the whole run: under pytest-xdist the first
    worker to ask computes it and writes it to the run's shared temporary folder (under a
    lock); the other workers read it there. Without xdist, simply ``compute()``."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return compute()
    shared = tmp_path_factory.getbasetemp().parent
    path = shared / name
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.is_file():
            return json.loads(path.read_text())
        value = compute()
        tmp = shared / f"{name}.tmp"
        tmp.write_text(json.dumps(value))
        os.replace(tmp, path)
        return value


P0 = np.array([0.0, 0.13, 0.0, math.radians(100.0)])
"""Airborne reference pose: centred, 13 cm up, flat, alpha = 100 deg."""


@pytest.fixture(scope="session")
def patient() -> Patient:
    return Patient()


@pytest.fixture(scope="session")
def bed() -> Bed:
    return Bed()


@pytest.fixture(scope="session")
def limits() -> Limits:
    return Limits()


@pytest.fixture(scope="session")
def model(bed) -> BedModel:
    return BedModel(bed)


@pytest.fixture(scope="session")
def forward(model) -> ForwardModel:
    return ForwardModel(model)


@pytest.fixture(scope="session")
def p0() -> np.ndarray:
    return P0.copy()


@pytest.fixture(scope="session")
def sheet(model, p0, patient) -> np.ndarray:
    return model.reference_sheet(p0, patient)


@pytest.fixture(scope="session")
def offset_patient() -> Patient:
    """A patient whose centre of mass is off the ellipse centre."""
    return Patient(com_offset=(0.03, -0.02))


@pytest.fixture(scope="session")
def grippy_patient() -> Patient:
    """A patient with large friction (mu = 0.8): nothing slips in the test poses."""
    return Patient(mu=0.8)


@pytest.fixture(scope="session")
def planner():
    """One planner (its NLP is built once, ~5 s) shared by the planning tests."""
    from planner.planning import Planner

    return Planner()


@pytest.fixture(scope="session")
def turn_plan(planner):
    """The default 30-degree left turn for the default patient, planned once."""
    from planner.tasks import Task

    return planner.plan(Task("turn", "left", math.radians(30.0)))


@pytest.fixture(scope="session")
def turn_plan_file(turn_plan, tmp_path_factory):
    from planner import planfile

    return planfile.save(turn_plan.doc, tmp_path_factory.mktemp("plans") / "turn.json")


@pytest.fixture(scope="session")
def plan_doc(turn_plan_file) -> dict:
    """The saved default turn, loaded (arrays as numpy), as ``cradle show`` and the
    executor read it."""
    from planner import planfile

    return planfile.load(turn_plan_file)


@pytest.fixture(scope="session")
def table_comparison(tmp_path_factory) -> dict:
    """:func:`planner.slip.compare_table` (the model against Table 2.1), computed once per
    run (not once per xdist worker: ~15 s)."""
    from planner import slip

    return _once_per_run(tmp_path_factory, "table_comparison.json", slip.compare_table)


@pytest.fixture
def shared_compare_table(table_comparison, monkeypatch):
    """:func:`planner.slip.compare_table` answered from :func:`table_comparison` (the real
    function's result, computed once per run) for the call with the default fit range, as
    the ``cradle compare-table`` command makes it: the tests of the command check its output
    and exit, not the ~15 s search again. Any other call goes to the real function."""
    from planner import slip

    real = slip.compare_table

    def once(*args, **kwargs):
        if args or kwargs:
            return real(*args, **kwargs)
        return copy.deepcopy(table_comparison)

    monkeypatch.setattr(slip, "compare_table", once)
    return table_comparison

"""The notebooks in ``notebooks/`` run top to bottom on a fresh checkout and draw their figures.

Each notebook is executed with nbclient in a fresh IPython kernel of *this* interpreter (a
kernel spec written to a temporary folder and put first on ``JUPYTER_PATH``, so a ``python3``
kernel installed elsewhere on the machine is never picked up), with ``notebooks/`` as the
working directory and the pictures and logs the notebooks write in a temporary folder
(``$CRADLE_NOTEBOOK_OUT``). A cell that raises fails the test; every notebook must display
at least one PNG (a ``display_data`` output with ``image/png``). The notebooks are stored
without outputs and without execution counts, so that they diff cleanly.

Each notebook is meant to run in under :data:`BUDGET_S` seconds on the project's machine; a
slower run is reported as a warning, not a failure (the machine may be busy).

Needs ``nbclient``, ``nbformat`` and ``ipykernel`` (the ``test`` extra).
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
EXPECTED = ("01_no_slip.ipynb", "02_plan_a_turn.ipynb", "03_closed_loop.ipynb", "04_slip.ipynb")
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
BUDGET_S = 60.0
"""Intended wall time of one notebook [s]."""
CELL_TIMEOUT_S = 300
"""nbclient's limit for a single cell [s]."""
KERNEL_NAME = "cradle-test-python"


def _ids(paths):
    return [p.stem for p in paths]


def _notebook_tools():
    try:
        import ipykernel  # noqa: F401
        import nbformat
        from nbclient import NotebookClient
    except ImportError as exc:
        pytest.fail(f"executing the notebooks needs nbclient, nbformat and ipykernel in the test "
                    f"environment ({exc}); they belong in pyproject.toml's test extra "
                    f"(pip install nbclient nbformat ipykernel)", pytrace=False)
    return nbformat, NotebookClient


@pytest.fixture
def this_python_kernel(tmp_path, monkeypatch) -> str:
    """A kernel spec that starts an IPython kernel with the interpreter running the tests."""
    spec = tmp_path / "jupyter" / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "cradle tests", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("CRADLE_NOTEBOOK_OUT", str(tmp_path / "out"))   # the notebooks' files
    return KERNEL_NAME


def test_the_documented_notebooks_exist():
    missing = [n for n in EXPECTED if not (NOTEBOOK_DIR / n).is_file()]
    assert not missing, f"missing notebooks in {NOTEBOOK_DIR}: {', '.join(missing)}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_is_stored_without_outputs(path):
    nb = json.loads(path.read_text())
    dirty = [i for i, cell in enumerate(nb["cells"]) if cell["cell_type"] == "code"
             and (cell.get("outputs") or cell.get("execution_count") is not None)]
    assert not dirty, (f"{path.name}: code cells {dirty} hold outputs or execution counts; "
                       "clear them before committing (Kernel > Restart & Clear Output)")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_runs_and_draws(path, this_python_kernel, record_property):
    nbformat, NotebookClient = _notebook_tools()
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name=this_python_kernel,
                            allow_errors=False,
                            resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    t0 = time.perf_counter()
    client.execute()            # raises CellExecutionError naming the cell that failed
    elapsed = time.perf_counter() - t0
    record_property("duration_s", round(elapsed, 1))

    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    errors = [out for out in outputs if out.get("output_type") == "error"]
    assert not errors, f"{path.name}: {errors[0].get('ename')}: {errors[0].get('evalue')}"
    pngs = [out for out in outputs
            if out.get("output_type") == "display_data" and "image/png" in out.get("data", {})]
    assert pngs, f"{path.name} displayed no PNG figure"
    if elapsed > BUDGET_S:
        warnings.warn(f"{path.name} took {elapsed:.0f} s, over its {BUDGET_S:.0f} s budget",
                      stacklevel=1)

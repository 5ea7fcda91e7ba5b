"""The documents say what the code does: the hazard table cites tests that exist, the figures
quoted from the model are the model's, the paths named exist, and the README links the
documents.

* ``docs/safety.md``: every test id in the hazard table (``tests/path/test_file.py::test_name``,
  optionally with a ``[param]`` suffix) is collected by pytest; a row without a test says
  "not yet tested"; the hazards the table must cover are there.
* ``docs/model.md``: the Table 2.1 comparison quotes what :func:`planner.slip.compare_table`
  returns; every test it names exists.
* Both: every repository path they name exists.
* ``README.md`` links both documents, and its layout names every module.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAFETY = ROOT / "docs" / "safety.md"
MODEL = ROOT / "docs" / "model.md"
README = ROOT / "README.md"

TEST_ID = re.compile(r"`(tests/[\w./-]+\.py::[\w]+(?:\[[^\]`]*\])?)`")
NOT_TESTED = "not yet tested"
REQUIRED_HAZARDS = (
    "slips on the sheet", "bed edge", "tracker", "following error", "corrupted plan file",
    "another patient", "start differs", "workspace", "solver fail", "power", "unreachable",
)
"""Words of the hazards ``docs/safety.md`` must keep (lower case)."""

README_LINES = ("- [`docs/model.md`](docs/model.md): the model, its conventions and "
                "derivations, and where it departs from the thesis",
                "- [`docs/safety.md`](docs/safety.md): the hazards, their mitigations and "
                "the tests that prove them")


def _table_rows(text: str) -> list[list[str]]:
    """Body rows of the first Markdown table whose header has a 'Hazard' column, as cells
    (``\\|`` inside a cell is not a separator)."""
    rows, in_table = [], False
    for line in text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
            if not in_table:
                in_table = any(c.lower() == "hazard" for c in cells)
                continue
            if set("".join(cells)) <= set("-: "):
                continue
            rows.append(cells)
        elif in_table and rows:
            break
    return rows


@pytest.fixture(scope="module")
def hazard_rows() -> list[list[str]]:
    assert SAFETY.is_file(), f"{SAFETY} is missing"
    rows = _table_rows(SAFETY.read_text())
    assert rows, f"no hazard table (a Markdown table with a 'Hazard' column) in {SAFETY}"
    return rows


@pytest.fixture(scope="module")
def collected() -> set[str]:
    """Every test id pytest collects under ``tests/``."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                           "-p", "no:cacheprovider", "tests"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    ids = {line.strip() for line in proc.stdout.splitlines() if "::" in line}
    assert proc.returncode == 0 and ids, (
        f"pytest could not collect the test suite (exit {proc.returncode}):\n"
        f"{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    return ids


def test_every_hazard_row_cites_a_test_or_says_not_yet_tested(hazard_rows):
    bare = [row[:2] for row in hazard_rows
            if not TEST_ID.search(" ".join(row)) and NOT_TESTED not in " ".join(row).lower()]
    assert not bare, f"hazard rows with neither a test id nor '{NOT_TESTED}': {bare}"


def test_every_cited_test_exists(hazard_rows, collected):
    bases = {tid.split("[")[0] for tid in collected}
    cited = sorted({tid for row in hazard_rows for tid in TEST_ID.findall(" ".join(row))})
    assert cited, "the hazard table cites no test"
    missing = sorted({tid.split("::")[0] for tid in cited if not (ROOT / tid.split("::")[0]).is_file()})
    assert not missing, f"docs/safety.md cites test files that do not exist: {', '.join(missing)}"
    unknown = [tid for tid in cited
               if (tid not in collected if "[" in tid else tid not in bases)]
    assert not unknown, ("docs/safety.md cites tests that pytest does not collect (renamed or "
                         "removed? write 'not yet tested' rather than a test that does not "
                         "exist):\n  " + "\n  ".join(unknown))


def test_model_names_only_existing_tests(collected):
    """docs/model.md names tests by function name (`test_...`) in its "Tests:" lines and
    its table of deviations."""
    names = {tid.split("::")[-1].split("[")[0] for tid in collected}
    named = set(re.findall(r"`(test_\w+)`", MODEL.read_text()))
    unknown = sorted(named - names)
    assert not unknown, f"docs/model.md names tests that do not exist: {', '.join(unknown)}"


def test_the_required_hazards_are_in_the_table(hazard_rows):
    hazards = " ".join(row[1].lower() + " " + row[2].lower() for row in hazard_rows if len(row) > 2)
    missing = [h for h in REQUIRED_HAZARDS if h not in hazards]
    assert not missing, f"docs/safety.md's hazard table lost the hazards: {', '.join(missing)}"


def test_model_quotes_the_table_2_1_comparison(table_comparison):
    text = MODEL.read_text()
    result = table_comparison
    quoted = {
        "RMS at the measured mu": f"{result['rms_deg_at_measured_mu']:.3f} deg",
        "fitted mu": f"fitted_mu = {result['fitted_mu']}",
        "RMS at the fitted mu": f"{result['rms_deg_at_fitted_mu']:.3f} deg",
    }
    stale = [f"{what} ({needle})" for what, needle in quoted.items() if needle not in text]
    for row in result["rows"]:
        line = (f"| {row['alpha_deg']:g} | {row['measured_phi_max_deg']:g} | "
                f"{row['model_phi_max_deg']:.3f} | {row['error_deg']:+.3f} |")
        if line.replace("| +", "| ") not in text:
            stale.append(f"row alpha = {row['alpha_deg']:g} ({line})")
    assert not stale, ("docs/model.md quotes other Table 2.1 figures than "
                       "`cradle compare-table --json` gives now; update:\n  " + "\n  ".join(stale))


@pytest.mark.parametrize("doc", [MODEL, SAFETY], ids=["model", "safety"])
def test_paths_named_in_the_documents_exist(doc):
    names = set(re.findall(r"`((?:planner|runtime|tests|notebooks|docs)/[\w./-]+\.(?:py|ipynb|md|csv|png))",
                           doc.read_text()))
    names |= set(re.findall(r"\]\(((?!https?:)[\w./-]+\.(?:png|md))\)", doc.read_text()))
    missing = sorted(n for n in names if not ((ROOT / n).exists() or (doc.parent / n).exists()))
    assert not missing, f"{doc.name} names files that do not exist: {', '.join(missing)}"


@pytest.mark.parametrize("target", ["docs/model.md", "docs/safety.md"])
def test_readme_links_the_document(target):
    text = README.read_text()
    link = re.compile(r"\]\(\s*(?:\./)?" + re.escape(target) + r"(?:#[^)]*)?\s*\)")
    if not link.search(text):
        pytest.fail(f"README.md does not link {target}. Add a Markdown link, e.g. under "
                    "'## Layout':\n" + "\n".join(README_LINES), pytrace=False)


def test_the_readme_layout_names_every_module():
    """The README's layout names each module of both packages (found in session 27: twenty
    modules, among them the weighing, the sheet on the rollers and the commissioning, were
    nowhere in it): the next engineer finds a concept by its module."""
    layout = README.read_text().split("## Layout", 1)[1].split("\n## ", 1)[0]
    modules = sorted(p for pkg in ("planner", "runtime") for p in (ROOT / pkg).rglob("*.py")
                     if p.name != "__init__.py" and "__pycache__" not in p.parts)
    missing = [str(p.relative_to(ROOT)) for p in modules if f"`{p.name}`" not in layout]
    assert not missing, "README.md's layout does not name: " + ", ".join(missing)

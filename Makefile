# make demo: the main job on the virtual bed.  make test: lint, then the whole test suite.
# make test-fast: the suite without the tests marked slow, stopping at the first failure.
# make lint: ruff on everything, mypy on the core (planner/model, constraints, params, errors).
# Each creates .venv with python3 and install the project into it when it is missing or
# stale (pyproject.toml newer than the stamp).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean bytecode

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	@touch $(STAMP)

# The project's bytecode, written ahead: the editable install leaves planner/, runtime/ and
# bench/ uncompiled, and where PYTHONDONTWRITEBYTECODE is set (as on the CI machine) every
# cradle process compiled them again (measured on a fresh clone: `cradle plan turn` 0.89-1.22
# s of CPU without, 0.69-0.80 s with). Files already up to date are skipped.
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q planner runtime bench

demo: bytecode
	$(BIN)/cradle demo

# make test: the linters first (ruff on everything, mypy on the core), then every test: those
# that do not run devices in real time on both cores (pytest-xdist; the longest modules first,
# tests/conftest.py HEAVY_MODULES, and an idle worker takes the other's remaining tests), then
# the real-time ones (ptys, emulator processes, watchdogs) alone, so that their timing is not
# disturbed.
test: lint bytecode
	$(BIN)/python -m pytest -q -n 2 --dist worksteal -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

test-fast: bytecode
	$(BIN)/python -m pytest -q -x -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: bytecode
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) demo-output .pytest_cache
	find planner runtime bench -name __pycache__ -prune -exec rm -rf {} +

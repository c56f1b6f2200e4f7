# The README's two commands: `make trials` (the main job) and `make test`.
# Each creates the virtual environment it needs on a fresh machine.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: trials test test-quick test-faults bench simulate design clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

## The main job: the acceptance trial suite against the emulators.
trials: $(STAMP)
	$(BIN)/rcbench trials

## The whole test suite (unit, end-to-end, fault injection).
test: $(STAMP)
	$(BIN)/python -m pytest

## The quick subset: everything but the slow end-to-end tests.
test-quick: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

## The fault-injection suite alone.
test-faults: $(STAMP)
	$(BIN)/python -m pytest -m faults

## The benchmarks behind the README's table.
bench: $(STAMP)
	$(BIN)/python bench/run_all.py

simulate: $(STAMP)
	$(BIN)/rcbench simulate

design: $(STAMP)
	$(BIN)/rcbench design

clean:
	rm -rf $(VENV) runs .pytest_cache

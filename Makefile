# Two entry points (see README): `make sim` runs the simulated clamping experiment,
# `make test` runs the whole test suite. Both create ./.venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: sim test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

sim: $(STAMP)
	$(BIN)/crane-hil run --sim

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check crane_hil tests tools

bench: $(STAMP)
	$(BIN)/python tools/bench_sim.py
	$(BIN)/python tools/bench_bus.py

clean:
	rm -rf $(VENV) runs

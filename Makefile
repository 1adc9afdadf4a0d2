# One entry per task; each creates the virtual environment and installs on first use.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
CONFIG  ?= smoke

.PHONY: run test test-x64 bench bench-quick clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/neuromech run $(CONFIG)

test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q tests

test-x64: $(STAMP)
	JAX_PLATFORMS=cpu JAX_ENABLE_X64=1 $(BIN)/python -m pytest -q tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_step.py

bench-quick: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python benchmarks/bench_step.py --quick

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache

# Quick start: `make run` and `make test` on a fresh clone. Both create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@echo "compiling the robots' per-tick kernels (once, about 25 s; cached beside their modules)"
	$(BIN)/python -c "from rt_pipeline.experiment.config import load_config; from rt_pipeline.launch.lockstep import prepare_lockstep; prepare_lockstep(load_config('exp2_set1'))"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/rtp run

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not realtime" -n 2
	$(BIN)/python -m pytest -q -m realtime --durations=10

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py

clean:
	rm -rf $(VENV) out .pytest_cache

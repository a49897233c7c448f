# Everything installs itself: `make test` and `make apor-mini` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: install apor apor-mini test test-unit test-fast mutation bench llm-serve eval clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,local,report]'
	touch $@

install: $(VENV)/.installed

apor: install
	$(BIN)/apor run --config configs/apor.yaml

apor-mini: install
	$(BIN)/apor run --config configs/mini.yaml

test: install
	$(BIN)/python -m pytest

# The pure tier (tests/unit: no server, no subprocess, no browser), under a minute.
test-unit: install
	$(BIN)/python -m pytest tests/unit

test-fast: install
	$(BIN)/python -m pytest -m "not slow"

# Mutation testing of the modules that compute the figures or decide the load (tools/mutation.py
# names them by role), over the unit tier; MODULE=limiter runs one. Long: not part of `make test`.
$(VENV)/.mutation-installed: $(VENV)/.installed
	$(BIN)/pip install --quiet -e '.[dev,local,report,mutation]'
	touch $@

mutation: $(VENV)/.mutation-installed
	$(BIN)/python tools/mutation.py $(MODULE)

bench: install
	$(BIN)/python bench/bench_generation.py overhead
	$(BIN)/python bench/bench_generation.py utilisation
	$(BIN)/python bench/bench_generation.py gpu-sim
	$(BIN)/python bench/bench_scenarios.py
	$(BIN)/python bench/bench_fidelity.py
	$(BIN)/python bench/bench_pem.py
	$(BIN)/python bench/bench_view.py
	$(BIN)/python bench/bench_score.py
	$(BIN)/python bench/bench_validate.py
	$(BIN)/python bench/bench_eval.py

llm-serve: install
	$(BIN)/apor llm serve

eval: install
	$(BIN)/apor eval --dataset datasets/apor --config configs/eval.yaml

clean:
	rm -rf $(VENV) .pytest_cache

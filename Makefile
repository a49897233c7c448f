# Everything installs itself: `make test` and `make apor-mini` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# llama-cpp-python is built from source; the native build crashed every request on these
# machines (general-protection fault in libggml-cpu), so build a portable AVX2 binary.
export CMAKE_ARGS ?= -DGGML_NATIVE=OFF -DGGML_AVX2=ON -DGGML_FMA=ON -DGGML_F16C=ON

.PHONY: install apor apor-mini test test-unit test-fast bench llm-serve eval clean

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

bench: install
	$(BIN)/python bench/bench_generation.py overhead
	$(BIN)/python bench/bench_generation.py utilisation
	$(BIN)/python bench/bench_generation.py gpu-sim
	$(BIN)/python bench/bench_generation.py answer-tokens
	$(BIN)/python bench/bench_scenarios.py
	$(BIN)/python bench/bench_fidelity.py
	$(BIN)/python bench/bench_pem.py
	$(BIN)/python bench/bench_view.py

llm-serve: install
	$(BIN)/apor llm serve

eval: install
	$(BIN)/apor eval --dataset datasets/apor --config configs/eval.yaml

clean:
	rm -rf $(VENV) .pytest_cache

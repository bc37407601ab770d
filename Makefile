# Set-up and checks. `make demo` and `make test` each work on a fresh machine: they make a virtual environment,
# install torch==2.13.0 FIRST (a CPU wheel; any other torch request downloads a multi-GB CUDA build), then the rest.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: venv install install-test demo test lint docs bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python

install: venv
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[extra]"

install-test: venv
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[tests,extra,zoo,docs]" torch==2.13.0

demo: install
	$(BIN)/python -m sb3_lapg.demo

lint:
	$(BIN)/ruff check .

docs:
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs docs/_build/html

test: install-test lint
	$(BIN)/python -m pytest -q
	$(MAKE) docs

bench: install-test
	$(BIN)/python benchmarks/bench_gradients.py
	$(BIN)/python benchmarks/bench_throughput.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_cartpole_lapg.py

clean:
	rm -rf $(VENV) docs/_build .pytest_cache .ruff_cache

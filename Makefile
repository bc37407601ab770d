# Set-up and checks. `make demo` and `make test` each work on a fresh machine: they make a virtual environment,
# install torch==2.13.0 FIRST (a CPU wheel; any other torch request downloads a multi-GB CUDA build), then the rest
# with the exact versions of requirements/lock.txt (as pip constraints), so that they give the same result next month.
# `make test-latest` ignores the lock (newest releases); `make test-lowest` installs the lowest versions that
# pyproject.toml claims (requirements/lowest.txt); `make lock` regenerates the lock.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
LOCK := requirements/lock.txt
LOWEST := requirements/lowest.txt
# pip itself is pinned too: a new pip can change resolution or refuse a constraint
PIP_VERSION := 26.3.1
PIP_TOOLS_VERSION := 7.7.0
TORCH := torch==2.13.0
TEST_EXTRAS := tests,extra,zoo,docs
# the tests that compare with mpe2, re-run against the older mpe2 by test-latest (mpe2 1.1 has simple_spread_v3)
MPE2_OLD := 1.1.1
MPE2_TESTS := tests/test_cooperative_navigation.py tests/test_pettingzoo_api.py tests/test_agent_vec_env.py \
	tests/test_multi_agent.py

.PHONY: venv install install-test demo test lint docs bench clean lock test-latest test-lowest test-sb3 test-zoo fuzz

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "pip==$(PIP_VERSION)"

venv: $(BIN)/python

install: venv
	$(BIN)/pip install --quiet -c $(LOCK) $(TORCH)
	$(BIN)/pip install --quiet -c $(LOCK) -e ".[extra]"

install-test: venv
	$(BIN)/pip install --quiet -c $(LOCK) $(TORCH)
	$(BIN)/pip install --quiet -c $(LOCK) -e ".[$(TEST_EXTRAS)]"

demo: install
	$(BIN)/python -m sb3_lapg.demo

lint:
	$(BIN)/ruff check .

docs:
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs docs/_build/html

# hypothesis fuzzing of model files, YAML configs and torchrun messages: 10,000 cases (make test runs 300)
fuzz: install-test
	SB3_LAPG_FUZZ_EXAMPLES=10000 $(BIN)/python -m pytest -q -p no:cacheprovider tests/test_fuzz.py

test: install-test lint
	$(BIN)/python -m pytest -q
	$(MAKE) docs

# SB3's own public-API tests (SB3 2.9.2's, ported in tests/sb3_compat/) on LAPG and DistPG against the installed
# SB3; `make test` runs them too (they are under tests/)
test-sb3: install-test
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/sb3_compat

# RL Zoo's own tests (rl_zoo3 2.9.2's, ported in tests/zoo_compat/) and the shim's, slow cases included; `make test`
# runs all but the slow cases
test-zoo: install-test
	SB3_LAPG_ZOO_SLOW=1 $(BIN)/python -m pytest -q -p no:cacheprovider tests/zoo_compat tests/test_zoo.py \
		tests/test_zoo_parsing.py

# Regenerate the lock from pyproject.toml's ranges (every extra) and requirements/torch.in, with pip-tools in a venv
# of its own. torch is written without the local build tag, so that the lock also works where PyPI's build is used.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet "pip==$(PIP_VERSION)" "pip-tools==$(PIP_TOOLS_VERSION)"
	.venv-lock/bin/pip-compile --quiet --all-extras --strip-extras --allow-unsafe --no-emit-index-url \
		--no-emit-find-links --upgrade -o $(LOCK) pyproject.toml requirements/torch.in
	sed -i 's/^torch==\([0-9.]*\)+[a-z0-9]*$$/torch==\1/' $(LOCK)
	rm -rf .venv-lock

# Tomorrow's dependencies: a fresh venv with the newest release of everything (the lock ignored; torch stays the CPU
# wheel, override with TORCH=...), the same checks as `make test`, then the mpe2 parity tests again on mpe2 1.1.
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install --quiet --upgrade pip
	.venv-latest/bin/pip install --quiet $(TORCH)
	.venv-latest/bin/pip install --quiet --upgrade --upgrade-strategy eager -e ".[$(TEST_EXTRAS)]" $(TORCH)
	.venv-latest/bin/pip list --format=freeze > .venv-latest/versions.txt
	.venv-latest/bin/ruff check .
	.venv-latest/bin/python -m pytest -q
	.venv-latest/bin/python -m sphinx -W --keep-going -q -b html docs docs/_build/html-latest
	.venv-latest/bin/pip install --quiet "mpe2==$(MPE2_OLD)"
	.venv-latest/bin/python -m pytest -q $(MPE2_TESTS)

# The lowest versions pyproject.toml claims (requirements/lowest.txt), in a fresh venv: the test suite without the
# RL Zoo and docs extras (whose own lower bounds are checked by the zoo tests under the lock).
test-lowest:
	rm -rf .venv-lowest
	$(PYTHON) -m venv .venv-lowest
	.venv-lowest/bin/python -m pip install --quiet "pip==$(PIP_VERSION)"
	.venv-lowest/bin/pip install --quiet -c $(LOWEST) $(TORCH)
	.venv-lowest/bin/pip install --quiet -c $(LOWEST) -e ".[tests,extra]"
	.venv-lowest/bin/pip list --format=freeze > .venv-lowest/versions.txt
	.venv-lowest/bin/python -m pytest -q -p no:cacheprovider

bench: install-test
	$(BIN)/python benchmarks/bench_gradients.py
	$(BIN)/python benchmarks/bench_throughput.py
	$(BIN)/python benchmarks/bench_throughput.py --memory
	$(BIN)/python benchmarks/bench_multi_agent.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_cartpole_lapg.py
	$(BIN)/python benchmarks/bench_profile.py

clean:
	rm -rf $(VENV) .venv-latest .venv-lowest .venv-lock docs/_build .pytest_cache .ruff_cache

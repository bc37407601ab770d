"""The ``zoo_slow`` marker: ported RL Zoo cases left out of the default run (``SB3_LAPG_ZOO_SLOW=1`` runs them)."""

from __future__ import annotations

import importlib.util
import os

import pytest

SLOW_ENV = "SB3_LAPG_ZOO_SLOW"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"zoo_slow: a slow ported RL Zoo case, run only with {SLOW_ENV}=1")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get(SLOW_ENV) == "1":
        return
    skip = pytest.mark.skip(reason=f"slow ported RL Zoo case: run with {SLOW_ENV}=1 (tests/zoo_compat/README.md)")
    for item in items:
        if "zoo_slow" in item.keywords:
            item.add_marker(skip)


# data/ holds the port's env package and config files (test_env.py is an env, not a test module)
collect_ignore = ["data"]

#: without the zoo extra (rl_zoo3, optuna) nothing here can run: the files are not collected, and the run's summary
#: says so
MISSING = [name for name in ("rl_zoo3", "optuna") if importlib.util.find_spec(name) is None]
if MISSING:
    collect_ignore_glob = ["test_*.py"]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:  # shown with -q too
    if MISSING:
        terminalreporter.write_line(f"tests/zoo_compat: not collected, {', '.join(MISSING)} not installed (the zoo "
                                    "extra)")


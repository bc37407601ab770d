"""SB3's tests run short rollouts: LAPG's warnings about episodes cut by the end of a rollout are noise here."""

import pytest
import stable_baselines3

#: the SB3 release these tests come from (README.md); an older SB3 lacks APIs they import (SB3 2.8, which make
#: test-lowest installs, predates the port), so under it they are not collected, and the run's summary says so
PORTED_FROM = (2, 9)
INSTALLED = tuple(int(part) for part in stable_baselines3.__version__.split(".")[:2])
if INSTALLED < PORTED_FROM:
    collect_ignore_glob = ["test_*.py"]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:  # shown with -q too
    if INSTALLED < PORTED_FROM:
        terminalreporter.write_line(f"tests/sb3_compat: not collected, SB3 {stable_baselines3.__version__} is older "
                                    "than the port's 2.9")


_ROLLOUT_WARNINGS = ("ignore:sub-env .* completed no episode", "ignore:.* steps belong to an episode cut",
                     "ignore:No learner has uploaded", "ignore:n_episodes=")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "sb3_compat" in item.nodeid:
            item.add_marker(pytest.mark.filterwarnings(*_ROLLOUT_WARNINGS), append=False)

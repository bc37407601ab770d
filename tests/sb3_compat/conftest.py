"""SB3's tests run short rollouts: LAPG's warnings about episodes cut by the end of a rollout are noise here."""

import pytest

_ROLLOUT_WARNINGS = ("ignore:sub-env .* completed no episode", "ignore:.* steps belong to an episode cut",
                     "ignore:No learner has uploaded", "ignore:n_episodes=")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "sb3_compat" in item.nodeid:
            item.add_marker(pytest.mark.filterwarnings(*_ROLLOUT_WARNINGS), append=False)

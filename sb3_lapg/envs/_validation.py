"""Argument checks shared by the environment classes; every error names the argument, the value and what is allowed."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

REWARD_MODES = ("lapg", "simple_spread")
RENDER_MODES = (None, "rgb_array")


def check_int(name: str, value: Any, minimum: int) -> int:
    """Return ``value`` as an int, or raise ValueError unless it is an integer ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_choice(name: str, value: Any, allowed: Sequence[Any]) -> Any:
    """Raise ValueError unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)!r}, got {value!r}")
    return value


def check_float(name: str, value: Any, low: float, high: float = math.inf) -> float:
    """Return ``value`` as a float, or raise ValueError unless it is a finite real number in ``[low, high]``."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number in [{low}, {high}], got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(f) or not low <= f <= high:
        raise ValueError(f"{name} must be a finite number in [{low}, {high}], got {value!r}")
    return f


def check_reward_coefs(value: Any, n_agents: int) -> np.ndarray:
    """Validate per-agent reward coefficients: ``None`` (all ones) or ``n_agents`` finite numbers ``> 0``."""
    if value is None:
        return np.ones(n_agents)
    try:
        coefs = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"reward_coefs must be None or a sequence of {n_agents} finite numbers > 0, got {value!r}"
        ) from None
    if coefs.shape != (n_agents,) or not np.all(np.isfinite(coefs)) or not np.all(coefs > 0):
        raise ValueError(f"reward_coefs must be None or a sequence of {n_agents} finite numbers > 0, got {value!r}")
    return coefs.copy()


def check_spawn(low: Any, high: Any, name_low: str = "spawn_low", name_high: str = "spawn_high") -> tuple:
    """Validate the initial-state box: scalars or length-2 sequences (x, y), finite, with ``low < high``.

    :return: ``(low, high)`` as float64 arrays of shape ``(2,)``.
    """
    arrays = []
    for name, v in ((name_low, low), (name_high, high)):
        try:
            a = np.broadcast_to(np.asarray(v, dtype=np.float64), (2,)).copy()
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a finite number or a pair (x, y) of finite numbers, got {v!r}") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be a finite number or a pair (x, y) of finite numbers, got {v!r}")
        arrays.append(a)
    if not np.all(arrays[0] < arrays[1]):
        raise ValueError(
            f"{name_low} must be < {name_high} in every coordinate, got {name_low}={low!r}, {name_high}={high!r}"
        )
    return arrays[0], arrays[1]

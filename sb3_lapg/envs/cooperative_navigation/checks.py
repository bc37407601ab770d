"""Checks of the environment-specific arguments (reward coefficients, spawn box).

Integers, reals and choices are checked with :mod:`sb3_lapg.validation`; the messages here follow its format
(``name=value is invalid: ...``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_lapg.validation import short

#: Values of the ``reward`` argument.
REWARD_MODES = ("lapg", "simple_spread")


def check_reward_coefs(value: Any, n_agents: int) -> np.ndarray:
    """Validate per-agent reward coefficients: ``None`` (all ones) or ``n_agents`` finite numbers ``> 0``."""
    if value is None:
        return np.ones(n_agents)
    message = f"reward_coefs={short(value)} is invalid: it must be None or a sequence of {n_agents} finite numbers > 0"
    try:
        coefs = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if coefs.shape != (n_agents,) or not np.all(np.isfinite(coefs)) or not np.all(coefs > 0):
        raise ValueError(message)
    return coefs.copy()


def check_spawn(low: Any, high: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate the initial-position box: ``spawn_low`` / ``spawn_high`` scalars or (x, y) pairs, finite, low < high.

    :return: ``(low, high)`` as float64 arrays of shape ``(2,)``.
    """
    arrays = []
    for name, v in (("spawn_low", low), ("spawn_high", high)):
        message = f"{name}={short(v)} is invalid: it must be a finite number or a pair (x, y) of finite numbers"
        try:
            a = np.broadcast_to(np.asarray(v, dtype=np.float64), (2,)).copy()
        except (TypeError, ValueError):
            raise ValueError(message) from None
        if not np.all(np.isfinite(a)):
            raise ValueError(message)
        arrays.append(a)
    if not np.all(arrays[0] < arrays[1]):
        raise ValueError(
            f"spawn_low={short(low)}, spawn_high={short(high)} are invalid: spawn_low must be < spawn_high in every "
            "coordinate"
        )
    return arrays[0], arrays[1]


#: mpe2 ``simple_spread`` constructor options this package does not implement, with the value it reproduces exactly
#: (mpe2's default for each). Passing that value is accepted and changes nothing; any other value is refused by name.
#: v3 (mpe2 1.1) has the first five; v4 (mpe2 1.2) adds ``radius`` and ``knn_mode``. Why each is fixed:
MPE2_FIXED_OPTIONS: dict[str, tuple[Any, str]] = {
    "benchmark_data": (False, "mpe2's benchmark infos are not produced"),
    "curriculum": (False, "the task is the paper's, with no curriculum stages"),
    "terminate_on_success": (False, "episodes run to max_cycles, mpe2's default, and never terminate"),
    "num_agent_neighbors": (None, "agents observe every other agent: full observability, as in the paper"),
    "num_landmark_neighbors": (None, "agents observe every landmark: full observability, as in the paper"),
    "radius": (None, "agents observe every entity: full observability, as in the paper"),
    "knn_mode": ("compact", "no partial observability, so no masked slot layout"),
}


#: mpe2 options that change only mpe2's own pygame drawing, which this package does not reproduce (its renderer is
#: its own, the same for every value): accepted at any value of their type. mpe2 changed this one's default from
#: False (1.1.0) to True (1.1.1), so both must be accepted to stay exact against either.
MPE2_RENDER_ONLY_OPTIONS: dict[str, type] = {"dynamic_rescaling": bool}


def check_mpe2_options(options: dict[str, Any]) -> None:
    """Accept mpe2 ``simple_spread`` options at the value reproduced exactly; refuse any other value by name.

    A name that is neither ours nor mpe2's is a ``TypeError``, as Python gives for an unknown keyword.
    """
    for name, value in options.items():
        if name in MPE2_RENDER_ONLY_OPTIONS:
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name}={short(value)} is invalid: it must be a bool (mpe2's rendering option; this "
                                 "package's renderer does not depend on it)")
            continue
        if name not in MPE2_FIXED_OPTIONS:
            raise TypeError(f"cooperative_navigation_v0 got an unexpected keyword argument {name!r}")
        fixed, why = MPE2_FIXED_OPTIONS[name]
        same = value is fixed if fixed is None or isinstance(fixed, bool) else value == fixed
        if not same or (isinstance(fixed, bool) and not isinstance(value, (bool, np.bool_))):
            raise ValueError(
                f"{name}={short(value)} is not supported: cooperative_navigation_v0 reproduces mpe2's simple_spread "
                f"with {name}={fixed!r} only ({why})"
            )

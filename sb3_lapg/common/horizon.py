"""The episode horizon of a VecEnv's sub-envs: the scale of the local critics' time feature.

The lookup must work through every VecEnv and wrapper stack without harming the env. ``SubprocVecEnv``'s worker
process dies on an exception in ``get_attr`` (the caller then gets ``EOFError``), so an attribute is read only after
``has_attr`` says every sub-env has it; ``has_attr`` answers ``False`` in the worker instead of raising.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv


def _max_episode_steps(spec: Any) -> Any:
    return getattr(spec, "max_episode_steps", None)


def _itself(value: Any) -> Any:
    return value


#: where a sub-env says its episode cap, in the order asked: Gymnasium's registration, a PettingZoo-style
#: ``max_cycles``, a ``TimeLimit`` wrapper added by hand (its spec is then None)
HORIZON_SOURCES: tuple[tuple[str, Callable[[Any], Any]], ...] = (
    ("spec", _max_episode_steps),
    ("max_cycles", _itself),
    ("_max_episode_steps", _itself),
)


def _has_attr(env: VecEnv, name: str) -> bool:
    """Whether every sub-env has ``name``, asked so that no sub-env raises (see the module's docstring)."""
    has_attr = getattr(env, "has_attr", None)
    if has_attr is None:  # not an SB3 VecEnv: the in-process get_attr below raises here, not in a worker
        return True
    try:
        return bool(has_attr(name))
    except (AttributeError, NotImplementedError):  # a layer below lacks has_attr (e.g. a foreign vector env)
        return not _is_subprocess(env)


def _is_subprocess(env: Any) -> bool:
    """Whether a VecEnv stack ends in sub-processes (where a failed ``get_attr`` kills a worker)."""
    layer, seen = env, 0
    while layer is not None and seen < 32:
        if "Subproc" in type(layer).__name__:
            return True
        layer, seen = getattr(layer, "venv", None), seen + 1
    return False


#: the largest horizon believed (the algorithms' cap on n_steps): a larger value is taken as "no cap"
MAX_HORIZON = 10_000_000


def episode_horizon(env: VecEnv | None, default: int, maximum: int = MAX_HORIZON) -> int:
    """The episode length cap of the env's sub-envs when they say it (:data:`HORIZON_SOURCES`), else ``default``.

    :param env: the VecEnv (``None``: ``default``).
    :param default: the horizon when the env does not say one (the critics then scale time by it).
    :param maximum: the largest value believed (a larger one is taken as "no cap").
    """
    if env is None:
        return int(default)
    for name, read in HORIZON_SOURCES:
        if not _has_attr(env, name):
            continue
        try:
            value = read(env.get_attr(name, indices=[0])[0])
        except (AttributeError, TypeError, IndexError, NotImplementedError):
            continue
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 0 < value <= maximum:
            return int(value)
    return int(default)

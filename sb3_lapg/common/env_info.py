"""What an algorithm reads off its environment and arguments: the baseline option's kind, the episode cap of the
sub-envs (the critics' time scale, :func:`~sb3_lapg.common.horizon.episode_horizon`), and whether a VecEnv came from
a PettingZoo conversion."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_lapg.common.horizon import episode_horizon
from sb3_lapg.validation import short

BASELINES = ("none", "leave_one_out", "critic")


def baseline_kind(baseline: bool | str) -> str:
    """The baseline option as one of :data:`BASELINES` (``False`` is ``"none"``, ``True`` ``"leave_one_out"``)."""
    if isinstance(baseline, (bool, np.bool_)):
        return "leave_one_out" if baseline else "none"
    if baseline not in BASELINES:
        raise ValueError(f"baseline={short(baseline)} is invalid: allowed values are True, False, "
                         f"{', '.join(repr(b) for b in BASELINES)}")
    return baseline


def pettingzoo_conversion(env: Any) -> str | None:
    """The class name of a VecEnv layer made by SuperSuit or PettingZoo (agents flattened into sub-envs), if any."""
    layer, seen = env, 0
    while layer is not None and seen < 32:
        module = type(layer).__module__ or ""
        if module.startswith(("supersuit", "pettingzoo")):
            return type(layer).__name__
        layer, seen = getattr(layer, "venv", None), seen + 1
    return None


__all__ = ["BASELINES", "baseline_kind", "episode_horizon", "pettingzoo_conversion"]

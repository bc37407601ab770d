"""What a model will allocate, estimated from its configuration before anything is built, and refused above a limit
(:data:`~sb3_lapg.limits.MAX_MODEL_BYTES`, overridable with ``$SB3_LAPG_MAX_MODEL_BYTES``): a config of 256 learners
× ``net_arch=[10000, 10000]`` or a critic of 65536³ is one ``ValueError`` line naming what is too large, not an
allocation traceback minutes later.

The estimate counts what grows with the configuration: the policy θ with its gradient and Adam's two moments; the
controller's ``(M, P)`` lagged gradients and upload points, the learners' fresh gradients and windows; the rollout
buffer; each learner's critic with its Adam state. It is a lower bound of the peak (estimator temporaries come on
top), so the limit is set well below a machine's memory.
"""

from __future__ import annotations

import math
import os
from typing import Any

from gymnasium import spaces

from sb3_lapg.limits import MAX_MODEL_BYTES

LIMIT_ENV = "SB3_LAPG_MAX_MODEL_BYTES"


def model_bytes_limit(environ: dict[str, str] | None = None) -> int:
    """:data:`~sb3_lapg.limits.MAX_MODEL_BYTES`, or ``$SB3_LAPG_MAX_MODEL_BYTES`` when set (an integer > 0)."""
    environ = os.environ if environ is None else environ
    text = environ.get(LIMIT_ENV)
    if text is None:
        return MAX_MODEL_BYTES
    try:
        value = int(float(text))
    except (ValueError, OverflowError):
        value = 0
    if value <= 0:
        raise ValueError(f"${LIMIT_ENV}={text[:40]!r} is invalid: it must be a number of bytes > 0")
    return value


def _flat(space: spaces.Space) -> int:
    try:
        return int(spaces.flatdim(space))
    except Exception:  # noqa: BLE001 - a space gymnasium cannot flatten: count its shape
        return int(math.prod(space.shape or (1,)))


def _action_outputs(space: spaces.Space) -> int:
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(space.nvec.sum())
    if isinstance(space, spaces.Box):
        return 2 * int(math.prod(space.shape))  # mean, and the state-independent log_std
    return _flat(space)


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in zip(sizes, sizes[1:], strict=False))


def _hidden(net_arch: Any, default: list[int]) -> list[int]:
    if net_arch is None:
        return default
    if isinstance(net_arch, dict):
        net_arch = net_arch.get("pi", [])
    if isinstance(net_arch, list) and net_arch and isinstance(net_arch[0], dict):
        net_arch = net_arch[0].get("pi", [])
    return [int(w) for w in net_arch if isinstance(w, int)]


def estimate_bytes(observation_space: spaces.Space, action_space: spaces.Space, policy_kwargs: dict[str, Any],
                   n_learners: int, n_agents: int, n_envs: int, n_steps: int,
                   critic_arch: list[int] | None) -> dict[str, int]:
    """Bytes of each large part of a model (see the module)."""
    obs, act = _flat(observation_space), _action_outputs(action_space)
    actor = _mlp_params([obs, *_hidden((policy_kwargs or {}).get("net_arch"), [64, 64]), act])
    params = actor * max(1, n_agents)  # the multi-agent policy holds one actor per agent
    parts = {"the policy θ with its gradient and Adam state (4 x P floats)": 16 * params,
             # lagged gradients and upload points (float32), the fresh and reference gradients, a float64 window
             "the learners' gradients (M x P: lagged, upload points, fresh, windows)": 24 * n_learners * params,
             "the rollout buffer (n_steps x n_envs rows)": 4 * n_steps * n_envs * (obs + _flat(action_space) + 6)}
    if critic_arch is not None:
        critic = _mlp_params([obs + 3, *critic_arch, 1])
        parts["the learners' critics with their Adam state (M x 4 x critic parameters)"] = 16 * n_learners * critic
    return parts


def check_model_size(parts: dict[str, int], limit: int | None = None) -> None:
    """``ValueError`` naming the largest part when the sum of ``parts`` exceeds ``limit`` (default
    :func:`model_bytes_limit`)."""
    limit = model_bytes_limit() if limit is None else limit
    total = sum(parts.values())
    if total <= limit:
        return
    largest = max(parts, key=parts.get)
    raise ValueError(f"the model would allocate about {total / 2**30:.3g} GiB, more than the limit of "
                     f"{limit / 2**30:.3g} GiB; the largest part is {largest}: {parts[largest] / 2**30:.3g} GiB. "
                     "Reduce net_arch, critic_kwargs['net_arch'], n_envs or n_steps, or raise the limit with "
                     f"${LIMIT_ENV} (bytes)")

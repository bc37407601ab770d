"""Cooperative Navigation (MPE ``simple_spread`` physics) with the LAPG paper's per-agent rewards.

PettingZoo-style module::

    from sb3_lapg.envs import cooperative_navigation_v0

    par = cooperative_navigation_v0.parallel_env(N=3, reward="lapg")       # PettingZoo ParallelEnv, one world
    aec = cooperative_navigation_v0.env(N=3)                               # PettingZoo AEC env
    venv = cooperative_navigation_v0.vec_env(n_envs=64, N=3)               # SB3 VecEnv, one sub-env per world
    avenv = cooperative_navigation_v0.agent_vec_env(n_copies=64, N=3)      # SB3 VecEnv, one sub-env per agent

Common keyword arguments: ``N=3``, ``reward="lapg"`` (or ``"simple_spread"``, mpe2's), ``local_ratio=0.5``,
``max_cycles=25``, ``continuous_actions=False``, ``reward_coefs=None``, ``collision_penalty=1.0``,
``spawn_low=-1.0``, ``spawn_high=1.0``, ``render_mode=None`` (or ``"rgb_array"``).
"""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec

from sb3_lapg.envs.parallel_env import CooperativeNavigationParallelEnv
from sb3_lapg.envs.vec_env import CooperativeNavigationVecEnv

#: The ParallelEnv class (this environment is natively parallel).
raw_env = CooperativeNavigationParallelEnv


def parallel_env(**kwargs: Any) -> CooperativeNavigationParallelEnv:
    """A PettingZoo ParallelEnv over one world; see :class:`CooperativeNavigationParallelEnv`."""
    return CooperativeNavigationParallelEnv(**kwargs)


def env(**kwargs: Any) -> AECEnv:
    """The AEC version (``pettingzoo.utils.conversions.parallel_to_aec`` of :func:`parallel_env`)."""
    return parallel_to_aec(parallel_env(**kwargs))


def vec_env(n_envs: int = 1, **kwargs: Any) -> CooperativeNavigationVecEnv:
    """An SB3 VecEnv over ``n_envs`` worlds, each the single-agent task of ``sb3_lapg/CooperativeNavigation-v0``."""
    return CooperativeNavigationVecEnv(n_envs=n_envs, **kwargs)


def agent_vec_env(n_copies: int = 1, **kwargs: Any):  # -> CooperativeNavigationAgentVecEnv
    """An SB3 VecEnv whose sub-environments are the agents of ``n_copies`` worlds (index ``copy * N + agent``).

    Same API and trajectories as :class:`sb3_lapg.wrappers.agent_vec_env.AgentVecEnv` over ``n_copies``
    :func:`parallel_env` copies, but vectorised.
    """
    # imported here so that importing sb3_lapg.envs never imports the sb3_lapg.wrappers package
    from sb3_lapg.envs.fast_agent_vec_env import CooperativeNavigationAgentVecEnv

    return CooperativeNavigationAgentVecEnv(n_copies=n_copies, **kwargs)

"""Cooperative Navigation (MPE ``simple_spread`` physics) with the LAPG paper's per-agent rewards.

The PettingZoo entry points, laid out as mpe2's ``simple_spread/simple_spread.py``: the AEC class :class:`raw_env`,
:func:`env` (``raw_env`` wrapped), :func:`parallel_env`, plus two SB3 VecEnvs over many worlds. Import them from
:mod:`sb3_lapg.envs.cooperative_navigation_v0`.

The environment is natively parallel (all agents act at once), so, as PettingZoo does for its own parallel
environments (Atari), the AEC class is PettingZoo's ``parallel_to_aec_wrapper`` around the ParallelEnv, and
``parallel_env`` is the ParallelEnv itself rather than a round trip through the AEC API.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from sb3_lapg.envs.cooperative_navigation.agent_vec_env import CooperativeNavigationAgentVecEnv
from sb3_lapg.envs.cooperative_navigation.parallel_env import CooperativeNavigationParallelEnv
from sb3_lapg.envs.cooperative_navigation.vec_env import CooperativeNavigationVecEnv


class CooperativeNavigationAECEnv(parallel_to_aec_wrapper):
    """Cooperative Navigation as a PettingZoo AEC env: agents act in turn, the world steps after the last one.

    Rewards, terminations and truncations of a cycle appear once its last agent has acted, as in mpe2's
    ``simple_spread_v4.env()`` / ``simple_spread_v3.env()`` (tested turn by turn against it). ``unwrapped`` is the
    :class:`CooperativeNavigationParallelEnv` that holds the world.

    :param kwargs: the arguments of :class:`CooperativeNavigationParallelEnv` (``N``, ``reward``, ``local_ratio``,
        ``max_cycles``, ``continuous_actions``, ``reward_coefs``, ``collision_penalty``, ``spawn_low``,
        ``spawn_high``, ``render_mode``, and mpe2's options at their defaults).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(CooperativeNavigationParallelEnv(**kwargs))

    @property
    def max_cycles(self) -> int:
        """Episode length in steps (settable)."""
        return self.unwrapped.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.unwrapped.max_cycles = value


#: The AEC environment class (PettingZoo convention: ``env()`` is ``raw_env()`` wrapped).
raw_env = CooperativeNavigationAECEnv


def env(**kwargs: Any) -> AECEnv:
    """The AEC environment with PettingZoo's ``OrderEnforcingWrapper`` (actions are checked by the env itself)."""
    return OrderEnforcingWrapper(raw_env(**kwargs))


def parallel_env(**kwargs: Any) -> CooperativeNavigationParallelEnv:
    """A PettingZoo ParallelEnv over one world; see :class:`CooperativeNavigationParallelEnv`."""
    return CooperativeNavigationParallelEnv(**kwargs)


def vec_env(n_envs: int = 1, **kwargs: Any) -> CooperativeNavigationVecEnv:
    """An SB3 VecEnv over ``n_envs`` worlds, each the single-agent task of ``sb3_lapg/CooperativeNavigation-v0``."""
    return CooperativeNavigationVecEnv(n_envs=n_envs, **kwargs)


def agent_vec_env(n_copies: int = 1, **kwargs: Any) -> CooperativeNavigationAgentVecEnv:
    """An SB3 VecEnv whose sub-environments are the agents of ``n_copies`` worlds (index ``copy * N + agent``).

    Same API and trajectories as :class:`sb3_lapg.wrappers.agent_vec_env.AgentVecEnv` over ``n_copies``
    :func:`parallel_env` copies, but vectorised.
    """
    return CooperativeNavigationAgentVecEnv(n_copies=n_copies, **kwargs)

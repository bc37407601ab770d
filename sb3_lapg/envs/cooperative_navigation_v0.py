"""Cooperative Navigation (MPE ``simple_spread`` physics) with the LAPG paper's per-agent rewards.

PettingZoo-style module (as ``mpe2.simple_spread_v4``; the implementation is in
:mod:`sb3_lapg.envs.cooperative_navigation`)::

    from sb3_lapg.envs import cooperative_navigation_v0

    aec = cooperative_navigation_v0.env(N=3)                               # PettingZoo AEC env (raw_env wrapped)
    par = cooperative_navigation_v0.parallel_env(N=3, reward="lapg")       # PettingZoo ParallelEnv, one world
    venv = cooperative_navigation_v0.vec_env(n_envs=64, N=3)               # SB3 VecEnv, one sub-env per world
    avenv = cooperative_navigation_v0.agent_vec_env(n_copies=64, N=3)      # SB3 VecEnv, one sub-env per agent

Common keyword arguments: ``N=3``, ``reward="lapg"`` (or ``"simple_spread"``, mpe2's), ``local_ratio=0.5``,
``max_cycles=25``, ``continuous_actions=False``, ``reward_coefs=None``, ``collision_penalty=1.0``,
``spawn_low=-1.0``, ``spawn_high=1.0``, ``render_mode=None`` (or ``"human"``, ``"rgb_array"``; the VecEnvs take
None or ``"rgb_array"``). mpe2's own options (``terminate_on_success``, ``curriculum``, ``radius``, ``knn_mode``,
``num_agent_neighbors``, ...) are accepted at mpe2's defaults and refused by name at any other value.
"""

from sb3_lapg.envs.cooperative_navigation.cooperative_navigation import (
    agent_vec_env,
    env,
    parallel_env,
    raw_env,
    vec_env,
)

__all__ = ["env", "parallel_env", "raw_env", "vec_env", "agent_vec_env"]

"""Size limits, each in one place: generous for real use, and far below what exhausts memory. The constructors, the
config loader, the wrappers and the torchrun runner all check against these (documented in docs/configs.md)."""

from __future__ import annotations

#: most learners of one algorithm (sub-envs of a parallel-RL VecEnv, ``n_envs``) and of a distributed run
MAX_LEARNERS = 4096
#: most sub-envs of one VecEnv handed to an algorithm (a multi-agent VecEnv has one per agent and world copy)
MAX_SUB_ENVS = MAX_LEARNERS * 64
#: most steps per sub-env and iteration (``n_steps``), and the longest episode cap (a critic's ``horizon``)
MAX_N_STEPS = 1_000_000
#: most rows of one iteration's rollout buffer, ``n_steps * n_envs``
MAX_ROLLOUT_ROWS = 1 << 24
#: largest training budget (``n_timesteps``)
MAX_N_TIMESTEPS = 10**10
#: largest history length: LAPG's ``D`` and ``stats_window_size``
MAX_HISTORY = 1_000_000
#: largest config file read, in bytes
MAX_CONFIG_BYTES = 1 << 20
#: widest hidden layer and deepest network of ``net_arch``
MAX_LAYER_WIDTH = 65536
MAX_LAYERS = 64
#: most weights between consecutive hidden layers of one network of ``net_arch`` (about 400 MB as float32)
MAX_HIDDEN_WEIGHTS = 10**8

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
#: most YAML nodes (keys, values, list items) of one config file or ``-params`` value: a 1 MiB list of 260,000
#: items would take tens of seconds and hundreds of MB to parse; RL Zoo's largest hyper-parameter files have a few
#: thousand nodes, this package's zoo_configs about 700
MAX_YAML_NODES = 20_000
#: widest hidden layer and deepest network of ``net_arch``
MAX_LAYER_WIDTH = 65536
MAX_LAYERS = 64
#: most weights between consecutive hidden layers of one network of ``net_arch`` (about 400 MB as float32)
MAX_HIDDEN_WEIGHTS = 10**8
#: longest aggregated gradient an optimizer step takes: a longer one is scaled down to it, with a warning, so that
#: Adam's second moment (each entry squared, float32) stays finite under any finite reward or upload. Ordinary
#: gradients are many orders of magnitude shorter, so ordinary runs never reach it.
MAX_GRADIENT_NORM = 1e15
#: a distributed learner whose gradient ∇̂_m is longer than this many times the median of the other learners' is
#: refused (sb3_lapg.torchrun; docs/distributed.md, "faulty learners")
MAX_UPLOAD_NORM_RATIO = 1000.0
#: most memory a model may allocate, estimated from its configuration before anything is built
#: (sb3_lapg.common.sizes; ``$SB3_LAPG_MAX_MODEL_BYTES`` overrides it)
MAX_MODEL_BYTES = 16 << 30

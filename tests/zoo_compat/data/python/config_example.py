"""The port's hyperparams/python/ppo_config_example.py of RL Zoo: the zoo configured with a Python file instead of
YAML, with keys both lapg and distpg take (RL Zoo's example also sets normalize, which sb3-lapg refuses)."""

import torch

hyperparams = {
    "MountainCarContinuous-v0": dict(
        env_wrapper=[{"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 100}}],
        n_envs=1,
        n_timesteps=20000.0,
        policy="MlpPolicy",
        n_steps=100,
        gamma=0.9999,
        learning_rate=7.77e-05,
        policy_kwargs=dict(
            log_std_init=-3.29,
            ortho_init=False,
            activation_fn=torch.nn.ReLU,
        ),
    )
}

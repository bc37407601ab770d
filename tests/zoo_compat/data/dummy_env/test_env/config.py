"""The hyperparameters of TestEnv-v0 (``--conf-file test_env.config``), keys both lapg and distpg take."""

hyperparams = {
    "TestEnv-v0": {
        "policy": "MlpPolicy",
        "n_timesteps": 20000,
        "n_envs": 2,
        "n_steps": 40,
    }
}

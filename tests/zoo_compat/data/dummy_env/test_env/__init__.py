"""The port's tests/dummy_env of RL Zoo: a package that registers TestEnv-v0 when imported (--gym-packages)."""

from gymnasium.envs.registration import register

from test_env.test_env import TestEnv

__all__ = ["TestEnv"]

register(id="TestEnv-v0", entry_point="test_env.test_env:TestEnv", max_episode_steps=20)

"""A tiny env: observe a point on a line, push it left or right; reward -|x|."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class TestEnv(gym.Env):
    """One-dimensional: x starts in [-1, 1], an action moves it by ±0.1, the reward is -|x|."""

    __test__ = False  # not a pytest test class

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action: int):
        self.x = float(np.clip(self.x + (0.1 if action == 1 else -0.1), -10.0, 10.0))
        return np.array([self.x], dtype=np.float32), -abs(self.x), False, False, {}

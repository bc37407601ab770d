"""Gymnasium view of one Cooperative Navigation world as a single-agent task (``sb3_lapg/CooperativeNavigation-v0``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_lapg.envs.cooperative_navigation.checks import check_spawn
from sb3_lapg.envs.cooperative_navigation.core import CooperativeNavigationCore
from sb3_lapg.envs.cooperative_navigation.render import RENDER_FPS, WorldRenderer


def joint_spaces(core: CooperativeNavigationCore) -> tuple[spaces.Box, spaces.Space]:
    """Spaces of the joint (centralised) task.

    :return: observation ``Box(-inf, inf, (6N,), float32)`` (the global state) and action
        ``MultiDiscrete([5] * N)`` or, with continuous actions, ``Box(0, 1, (5N,), float32)`` (agent-major: agent m
        uses entries ``5m .. 5m + 4``).
    """
    obs = spaces.Box(low=-np.float32(np.inf), high=np.float32(np.inf), shape=(core.state_dim,), dtype=np.float32)
    if core.continuous_actions:
        act: spaces.Space = spaces.Box(low=0.0, high=1.0, shape=(5 * core.N,), dtype=np.float32)
    else:
        act = spaces.MultiDiscrete([5] * core.N)
    return obs, act


class CooperativeNavigationEnv(gym.Env):
    """One Cooperative Navigation world seen as a single-agent Gymnasium task.

    - observation: the global state, ``6N`` float32 = agent positions (2N), agent velocities (2N), landmark
      positions (2N), each as (x, y) pairs in agent / landmark order;
    - action: the joint action, ``MultiDiscrete([5] * N)`` (or ``Box(0, 1, (5N,))``);
    - reward: the team reward, the sum over agents of their (scaled) rewards; ``info["agent_rewards"]`` holds the
      ``(N,)`` per-agent rewards (float64);
    - never terminates; truncated after ``max_cycles`` steps.

    ``reset(options=...)`` accepts ``spawn_low`` / ``spawn_high`` (number or (x, y); they persist for later resets)
    and ``state`` (an exact initial state), see :meth:`CooperativeNavigationCore.reset_copy`.
    The constructor arguments are those of :class:`CooperativeNavigationCore` plus ``render_mode``
    (None, ``"human"``: a pygame window drawn at every reset and step, or ``"rgb_array"``).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": RENDER_FPS}

    def __init__(
        self,
        N: int = 3,
        reward: str = "lapg",
        local_ratio: float = 0.5,
        max_cycles: int = 25,
        continuous_actions: bool = False,
        reward_coefs: Sequence[float] | np.ndarray | None = None,
        collision_penalty: float = 1.0,
        spawn_low: float | Sequence[float] = -1.0,
        spawn_high: float | Sequence[float] = 1.0,
        render_mode: str | None = None,
        **mpe2_options: Any,
    ) -> None:
        self.core = CooperativeNavigationCore(
            1,
            N,
            reward,
            local_ratio,
            max_cycles,
            continuous_actions,
            reward_coefs,
            collision_penalty,
            spawn_low,
            spawn_high,
            **mpe2_options,
        )
        self.observation_space, self.action_space = joint_spaces(self.core)
        self._renderer = WorldRenderer(self.core, render_mode)
        self.render_mode = self._renderer.render_mode

    # read-only views of the configuration, the same names the VecEnvs' get_attr answers to
    N = property(lambda self: self.core.N, doc="Number of agents and landmarks.")
    n_agents = N
    reward_mode = property(lambda self: self.core.reward_mode, doc='"lapg" or "simple_spread".')
    local_ratio = property(lambda self: self.core.local_ratio, doc="Local weight in simple_spread mode.")
    continuous_actions = property(lambda self: self.core.continuous_actions, doc="Box actions if True.")
    reward_coefs = property(lambda self: self.core.reward_coefs.copy(), doc="Per-agent reward multipliers.")
    collision_penalty = property(lambda self: self.core.collision_penalty, doc="Penalty per collision (lapg).")

    @property
    def max_cycles(self) -> int:
        """Episode length in steps."""
        return self.core.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.core.max_cycles = value

    @property
    def spawn_low(self) -> np.ndarray:
        """Lower corner (x, y) of the initial-position box used at the next resets."""
        return self.core.spawn_low[0].copy()

    @spawn_low.setter
    def spawn_low(self, value: Any) -> None:
        self.core.spawn_low[0], _ = check_spawn(value, self.core.spawn_high[0])

    @property
    def spawn_high(self) -> np.ndarray:
        """Upper corner (x, y) of the initial-position box used at the next resets."""
        return self.core.spawn_high[0].copy()

    @spawn_high.setter
    def spawn_high(self, value: Any) -> None:
        _, self.core.spawn_high[0] = check_spawn(self.core.spawn_low[0], value)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode (Gymnasium seeding: ``seed`` reseeds ``self.np_random``, otherwise it continues)."""
        super().reset(seed=seed)
        self.core.rngs[0] = self.np_random  # the copy draws from the Gymnasium generator itself
        self.core.reset_copy(0, None, options)
        if self.render_mode == "human":
            self.render()
        return self.core.state()[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the joint action."""
        rewards = self.core.step(np.asarray(action)[None])[0]
        truncated = bool(self.core.truncated()[0])
        if self.render_mode == "human":
            self.render()
        return self.core.state()[0], float(rewards.sum()), False, truncated, {"agent_rewards": rewards}

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the world state (``agent_pos``, ``agent_vel``, ``landmark_pos``, ``steps``)."""
        return self.core.get_state(0)

    def set_state(self, state: dict[str, Any]) -> None:
        """Overwrite the world state (see :meth:`CooperativeNavigationCore.set_state`)."""
        self.core.set_state(0, state)

    def render(self) -> np.ndarray | None:
        """A ``(256, 256, 3)`` uint8 image in ``"rgb_array"`` mode; draws the window and returns None in ``"human"``
        mode; warns and returns None without a render mode."""
        return self._renderer.render()

    def close(self) -> None:
        """Close the ``"human"`` window, if one was opened."""
        self._renderer.close()

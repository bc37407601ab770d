"""PettingZoo ParallelEnv view of one Cooperative Navigation world."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_lapg.envs.cooperative_navigation.core import CooperativeNavigationCore
from sb3_lapg.envs.cooperative_navigation.render import RENDER_FPS, WorldRenderer


def agent_spaces(core: CooperativeNavigationCore) -> tuple[spaces.Box, spaces.Space]:
    """One agent's observation and action spaces (mpe2's: float32 Box; ``Discrete(5)`` or ``Box(0, 1, (5,))``)."""
    obs = spaces.Box(low=-np.float32(np.inf), high=np.float32(np.inf), shape=(core.obs_dim,), dtype=np.float32)
    act = spaces.Box(low=0.0, high=1.0, shape=(5,), dtype=np.float32) if core.continuous_actions else spaces.Discrete(5)
    return obs, act


class CooperativeNavigationParallelEnv(ParallelEnv):
    """Cooperative Navigation as a PettingZoo ParallelEnv (one world, agents ``agent_0 .. agent_{N-1}``).

    With ``reward="simple_spread"`` it reproduces mpe2's ``simple_spread_v4.parallel_env(N=N, local_ratio=...,
    max_cycles=..., continuous_actions=...)`` (mpe2 1.2; ``simple_spread_v3`` of mpe2 1.1 alike, as both agree at
    their defaults): same initial state for the same ``reset(seed=...)``, same
    observations and rewards for the same actions. Episodes are truncated (never terminated) after
    ``max_cycles`` steps, after which ``agents`` is empty until :meth:`reset`.

    See :class:`~sb3_lapg.envs.cooperative_navigation.core.CooperativeNavigationCore` for the arguments;
    mpe2's other options are accepted at their defaults only (``terminate_on_success=False``,
    ``radius=None``, ...) and refused by name otherwise; ``render_mode`` is None, ``"human"`` (a pygame window,
    drawn at every reset and step) or ``"rgb_array"``.
    """

    metadata = {
        "name": "cooperative_navigation_v0",
        "render_modes": ["human", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": RENDER_FPS,
    }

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
        self.possible_agents = [f"agent_{i}" for i in range(self.core.N)]
        self.agents: list[str] = []
        obs_space, act_space = agent_spaces(self.core)
        # one object per agent, returned unchanged on every call (PettingZoo's seeding relies on it)
        agents = self.possible_agents
        self.observation_spaces = {a: obs_space if i == 0 else _clone(obs_space) for i, a in enumerate(agents)}
        self.action_spaces = {a: act_space if i == 0 else _clone(act_space) for i, a in enumerate(agents)}
        self.state_space = spaces.Box(-np.float32(np.inf), np.float32(np.inf), (self.core.state_dim,), np.float32)
        self._renderer = WorldRenderer(self.core, render_mode)
        self.render_mode = self._renderer.render_mode

    # settable because pettingzoo.test.parallel_api_test assigns it
    @property
    def max_cycles(self) -> int:
        """Episode length in steps."""
        return self.core.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.core.max_cycles = value

    def observation_space(self, agent: str) -> spaces.Space:
        """Observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """Action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """Start an episode; ``options`` as in :meth:`CooperativeNavigationCore.reset_copy`."""
        self.core.reset_copy(0, seed, options)
        self.agents = self.possible_agents[:]
        if self.render_mode == "human":
            self.render()
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply one action per agent (all agents act every step)."""
        if not self.agents:
            raise RuntimeError("step() called on an environment whose episode has ended; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions must contain an action for every agent {self.agents}, missing {missing}")
        joint = np.stack([np.asarray(actions[a]) for a in self.agents])[None]
        rewards = self.core.step(joint)[0]
        truncated = bool(self.core.truncated()[0])
        obs = self._observations()
        agents = self.agents
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return (
            obs,
            {a: float(rewards[i]) for i, a in enumerate(agents)},
            {a: False for a in agents},
            {a: truncated for a in agents},
            {a: {} for a in agents},
        )

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.core.agent_observations()[0]
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """Global state: agent positions, agent velocities, landmark positions (6N float32)."""
        return self.core.state()[0]

    def render(self) -> np.ndarray | None:
        """A ``(256, 256, 3)`` uint8 image in ``"rgb_array"`` mode; draws the window and returns None in ``"human"``
        mode; warns and returns None without a render mode."""
        return self._renderer.render()

    def close(self) -> None:
        """Close the ``"human"`` window, if one was opened."""
        self._renderer.close()


def _clone(space: spaces.Space) -> spaces.Space:
    # Distinct (equal) objects per agent, as mpe2 has, so seeding one agent's space does not seed another's.
    if isinstance(space, spaces.Discrete):
        return spaces.Discrete(int(space.n))
    return spaces.Box(space.low, space.high, space.shape, space.dtype)

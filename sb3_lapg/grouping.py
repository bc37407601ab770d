"""Copy / agent grouping of a VecEnv whose sub-environments are the agents of several worlds.

Sub-environment ``i`` is agent ``i % n_agents`` of copy ``i // n_agents``. Shared by the wrappers
(:class:`~sb3_lapg.wrappers.AgentVecEnv`), the environments (the vectorised Cooperative Navigation agent VecEnv) and
the algorithms (which recognise the multi-agent setting with :func:`is_agent_grouped`); it imports numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def is_agent_grouped(env: Any) -> bool:
    """Whether ``env`` (or the VecEnv it wraps) has agent sub-envs laid out as ``copy × n_agents + agent``."""
    try:
        n_agents, n_copies = env.n_agents, env.n_copies
    except AttributeError:
        return False
    return isinstance(n_agents, (int, np.integer)) and n_agents * n_copies == env.num_envs


class AgentGroupingMixin:
    """Copy / agent bookkeeping shared by :class:`AgentVecEnv` and the vectorised fast path.

    Sub-environment ``i`` is agent ``agent_index[i]`` of copy ``copy_index[i]``, with ``i = copy * n_agents + agent``.

    :ivar n_copies: number of independent copies (worlds).
    :ivar n_agents: agents per copy.
    :ivar agents: the agent names, in sub-environment order within a copy.
    :ivar copy_index: ``(num_envs,)`` int array, the copy of each sub-environment.
    :ivar agent_index: ``(num_envs,)`` int array, the agent (position in :attr:`agents`) of each sub-environment.
    """

    num_envs: int
    _seeds: list[int | None]
    _options: list[dict[str, Any]]

    def _init_grouping(self, n_copies: int, agents: Sequence[str]) -> None:
        self.n_copies = int(n_copies)
        self.agents = list(agents)
        self.n_agents = len(self.agents)
        self.copy_index = np.repeat(np.arange(self.n_copies), self.n_agents)
        self.agent_index = np.tile(np.arange(self.n_agents), self.n_copies)

    def copy_of(self, i: int) -> int:
        """The copy that sub-environment ``i`` belongs to."""
        return int(self.copy_index[i])

    def agent_of(self, i: int) -> int:
        """The agent number (position in :attr:`agents`) of sub-environment ``i``."""
        return int(self.agent_index[i])

    def env_index(self, copy: int, agent: int | str) -> int:
        """Sub-environment index of ``agent`` (number or name) in ``copy``."""
        a = self.agents.index(agent) if isinstance(agent, str) else int(agent)
        if not (0 <= copy < self.n_copies and 0 <= a < self.n_agents):
            raise ValueError(
                f"(copy, agent) must be in [0, {self.n_copies}) x [0, {self.n_agents}), got {(copy, agent)!r}"
            )
        return copy * self.n_agents + a

    def indices_of_copy(self, copy: int) -> np.ndarray:
        """Sub-environment indices of all agents of ``copy``."""
        return np.flatnonzero(self.copy_index == copy)

    def indices_of_agent(self, agent: int | str) -> np.ndarray:
        """Sub-environment indices of ``agent`` (number or name) in every copy."""
        a = self.agents.index(agent) if isinstance(agent, str) else int(agent)
        return np.flatnonzero(self.agent_index == a)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed copy ``c`` with ``seed + c`` at the next :meth:`reset` (agents of a copy share their world's seed).

        :return: the seed of every sub-environment (its copy's seed).
        """
        if seed is None:
            # the global legacy generator, exactly as VecEnv.seed, so that SB3's set_random_seed makes it reproducible
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))  # noqa: NPY002
        self._seeds = [seed + int(c) for c in self.copy_index]
        return self._seeds

    def _copy_seeds(self) -> list[int | None]:
        return [self._seeds[c * self.n_agents] for c in range(self.n_copies)]

    def _copy_options(self) -> list[dict[str, Any]]:
        """Reset options per copy; the agents of one copy must agree (or leave theirs empty)."""
        per_copy = []
        for c in range(self.n_copies):
            chosen = [o for o in self._options[c * self.n_agents : (c + 1) * self.n_agents] if o]
            if any(o != chosen[0] for o in chosen[1:]):
                raise ValueError(
                    f"set_options gave different options to the agents of copy {c}: {chosen!r}; "
                    "all agents of a copy share one world, so give them the same options (or empty ones)"
                )
            per_copy.append(dict(chosen[0]) if chosen else {})
        return per_copy

    def get_world_images(self) -> list[np.ndarray | None]:
        """One image per copy (world), in copy order: ``get_images()`` repeats a world's image for each of its
        agents' sub-environments."""
        images = self.get_images()  # type: ignore[attr-defined]
        return [images[c * self.n_agents] for c in range(self.n_copies)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """SB3's ``VecEnv.render``, with each world drawn once in the tiled image (not once per agent)."""
        render_mode = self.render_mode  # type: ignore[attr-defined]
        if render_mode != "rgb_array" or (mode or render_mode) not in ("rgb_array", "human"):
            return super().render(mode)  # type: ignore[misc]  # SB3's warnings, "human" envs
        from stable_baselines3.common.vec_env.base_vec_env import tile_images

        big = tile_images(self.get_world_images())  # type: ignore[arg-type]
        if mode == "human":  # as SB3: show the rgb_array images with OpenCV
            import cv2

            cv2.imshow("vecenv", big[:, :, ::-1])
            cv2.waitKey(1)
            return None
        return big

    def _distinct_copies(self, indices: int | Sequence[int] | None) -> tuple[list[int], list[int]]:
        """Sub-environment indices and the distinct copies they touch (in first-seen order)."""
        if indices is None:
            idx = list(range(self.num_envs))
        elif isinstance(indices, (int, np.integer)):
            idx = [int(indices)]
        else:
            idx = [int(i) for i in indices]
        copies = list(dict.fromkeys(int(self.copy_index[i]) for i in idx))
        return idx, copies

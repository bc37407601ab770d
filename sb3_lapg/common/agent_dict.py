"""``predict`` on a PettingZoo ParallelEnv's observation dict: ``{agent: observation}`` in, ``{agent: action}`` out.

A ParallelEnv steps with ``{agent: action}`` and returns ``{agent: observation}``; a model trained on an
agent-grouped VecEnv (:class:`~sb3_lapg.wrappers.AgentVecEnv`) takes one row per agent. :class:`AgentDictPredict`
stacks the dict's values in its key order (a ParallelEnv's ``agents`` order, which AgentVecEnv's sub-envs follow),
predicts, and returns the actions under the same keys, so ``env.step(model.predict(obs)[0])`` works on the
ParallelEnv itself. Models whose observation space is a ``Dict`` keep SB3's meaning of a dict observation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces


class AgentDictPredict:
    """Mixin of the algorithms: SB3's ``predict``, also on ``{agent: observation}`` dicts (see the module)."""

    observation_space: spaces.Space

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]:
        """SB3's ``predict``; an ``{agent: observation}`` dict (a ParallelEnv's) gives ``{agent: action}``."""
        if not isinstance(observation, dict) or isinstance(self.observation_space, spaces.Dict):
            return super().predict(observation, state, episode_start, deterministic)  # type: ignore[misc]
        if not observation:
            raise ValueError("observation is an empty dict: no agent to act for")
        agents = list(observation)
        rows = [np.asarray(observation[a]) for a in agents]
        shape = self.observation_space.shape
        bad = [a for a, row in zip(agents, rows, strict=True) if row.shape != shape]
        if bad:
            raise ValueError(f"observation[{bad[0]!r}] has shape {rows[agents.index(bad[0])].shape}; every agent's "
                             f"observation must have the model's shape {shape}")
        actions, state = super().predict(np.stack(rows), state, episode_start, deterministic)  # type: ignore[misc]
        return {a: actions[i] for i, a in enumerate(agents)}, state


__all__ = ["AgentDictPredict"]

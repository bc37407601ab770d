"""The two distributed-RL settings of the paper (Section II-A): who the learners are, and what data each uses.

* parallel RL: learner m is sub-env m of the VecEnv; it solves its own copy of the MDP with its own loss ℓ_m and
  initial-state distribution ρ_m, under the common policy π(a|s; θ).
* multi-agent collaborative RL (eq. (3)): the learners are the agents of shared environments (an agent-grouped VecEnv
  such as :class:`~sb3_lapg.wrappers.AgentVecEnv`, sub-env index = copy × N + agent); the joint policy is
  π(a|s; θ) = Π_j π_j(a_j|s; θ_j) and learner m's gradient weighs the JOINT score Σ_j ∇log π_j(a_j|s; θ_j) by its
  own loss ℓ_m, so it has non-zero blocks for every agent's parameters.

A setting turns SB3's rollout buffer into a :class:`LearnerBatch`: groups of time-ordered samples and the weights
that make each learner's (or each episode's) gradient a weighted score sum, see
:func:`~sb3_lapg.common.estimators.batched_gradients`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.common.estimators import Estimator, episode_ids, score_weights, subtract_baseline

SETTINGS = ("auto", "parallel", "multi_agent")
_CRITIC_PREFIXES = ("value_net.", "mlp_extractor.value_net.", "vf_features_extractor.")


@dataclass
class LearnerBatch:
    """One iteration's data, arranged for :func:`~sb3_lapg.common.estimators.batched_gradients`.

    :param observations: ``(G, L, ...)`` time-ordered samples of G groups.
    :param actions: ``(G, L, ...)``.
    :param weights: ``(G, K, L)`` per-step weights w_τ, not yet divided by N_m.
    :param owner: ``(G, K)`` learner of each weighting (``-1``: padding).
    :param n_episodes: ``(M,)`` N_m, the number of episodes of each learner.
    :param per_episode: whether each weighting is one episode (needed for the variance estimate).
    :param mean_return: mean over learners of the mean undiscounted episode return each learner saw.
    """

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    weights: th.Tensor
    owner: np.ndarray
    n_episodes: np.ndarray
    per_episode: bool
    mean_return: float


def _actions_for_log_prob(actions: np.ndarray, action_space: spaces.Space, device: th.device) -> th.Tensor:
    """SB3 stores Discrete actions as a trailing float column; its distributions want integer indices."""
    tensor = th.as_tensor(actions, device=device)
    if isinstance(action_space, spaces.Discrete):
        return tensor.long().squeeze(-1)
    if isinstance(action_space, spaces.MultiDiscrete):
        return tensor.long()
    return tensor.float()


class ParallelSetting:
    """Parallel RL: learner m = sub-env m, the common policy's log-probability of its own actions."""

    name = "parallel"

    def __init__(self, layout: LearnerLayout) -> None:
        self.n_learners = layout.n_learners

    @staticmethod
    def actor_parameter_names(policy: BasePolicy) -> list[str]:
        """θ: the parameters the action distribution depends on (an SB3 policy's critic is left out)."""
        return [name for name, _ in policy.named_parameters() if not name.startswith(_CRITIC_PREFIXES)]

    @staticmethod
    def log_prob(policy: ActorCriticPolicy, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return policy.get_distribution(obs).log_prob(actions)

    def learner_batch(
        self,
        buffer: RolloutBuffer,
        last_dones: np.ndarray,
        gamma: float,
        estimator: Estimator,
        per_episode: bool,
        baseline: bool = False,
    ) -> LearnerBatch:
        ids, n_episodes = episode_ids(buffer.episode_starts, last_dones)
        step_weights = score_weights(-buffer.rewards, ids, gamma, estimator)  # loss ℓ = −reward
        if baseline:
            step_weights = subtract_baseline(step_weights, ids)
        returns = _mean_episode_returns(buffer.rewards, ids, n_episodes)
        device = buffer.device
        actions = _actions_for_log_prob(buffer.actions, buffer.action_space, "cpu").numpy()
        if per_episode:  # one group per episode, padded to the longest: one backward pass per episode's own steps
            slots = EpisodeSlots(ids, n_episodes)
            weights = slots.gather(step_weights)[:, None, :] * slots.mask[:, None, :]
            owner = slots.column[:, None]
            observations = _map_obs(buffer.observations, slots.gather)
            actions = slots.gather(actions)
        else:
            weights = step_weights.T[:, None, :]
            owner = np.arange(self.n_learners)[:, None]
            observations = _map_obs(buffer.observations, lambda a: np.swapaxes(a, 0, 1))
            actions = np.swapaxes(actions, 0, 1)
        return LearnerBatch(
            observations=_map_obs(observations, lambda a: th.as_tensor(a, device=device)),
            actions=th.as_tensor(actions, device=device),
            weights=th.as_tensor(weights, dtype=th.float32, device=device),
            owner=owner,
            n_episodes=n_episodes,
            per_episode=per_episode,
            mean_return=float(returns.mean()),
        )


class EpisodeSlots:
    """The kept episodes of every column of a rollout, as rows of time indices padded to the longest episode.

    :param ids: episode ids ``(n_steps, n_cols)`` from :func:`~sb3_lapg.common.estimators.episode_ids`.
    :param n_episodes: kept episodes per column ``(n_cols,)``.
    """

    def __init__(self, ids: np.ndarray, n_episodes: np.ndarray) -> None:
        n_steps, n_cols = ids.shape
        n_slots = int(ids.max()) + 1
        valid = ids >= 0
        slot = (np.arange(n_cols)[None, :] * n_slots + ids)[valid]
        lengths = np.bincount(slot, minlength=n_cols * n_slots)
        first = np.full(n_cols * n_slots, n_steps)
        np.minimum.at(first, slot, np.broadcast_to(np.arange(n_steps)[:, None], ids.shape)[valid])
        kept = (np.arange(n_slots)[None, :] < np.asarray(n_episodes)[:, None]).reshape(-1)
        #: column (learner or copy) of each kept episode, ``(n_kept,)``
        self.column = np.repeat(np.arange(n_cols), n_slots)[kept]
        offsets = np.arange(max(1, int(lengths[kept].max())))
        #: ``(n_kept, L)``: which entries are steps of the episode, not padding
        self.mask = offsets[None, :] < lengths[kept][:, None]
        self.time = np.where(self.mask, first[kept][:, None] + offsets[None, :], 0)

    def gather(self, array: np.ndarray) -> np.ndarray:
        """``(n_steps, n_cols, ...)`` → ``(n_kept, L, ...)`` (padding repeats the column's first step)."""
        return array[self.time, self.column[:, None]]


def _map_obs(obs: Any, fn: Any) -> Any:
    """Apply ``fn`` to an observation array, or to each entry of a Dict observation."""
    return {key: fn(value) for key, value in obs.items()} if isinstance(obs, dict) else fn(obs)


def _mean_episode_returns(rewards: np.ndarray, ids: np.ndarray, n_episodes: np.ndarray) -> np.ndarray:
    """``(n_envs,)`` mean undiscounted return over each column's kept episodes."""
    return np.where(ids >= 0, rewards, 0.0).sum(axis=0) / n_episodes


@dataclass(frozen=True)
class LearnerLayout:
    """Who the learners are, in plain numbers (saved with the model, so it loads without an env).

    :param setting: ``"parallel"`` or ``"multi_agent"``.
    :param n_envs: sub-envs of the VecEnv.
    :param n_agents: agents per shared environment (multi-agent; sub-env = copy × n_agents + agent).
    """

    setting: str
    n_envs: int
    n_agents: int = 1

    @property
    def n_copies(self) -> int:
        return self.n_envs // self.n_agents

    @property
    def n_learners(self) -> int:
        return self.n_agents if self.setting == "multi_agent" else self.n_envs


def resolve_layout(setting: str, env: VecEnv) -> LearnerLayout:
    """The layout of ``env`` for ``setting`` ("auto": multi-agent for an agent-grouped VecEnv, else parallel)."""
    from sb3_lapg.common.multi_agent import is_agent_grouped

    if setting not in SETTINGS:
        raise ValueError(f"setting={setting!r} is invalid: allowed values are {SETTINGS}")
    grouped = is_agent_grouped(env)
    if setting == "auto":
        setting = "multi_agent" if grouped else "parallel"
    if setting == "parallel":
        return LearnerLayout("parallel", env.num_envs)
    if not grouped:
        raise ValueError(
            "setting='multi_agent' needs an agent-grouped VecEnv whose sub-envs are the agents of shared "
            "environments (sb3_lapg.wrappers.AgentVecEnv or cooperative_navigation_v0.agent_vec_env); "
            f"got {type(env).__name__} without 'n_agents'/'n_copies'"
        )
    return LearnerLayout("multi_agent", env.num_envs, int(env.n_agents))


def make_setting(layout: LearnerLayout, policy: BasePolicy) -> Any:
    """The setting object for ``layout``."""
    from sb3_lapg.common.multi_agent import MultiAgentSetting

    if layout.setting == "parallel":
        return ParallelSetting(layout)
    return MultiAgentSetting(layout, policy)

"""The multi-agent collaborative setting (paper eq. (3)): learners are the agents of shared environments."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import BasePolicy

from sb3_lapg.common.batch import EpisodeSlots, LearnerBatch, actions_for_log_prob, importance_terms
from sb3_lapg.common.estimators import (
    Estimator,
    discounted_losses,
    episode_ids,
    score_weights,
    subtract_baseline,
    subtract_state_baseline,
)
from sb3_lapg.common.layout import LearnerLayout
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy


class MultiAgentSetting:
    """Learner m = agent m. Every joint sample is weighted by every agent's own losses, so learner m's gradient is
    ∇ Σ_τ w^m_τ Σ_j log π_j(a_{j,τ}|s_{j,τ}; θ_j); θ is all of the policy's parameters."""

    def __init__(self, layout: LearnerLayout, policy: BasePolicy) -> None:
        if not isinstance(policy, MultiAgentPolicy):
            raise ValueError(
                f"the multi-agent setting needs policy='MultiAgentPolicy' (the joint policy Π_j π_j); got "
                f"{type(policy).__name__}. For independent copies use setting='parallel'."
            )
        if policy.n_agents != layout.n_agents:
            raise ValueError(f"MultiAgentPolicy has n_agents={policy.n_agents}, the env has n_agents={layout.n_agents}")
        self.n_agents = layout.n_agents
        self.n_copies = layout.n_copies
        self.n_learners = self.n_agents

    @staticmethod
    def log_prob(policy: MultiAgentPolicy, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return policy.joint_log_prob(obs, actions)

    @staticmethod
    def entropy(policy: MultiAgentPolicy, obs: th.Tensor) -> th.Tensor:
        """``(L, N)`` every agent's H(π_j(· | s_j; θ_j)) of joint samples: learner m's bonus is agent m's entropy."""
        return policy.agent_entropies(obs)

    def _by_copy(self, array: np.ndarray) -> np.ndarray:
        """``(n_steps, copies × N, ...)`` → ``(n_steps, copies, N, ...)``."""
        return array.reshape(array.shape[0], self.n_copies, self.n_agents, *array.shape[2:])

    def learner_batch(
        self,
        buffer: RolloutBuffer,
        last_dones: np.ndarray,
        gamma: float,
        estimator: Estimator,
        per_episode: bool,
        baseline: str = "none",
        state_values: np.ndarray | None = None,
        importance: bool = False,
        dtype: th.dtype = th.float32,
        ent_coef: float = 0.0,
    ) -> LearnerBatch:
        """The batch of one iteration.

        :param baseline: ``"none"``, ``"leave_one_out"`` (pooled over the copies: learner m's episodes are those of
            every copy) or ``"critic"`` (then ``state_values`` ``(n_steps, copies × N)`` is agent m's V_m of its own
            observation, on agent m's columns).
        :param dtype: of the weights (float64 for an exact check of the estimator).
        :param importance: also build the :class:`~sb3_lapg.common.batch.ImportanceTerms` (same-sample innovation):
            learner m's ratios are those of the joint policy, under θ̂_m and θ^k.
        :param ent_coef: c of the entropy bonus; other than 0, the batch has its ``entropy_weights``: learner m's
            are γ^t on agent m's entropy column (its own agent's entropy), 0 on the others.
        """
        starts = self._by_copy(buffer.episode_starts)
        if not (starts == starts[:, :, :1]).all():
            raise ValueError("the agents of one copy must start and end their episodes together")
        last_dones = np.asarray(last_dones).reshape(self.n_copies, self.n_agents)[:, 0]
        ids, copy_episodes = episode_ids(starts[:, :, 0], last_dones)  # (n, B)
        rewards = self._by_copy(buffer.rewards)  # (n, B, N)
        # w^m_τ of every agent m on every copy's joint samples: (n, B, M)
        per_agent = [score_weights(-rewards[:, :, m], ids, gamma, estimator) for m in range(self.n_agents)]
        raw_weights = np.stack(per_agent, axis=-1)
        if baseline == "leave_one_out":  # learner m's episodes are those of every copy: pool them
            per_agent = [subtract_baseline(w, ids, pooled=True) for w in per_agent]
        elif baseline in ("critic", "critic_loo"):
            values = self._by_copy(state_values)  # (n, B, N): V_m(o_m) on agent m's own view
            per_agent = [subtract_state_baseline(w, ids, values[:, :, m], gamma) for m, w in enumerate(per_agent)]
            if baseline == "critic_loo":  # the residuals' leave-one-out mean at each step, pooled over the copies
                per_agent = [subtract_baseline(w, ids, pooled=True) for w in per_agent]
        step_weights = np.stack(per_agent, axis=-1)
        if importance:
            losses = np.stack([discounted_losses(-rewards[:, :, m], ids, gamma) for m in range(self.n_agents)], -1)
            amounts = raw_weights - step_weights
        n_episodes = np.full(self.n_agents, copy_episodes.sum())
        own_agent = np.eye(self.n_agents)[None, :, None, :]  # (1, M, 1, N): learner m weighs agent m's entropy
        discounts = discounted_losses(np.ones(ids.shape), ids, gamma) if ent_coef else None  # (n, B) γ^t
        entropy_weights = None
        kept = np.where((ids >= 0)[:, :, None], rewards, 0.0)
        mean_return = float((kept.sum(axis=(0, 1)) / n_episodes).mean())
        obs = self._by_copy(buffer.observations)  # (n, B, N, ...)
        actions = self._by_copy(actions_for_log_prob(buffer.actions, buffer.action_space, "cpu").numpy())
        if per_episode:  # one group per episode of a copy, weighted by every agent's losses
            slots = EpisodeSlots(ids, copy_episodes)
            weights = slots.gather(step_weights).transpose(0, 2, 1) * slots.mask[:, None, :]  # (episodes, M, L)
            obs, actions = slots.gather(obs), slots.gather(actions)
            if importance:
                terms = importance_terms(slots.gather(losses).transpose(0, 2, 1) * slots.mask[:, None, :],
                                         slots.gather(amounts).transpose(0, 2, 1) * slots.mask[:, None, :],
                                         np.where(slots.mask, 0, -1), buffer.device)
            if ent_coef:
                entropy_weights = (slots.gather(discounts) * slots.mask)[:, None, :, None] * own_agent
        else:
            # One group of every copy's samples: learner m's gradient is one weighted sum over all of them, so one
            # vjp with M cotangents gives (1, M, P), not a (copies, M, P) array to be summed afterwards.
            n_samples = step_weights.shape[0] * self.n_copies
            weights = step_weights.reshape(n_samples, self.n_agents).T[None]  # (1, M, n × B)
            obs = obs.reshape(1, n_samples, *obs.shape[2:])
            actions = actions.reshape(1, n_samples, *actions.shape[2:])
            if importance:  # the samples interleave the copies: episode (copy b, i) is id i·B + b
                copies = np.arange(self.n_copies)[None, :]
                episode = np.where(ids >= 0, ids * self.n_copies + copies, -1).reshape(1, n_samples)
                terms = importance_terms(losses.reshape(n_samples, self.n_agents).T[None],
                                         amounts.reshape(n_samples, self.n_agents).T[None], episode, buffer.device)
            if ent_coef:
                entropy_weights = discounts.reshape(1, 1, n_samples, 1) * own_agent
        owner = np.broadcast_to(np.arange(self.n_agents), weights.shape[:2]).copy()
        device = buffer.device
        return LearnerBatch(
            observations=th.as_tensor(obs, device=device),
            actions=th.as_tensor(actions, device=device),
            weights=th.as_tensor(weights, dtype=dtype, device=device),
            owner=owner,
            n_episodes=n_episodes,
            per_episode=per_episode,
            mean_return=mean_return,
            importance=terms if importance else None,
            entropy_weights=None if entropy_weights is None else th.as_tensor(entropy_weights, dtype=dtype,
                                                                              device=device),
            ent_coef=float(ent_coef),
        )

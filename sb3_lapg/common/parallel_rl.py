"""Parallel RL (the paper's Section II-A): learner m is sub-env m of the VecEnv. It solves its own copy of the MDP
with its own loss ℓ_m and initial-state distribution ρ_m, under the common policy π(a|s; θ)."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer

from sb3_lapg.common.batch import (
    EpisodeSlots,
    LearnerBatch,
    actions_for_log_prob,
    importance_terms,
    map_obs,
    mean_episode_returns,
)
from sb3_lapg.common.estimators import (
    Estimator,
    discounted_losses,
    episode_ids,
    score_weights,
    subtract_baseline,
    subtract_state_baseline,
)
from sb3_lapg.common.layout import LearnerLayout
from sb3_lapg.common.policies import ActorPolicy


class ParallelSetting:
    """Parallel RL: learner m = sub-env m, the common policy's log-probability of its own actions."""


    def __init__(self, layout: LearnerLayout) -> None:
        self.n_learners = layout.n_learners

    @staticmethod
    def log_prob(policy: ActorPolicy, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log π(a|s; θ) of preprocessed observations (see :meth:`ActorPolicy.distribution_from_preprocessed`)."""
        return policy.distribution_from_preprocessed(obs).log_prob(actions)

    @staticmethod
    def entropy(policy: ActorPolicy, obs: th.Tensor) -> th.Tensor:
        """``(L, 1)`` H(π(· | s; θ)) of preprocessed observations (the entropy bonus of ``ent_coef``)."""
        return policy.distribution_from_preprocessed(obs).entropy()[:, None]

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

        :param baseline: ``"none"``, ``"leave_one_out"``, ``"critic"`` (then ``state_values`` is V_m(s_t) per step
            and sub-env, ``(n_steps, n_envs)``) or ``"critic_loo"`` (the critic, then the leave-one-out baseline of
            the residuals).
        :param dtype: of the weights (float64 for an exact check of the estimator).
        :param importance: also build the :class:`~sb3_lapg.common.batch.ImportanceTerms` (same-sample innovation).
        :param ent_coef: c of the entropy bonus; other than 0, the batch has its ``entropy_weights``.
        """
        ids, n_episodes = episode_ids(buffer.episode_starts, last_dones)
        raw_weights = score_weights(-buffer.rewards, ids, gamma, estimator)  # loss ℓ = −reward
        step_weights = raw_weights
        if baseline == "leave_one_out":
            step_weights = subtract_baseline(step_weights, ids)
        elif baseline in ("critic", "critic_loo"):
            step_weights = subtract_state_baseline(step_weights, ids, state_values, gamma)
            if baseline == "critic_loo":  # the residuals' leave-one-out mean at each step: what V_m still misses
                step_weights = subtract_baseline(step_weights, ids)
        losses = discounted_losses(-buffer.rewards, ids, gamma) if importance else None
        # γ^t on the kept steps: the weight of ∇H(π(· | s_t)) in the entropy bonus (t from the episode's start)
        discounts = discounted_losses(np.ones(ids.shape), ids, gamma) if ent_coef else None
        entropy_weights = None
        returns = mean_episode_returns(buffer.rewards, ids, n_episodes)
        device = buffer.device
        actions = actions_for_log_prob(buffer.actions, buffer.action_space, "cpu").numpy()
        if per_episode:  # one group per episode, padded to the longest: one backward pass per episode's own steps
            slots = EpisodeSlots(ids, n_episodes)
            weights = slots.gather(step_weights)[:, None, :] * slots.mask[:, None, :]
            owner = slots.column[:, None]
            observations = map_obs(buffer.observations, slots.gather)
            actions = slots.gather(actions)
            if importance:
                terms = importance_terms(slots.gather(losses)[:, None, :] * slots.mask[:, None, :],
                                         slots.gather(raw_weights - step_weights)[:, None, :] * slots.mask[:, None, :],
                                         np.where(slots.mask, 0, -1), device)
            if ent_coef:
                entropy_weights = (slots.gather(discounts) * slots.mask)[:, None, :, None]
        else:
            weights = step_weights.T[:, None, :]
            owner = np.arange(self.n_learners)[:, None]
            observations = map_obs(buffer.observations, lambda a: np.swapaxes(a, 0, 1))
            actions = np.swapaxes(actions, 0, 1)
            if importance:
                terms = importance_terms(losses.T[:, None, :], (raw_weights - step_weights).T[:, None, :], ids.T,
                                         device)
            if ent_coef:
                entropy_weights = discounts.T[:, None, :, None]
        return LearnerBatch(
            observations=map_obs(observations, lambda a: th.as_tensor(a, device=device)),
            actions=th.as_tensor(actions, device=device),
            weights=th.as_tensor(weights, dtype=dtype, device=device),
            owner=owner,
            n_episodes=n_episodes,
            per_episode=per_episode,
            mean_return=float(returns.mean()),
            importance=terms if importance else None,
            entropy_weights=None if entropy_weights is None else th.as_tensor(entropy_weights, dtype=dtype,
                                                                              device=device),
            ent_coef=float(ent_coef),
        )

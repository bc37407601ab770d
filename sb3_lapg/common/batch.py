"""One iteration's rollout as the estimators want it: time-ordered groups of samples and per-step weights.

A setting (:mod:`~sb3_lapg.common.parallel_rl`, :mod:`~sb3_lapg.common.multi_agent_rl`) fills a
:class:`LearnerBatch` from SB3's rollout buffer; :func:`~sb3_lapg.common.estimators.batched_gradients` turns it into
every learner's (or every episode's) gradient in one vectorised pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces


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
    :param entropy_weights: ``(G, K, L, E)`` γ^t (t from the episode's start; 0 on padding and dropped steps), the
        weight of ∇H_e(π(· | s_τ)) in weighting k's entropy bonus, E the entropies the setting gives per sample (the
        policy's, or each agent's: column m for learner m); ``None`` when ``ent_coef`` is 0.
    :param ent_coef: c, the entropy bonus's coefficient: learner m's loss is L_m − c·H_m (docs/algorithms.md).
    """

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    weights: th.Tensor
    owner: np.ndarray
    n_episodes: np.ndarray
    per_episode: bool
    mean_return: float
    importance: ImportanceTerms | None = None
    entropy_weights: th.Tensor | None = None
    ent_coef: float = 0.0


@dataclass
class ImportanceTerms:
    """What the importance-weighted gradient at another θ̂ needs beyond the weights
    (:func:`~sb3_lapg.common.estimators.importance_weights`); built only for the same-sample innovation.

    :param losses: ``(G, K, L)`` float64 γ^t ℓ_t of weighting k at each step (t from the episode's start; 0 on
        padding and dropped steps).
    :param baseline: ``(G, K, L)`` float64 b_τ, the baseline the ordinary weight subtracted (0 without one).
    :param order: ``(G, L)`` a permutation of each group's steps that makes every episode contiguous, in time order.
    :param start: ``(G, L)`` in that order, the position of the first step of each position's episode.
    :param end: ``(G, L)`` in that order, the position of its last step.
    :param valid: ``(G, L)`` steps of kept episodes (not padding, not dropped), in the group's own order.
    """

    losses: th.Tensor
    baseline: th.Tensor
    order: th.Tensor
    start: th.Tensor
    end: th.Tensor
    valid: th.Tensor


def importance_terms(losses: np.ndarray, baseline: np.ndarray, episode: np.ndarray,
                     device: th.device | str) -> ImportanceTerms:
    """:class:`ImportanceTerms` from ``(G, K, L)`` losses and baselines and ``(G, L)`` episode ids per group
    (``-1``: padding or dropped). A group may interleave several episodes (a multi-agent group holds every copy)."""
    n_groups, length = episode.shape
    key = np.where(episode >= 0, episode, np.iinfo(np.int64).max)  # invalid steps last, as one segment
    order = np.argsort(key, axis=1, kind="stable")
    segment = np.take_along_axis(key, order, axis=1)
    position = np.broadcast_to(np.arange(length), (n_groups, length))
    first = np.ones((n_groups, length), dtype=bool)
    first[:, 1:] = segment[:, 1:] != segment[:, :-1]
    last = np.ones((n_groups, length), dtype=bool)
    last[:, :-1] = segment[:, :-1] != segment[:, 1:]
    start = np.maximum.accumulate(np.where(first, position, 0), axis=1)
    end = np.minimum.accumulate(np.where(last, position, length - 1)[:, ::-1], axis=1)[:, ::-1]

    def tensor(a: np.ndarray, dtype: th.dtype) -> th.Tensor:
        return th.as_tensor(np.array(a, order="C"), dtype=dtype, device=device)  # a copy: no negative strides

    return ImportanceTerms(tensor(losses, th.float64), tensor(baseline, th.float64), tensor(order, th.long),
                           tensor(start, th.long), tensor(end, th.long), tensor(episode >= 0, th.bool))


def actions_for_log_prob(actions: np.ndarray, action_space: spaces.Space, device: th.device) -> th.Tensor:
    """SB3 stores Discrete actions as a trailing float column; its distributions want integer indices."""
    tensor = th.as_tensor(actions, device=device)
    if isinstance(action_space, spaces.Discrete):
        return tensor.long().squeeze(-1)
    if isinstance(action_space, spaces.MultiDiscrete):
        return tensor.long()
    return tensor.float()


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


def map_obs(obs: Any, fn: Any) -> Any:
    """Apply ``fn`` to an observation array, or to each entry of a Dict observation."""
    return {key: fn(value) for key, value in obs.items()} if isinstance(obs, dict) else fn(obs)


def mean_episode_returns(rewards: np.ndarray, ids: np.ndarray, n_episodes: np.ndarray) -> np.ndarray:
    """``(n_envs,)`` mean undiscounted return over each column's kept episodes."""
    return np.where(ids >= 0, rewards, 0.0).sum(axis=0) / n_episodes

"""Mini-batch policy-gradient estimators of the paper (eqs. (7), (9)): G(PO)MDP and REINFORCE.

Both estimators are weighted sums of per-step score vectors,

    ∇̂L_m = (1/N_m) Σ_τ w_τ ∇log π(a_τ | s_τ; θ),

with the per-step weight
    G(PO)MDP:  w_τ = Σ_{t ≥ τ} γ^t ℓ_t   (loss-to-go, discounted from the episode's start),
    REINFORCE: w_τ = Σ_t γ^t ℓ_t         (the whole episode's discounted loss),
both sums running over τ's own episode only. That form lets one vectorised backward pass give every learner's
gradient (and every episode's, for the variance estimate) at once: see :func:`batched_gradients`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch as th
from torch.func import vjp, vmap

if TYPE_CHECKING:
    from sb3_lapg.common.batch import ImportanceTerms

Estimator = Literal["gpomdp", "reinforce"]
ESTIMATORS: tuple[str, ...] = ("gpomdp", "reinforce")


def episode_ids(episode_starts: np.ndarray, rollout_complete: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Number the episodes of a rollout, column by column.

    :param episode_starts: ``(n_steps, n_envs)``, 1 where a step is the first of an episode (row 0 must be all ones:
        every rollout starts from a reset).
    :param rollout_complete: ``(n_envs,)``, whether the last step of the rollout ended an episode.
    :return: ``ids`` of shape ``(n_steps, n_envs)`` with the episode index of each step, ``-1`` for the steps of a
        trailing unfinished episode (dropped: its horizon was cut by the rollout, not by the env), and ``n_episodes``
        ``(n_envs,)``. A column with no complete episode keeps its unfinished one, so every learner has data.
    """
    starts = np.asarray(episode_starts, dtype=bool)
    if not starts[0].all():
        raise ValueError("every rollout must start with an episode start (episode_starts[0] must be all ones)")
    ids = np.cumsum(starts, axis=0) - 1
    n_started = ids[-1] + 1
    complete = np.asarray(rollout_complete, dtype=bool)
    n_episodes = np.where(complete, n_started, n_started - 1)
    keep_partial = n_episodes == 0
    drop = (ids == (n_started - 1)[None, :]) & ~complete[None, :] & ~keep_partial[None, :]
    ids = np.where(drop, -1, ids)
    return ids, np.maximum(n_episodes, 1)


def score_weights(losses: np.ndarray, ids: np.ndarray, gamma: float, estimator: Estimator) -> np.ndarray:
    """Per-step weights ``w_τ`` of the score vectors (module docstring), zero on dropped steps.

    :param losses: ``(n_steps, n_envs)`` per-step losses ℓ_t (the negative rewards).
    :param ids: episode ids from :func:`episode_ids`.
    :param gamma: discount γ; the exponent of γ counts from each episode's first step.
    :param estimator: ``"gpomdp"`` or ``"reinforce"``.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator={estimator!r} is not supported; allowed: {ESTIMATORS}")
    t, first, next_first = _episode_bounds(ids)
    discounted = discounted_losses(losses, ids, gamma)
    # to_go[τ] = Σ_{t ≥ τ} discounted[t] over the whole column; an episode's sums are differences of it
    to_go = np.vstack([np.cumsum(discounted[::-1], axis=0)[::-1], np.zeros((1, ids.shape[1]))])
    cols = np.arange(ids.shape[1])[None, :]
    head = first if estimator == "reinforce" else np.broadcast_to(t, ids.shape)
    weights = to_go[head, cols] - to_go[next_first, cols]
    return np.where(ids >= 0, weights, 0.0)


def discounted_losses(losses: np.ndarray, ids: np.ndarray, gamma: float) -> np.ndarray:
    """``γ^t ℓ_t`` with t counted from each step's episode start, zero on dropped steps ``(n_steps, n_cols)``."""
    t, first, _ = _episode_bounds(ids)
    return np.where(ids >= 0, losses * gamma ** (t - first), 0.0)


def _episode_bounds(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step index ``t`` ``(n, 1)``, first step of each step's episode and first step of the next (or n)."""
    n_steps = ids.shape[0]
    starts = np.zeros(ids.shape, dtype=bool)
    starts[0] = True
    starts[1:] = ids[1:] != ids[:-1]
    t = np.arange(n_steps)[:, None]
    first = np.maximum.accumulate(np.where(starts, t, 0), axis=0)
    later = np.vstack([np.where(starts, t, n_steps)[1:], np.full((1, ids.shape[1]), n_steps)])
    next_first = np.minimum.accumulate(later[::-1], axis=0)[::-1]  # reverse running minimum of later starts
    return t, first, next_first


def subtract_baseline(weights: np.ndarray, ids: np.ndarray, pooled: bool = False) -> np.ndarray:
    """Subtract a leave-one-out baseline: at within-episode step j, the mean weight of the OTHER episodes at j.

    The baseline of an episode depends on the other episodes only, so E[∇log π(a_j|s_j) b_j] = 0 and the
    estimator stays unbiased; it is computed by each learner from its own rollout, so it changes no communication.
    An option beyond the paper (which has no baseline), for variance reduction.

    :param weights: ``(n_steps, n_cols)`` from :func:`score_weights`.
    :param ids: episode ids ``(n_steps, n_cols)``.
    :param pooled: pool the episodes of all columns (one learner's episodes spread over several env copies)
        instead of treating each column as its own learner.
    """
    t, first, _ = _episode_bounds(ids)
    position = np.broadcast_to(t - first, ids.shape)
    valid = ids >= 0
    cols = np.zeros_like(position) if pooled else np.broadcast_to(np.arange(ids.shape[1])[None, :], ids.shape)
    key = (cols * ids.shape[0] + position)[valid]
    sums = np.bincount(key, weights=weights[valid], minlength=ids.size)
    counts = np.bincount(key, minlength=ids.size)
    others = counts[key] - 1
    baseline = np.where(others > 0, (sums[key] - weights[valid]) / np.maximum(others, 1), 0.0)
    out = np.zeros_like(weights)
    out[valid] = weights[valid] - baseline
    return out


def steps_in_episode(episode_starts: np.ndarray) -> np.ndarray:
    """``(n_steps, n_cols)`` every step's position τ in its episode (0 at an episode start)."""
    starts = np.asarray(episode_starts, dtype=bool)
    t = np.arange(starts.shape[0])[:, None]
    return t - np.maximum.accumulate(np.where(starts, t, 0), axis=0)


def loss_to_go(losses: np.ndarray, ids: np.ndarray, gamma: float) -> np.ndarray:
    """``G_τ = Σ_{t ≥ τ} γ^{t−τ} ℓ_t`` within τ's episode (the regression target of a value function of the loss),
    zero on dropped steps. ``(n_steps, n_cols)``."""
    to_go = np.zeros(ids.shape, dtype=np.float64)
    running = np.zeros(ids.shape[1], dtype=np.float64)
    for t in range(ids.shape[0] - 1, -1, -1):
        same_episode = (ids[t + 1] == ids[t]) if t + 1 < ids.shape[0] else np.zeros(ids.shape[1], dtype=bool)
        running = np.where(ids[t] >= 0, losses[t] + gamma * np.where(same_episode, running, 0.0), 0.0)
        to_go[t] = running
    return to_go


def subtract_state_baseline(weights: np.ndarray, ids: np.ndarray, values: np.ndarray, gamma: float) -> np.ndarray:
    """Subtract a state-dependent baseline: ``w_τ − γ^τ V(s_τ)``, τ counted from the episode's first step.

    With the weight convention of :func:`score_weights` (``w_τ = Σ_{t≥τ} γ^t ℓ_t``), ``γ^τ V(s_τ)`` is the
    discounted value of the loss-to-go from s_τ. The estimator stays unbiased for any ``V`` that does not depend on
    the action taken at τ or later (E[∇log π(a_τ|s_τ) b(s_τ)] = 0): the caller must use values computed before the
    value function is fitted on this rollout.

    :param weights: ``(n_steps, n_cols)`` from :func:`score_weights`.
    :param ids: episode ids ``(n_steps, n_cols)``.
    :param values: ``(n_steps, n_cols)`` V(s_τ) of the learner each column belongs to.
    :param gamma: γ.
    """
    t, first, _ = _episode_bounds(ids)
    return np.where(ids >= 0, weights - gamma ** (t - first) * values, 0.0)


LogProbFn = Callable[[dict[str, th.Tensor], th.Tensor, th.Tensor], th.Tensor]


def batched_gradients(
    log_prob: LogProbFn,
    params: dict[str, th.Tensor],
    observations: th.Tensor,
    actions: th.Tensor,
    weights: th.Tensor,
) -> th.Tensor:
    """Gradients ``G[g, k] = ∇_θ Σ_τ weights[g, k, τ] log π(actions[g, τ] | observations[g, τ]; θ)``, batched.

    One forward pass per group ``g`` (a learner's rollout, or a copy of a shared env), and one batched backward
    pass per weighting ``k`` (``k`` = the learner itself, its episodes, or the agents whose losses weigh a shared
    rollout), all under ``torch.func.vmap``: no Python loop over learners.

    :param log_prob: ``log_prob(params, obs, actions) -> (L,)`` log-probabilities, a pure function of ``params``.
    :param params: the policy parameters θ, by name.
    :param observations: ``(G, L, *obs_shape)``.
    :param actions: ``(G, L, *action_shape)``.
    :param weights: ``(G, K, L)``.
    :return: ``(G, K, P)``, the flattened gradients in the order of ``params``.
    """

    def per_group(obs: th.Tensor, act: th.Tensor, w: th.Tensor) -> th.Tensor:
        logp, pullback = vjp(lambda p: log_prob(p, obs, act), params)
        grads = vmap(pullback)(w)[0]
        return th.cat([grads[name].reshape(w.shape[0], -1) for name in params], dim=1)

    return vmap(per_group)(observations, actions, weights)


def importance_weights(
    weights: th.Tensor,
    log_ratio: th.Tensor,
    terms: ImportanceTerms,
    estimator: Estimator,
    clip: float | None = None,
) -> th.Tensor:
    """Per-step weights of the importance-weighted estimate of ∇L(θ̂) from samples of θ^k (same-sample innovation).

    With ρ_{0:t} = Π_{τ'≤t} π(a_τ'|s_τ'; θ̂)/π(a_τ'|s_τ'; θ^k) over τ's own episode, truncated to min(ρ_{0:t}, c)
    when ``clip`` is c, the weight of ∇log π(a_τ|s_τ; θ̂) is

        G(PO)MDP (per-decision):   Σ_{t≥τ} ρ_{0:t} γ^t ℓ_t − ρ_{0:τ} b_τ,
        REINFORCE (whole episode): ρ_{0:T−1} (Σ_t γ^t ℓ_t − b_τ),

    with b_τ the baseline the ordinary weight subtracted (0 without one). Both are unbiased for ∇L(θ̂) when not
    truncated. The weights are computed as ``weights`` plus a correction proportional to ρ − 1, in float64 and from
    log ρ (no overflow of the products), so that ratios of exactly 1 (θ̂ = θ^k) give ``weights`` bit for bit.

    :param weights: ``(G, K, L)`` the ordinary weights w_τ (baseline subtracted), as in the batch.
    :param log_ratio: ``(G, K, L)`` log π(a_τ|s_τ; θ̂) − log π(a_τ|s_τ; θ^k), θ̂ that of weighting k's learner.
    :param terms: the batch's episode structure and the discounted losses and baselines of every weighting.
    :param estimator: ``"gpomdp"`` or ``"reinforce"``.
    :param clip: c ≥ 1, the truncation of ρ_{0:t}; ``None``: no truncation.
    """
    n_groups, n_weightings, length = weights.shape

    def along(index: th.Tensor) -> th.Tensor:
        return index[:, None, :].expand(n_groups, n_weightings, length)

    order, start, end = along(terms.order), along(terms.start), along(terms.end)
    valid = terms.valid[:, None, :]
    # episodes contiguous and in time order: a segmented cumulative sum is a cumsum minus its value at the start
    steps = th.where(valid, log_ratio.double(), 0.0).gather(2, order)
    total = steps.cumsum(2)
    log_rho = total - (total.gather(2, start) - steps.gather(2, start))
    if clip is not None and math.isfinite(clip):
        log_rho = log_rho.clamp(max=math.log(clip))
    excess = th.expm1(log_rho)  # ρ − 1, exactly 0 where ρ = 1
    if estimator == "gpomdp":
        terms_t = excess * terms.losses.gather(2, order)
        running = terms_t.cumsum(2)
        to_go = running.gather(2, end) - running + terms_t  # Σ_{t≥τ} within τ's episode
        correction = to_go - excess * terms.baseline.gather(2, order)
    elif estimator == "reinforce":
        correction = excess.gather(2, end) * weights.double().gather(2, order)
    else:
        raise ValueError(f"estimator={estimator!r} is not supported; allowed: {ESTIMATORS}")
    unsorted = th.zeros_like(correction).scatter_(2, order, correction)
    return th.where(valid, weights.double() + unsorted, weights.double()).to(weights.dtype)


def entropy_importance_weights(
    weights: th.Tensor,
    log_ratio: th.Tensor,
    terms: ImportanceTerms,
    clip: float | None = None,
) -> th.Tensor:
    """Per-step weights of the entropy bonus's pathwise term at θ̂ from samples of θ^k (same-sample innovation).

    The entropy H(π(· | s_t; θ)) does not depend on a_t, but whether the episode reaches step t and in which state is
    decided by the actions before it, so its expectation under θ̂ is estimated with the PREFIX ratio
    ρ_{0:t−1} = Π_{τ'<t} π(a_τ'|s_τ'; θ̂)/π(a_τ'|s_τ'; θ^k) (1 at an episode's first step; min(ρ_{0:t−1}, c) when
    ``clip`` is c): the weight of ∇H(π(· | s_t; θ̂)) is ρ_{0:t−1} γ^t. Computed as ``weights`` plus a correction
    proportional to ρ − 1, in float64 and from log ρ, so that ratios of exactly 1 give ``weights`` bit for bit.

    :param weights: ``(G, K, L, E)`` the ordinary weights γ^t of the entropies (0 on padding and dropped steps).
    :param log_ratio: ``(G, K, L)`` log π(a_τ|s_τ; θ̂) − log π(a_τ|s_τ; θ^k), θ̂ that of weighting k's learner.
    :param terms: the batch's episode structure.
    :param clip: c ≥ 1, the truncation of ρ_{0:t−1}; ``None``: no truncation.
    """
    n_groups, n_weightings, length = log_ratio.shape
    order = terms.order[:, None, :].expand(n_groups, n_weightings, length)
    start = terms.start[:, None, :].expand(n_groups, n_weightings, length)
    valid = terms.valid[:, None, :]
    steps = th.where(valid, log_ratio.double(), 0.0).gather(2, order)
    total = steps.cumsum(2)
    log_rho = total - total.gather(2, start) + steps.gather(2, start) - steps  # Σ over the steps before t only
    if clip is not None and math.isfinite(clip):
        log_rho = log_rho.clamp(max=math.log(clip))
    excess = th.zeros_like(log_rho).scatter_(2, order, th.expm1(log_rho))  # ρ_{0:t−1} − 1, in the group's order
    excess = th.where(valid, excess, 0.0)[..., None]
    return (weights.double() + excess * weights.double()).to(weights.dtype)

"""The gradient math of an iteration, as pure functions of the policy, its parameters and a :class:`LearnerBatch`.

- :func:`learner_gradients`: every learner's mini-batch gradient ∇̂_m(θ^k) (eq. (9)) and the variance σ²_m of its
  mean, from one batched backward pass (``torch.func``: no Python loop over learners);
- :func:`importance_weights`: the per-step weights of ∇̂_m^IS(θ̂_m), the gradient at a learner's anchor θ̂_m
  estimated from the batch sampled under θ^k;
- :func:`same_sample_gradients`: ∇̂_m^IS(θ̂_m) itself, one batched vjp over the learners' parameter sets;
- :func:`entropy_gradients`: with ``ent_coef`` c ≠ 0, the entropy bonus's term −c Σ_τ e_τ ∇H(π(· | s_τ)) of each
  weighting, at θ^k or (importance weighted by the prefix ratio) at θ̂_m, added to both of the above.

The algorithms call these from :meth:`~sb3_lapg.common.base_class.AggregatedPolicyGradient.learner_step`; each is
tested alone against plain autograd (``tests/test_gradients.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from torch.func import functional_call, vjp, vmap

from sb3_lapg.common import joint_gradients
from sb3_lapg.common.batch import LearnerBatch
from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.estimators import Estimator, batched_gradients, entropy_importance_weights
from sb3_lapg.common.estimators import importance_weights as weights_at_anchor
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.policies import ActorPolicy
from sb3_lapg.common.train_mode import gradient_mode

#: ``log_prob(policy, obs, actions) -> (L,)``, the setting's log-probability of a group's actions
SettingLogProb = Any
#: ``entropy(policy, obs) -> (L, E)``, the setting's entropies of a group's samples (the policy's, or each agent's)
SettingEntropy = Any


class _LogProb(th.nn.Module):
    """``forward(obs, actions) = log π(actions | obs)`` as the setting defines it, for ``functional_call``."""

    def __init__(self, policy: BasePolicy, log_prob: SettingLogProb) -> None:
        super().__init__()
        self.policy = policy
        self.log_prob = log_prob

    def forward(self, obs: th.Tensor, *actions: th.Tensor) -> th.Tensor:
        return self.log_prob(self.policy, obs, *actions)


def preprocess_groups(policy: ActorPolicy, observations: Any) -> Any:
    """``policy.preprocess`` on ``(G, L, ...)`` groups of observations (SB3 preprocesses ``(batch, ...)``)."""

    def one(obs: th.Tensor, space: spaces.Space) -> th.Tensor:
        groups, length = obs.shape[:2]
        flat = obs.reshape(groups * length, *space.shape)
        out = preprocess_obs(flat, space, normalize_images=policy.normalize_images)
        return out.reshape(groups, length, *out.shape[1:])

    if isinstance(observations, dict):
        return {key: one(value, policy.observation_space[key]) for key, value in observations.items()}
    return one(observations, policy.observation_space)


def log_prob_function(policy: BasePolicy, setting_log_prob: SettingLogProb, batch: LearnerBatch) -> tuple[Any, Any]:
    """``log_prob(θ, obs, actions)``, a pure function of θ by name, and the batch's observations as it wants them
    (preprocessed once, outside the vectorised passes). With a :data:`SettingEntropy` in place of the log-probability,
    ``log_prob(θ, obs)`` is the entropies."""
    module = _LogProb(policy, setting_log_prob)
    observations = batch.observations
    if isinstance(policy, ActorPolicy):  # one-hot etc. once, outside the vectorised gradient
        observations = preprocess_groups(policy, observations)

    def log_prob(theta: dict[str, th.Tensor], obs: th.Tensor, *actions: th.Tensor) -> th.Tensor:
        with gradient_mode(policy):  # each group's own batch statistics, no dropout (common/train_mode.py)
            return functional_call(module, {f"policy.{n}": p for n, p in theta.items()}, (obs, *actions))

    return log_prob, observations


def entropy_gradients(policy: BasePolicy, setting_entropy: SettingEntropy, batch: LearnerBatch,
                      anchors: th.Tensor | None = None, log_ratio: th.Tensor | None = None,
                      is_clip: float | None = None) -> th.Tensor:
    """``(G, K, P)`` the entropy bonus's term of every weighting, −c Σ_τ Σ_e e_{τ,e} ∇_θ H_e(π(· | s_τ; θ)), the states
    held fixed (the pathwise term, as A2C's and PPO's entropy loss): c = ``batch.ent_coef``, e = its
    ``entropy_weights`` (γ^t). At θ^k (``anchors=None``), or at each weighting's learner's θ̂_m, from the batch
    sampled under θ^k: then e_τ is multiplied by the prefix ratio ρ_{0:t−1} of ``log_ratio`` ``(G, K, L)``
    (:func:`~sb3_lapg.common.estimators.entropy_importance_weights`), so that the term stays unbiased for its
    expectation under θ̂_m."""
    entropy, observations = log_prob_function(policy, setting_entropy, batch)
    names = [name for name, _ in policy.named_parameters()]

    def flat(grads: dict[str, th.Tensor], lead: tuple[int, ...]) -> th.Tensor:
        return th.cat([grads[name].reshape(*lead, -1) for name in names], dim=-1)

    weights = batch.entropy_weights
    if anchors is None:
        params = {n: p.detach() for n, p in policy.named_parameters()}

        def per_group(obs: Any, w: th.Tensor) -> th.Tensor:  # w: (K, L, E)
            _, pullback = vjp(lambda p: entropy(p, obs), params)
            return flat(vmap(pullback)(w)[0], (w.shape[0],))

        grads = vmap(per_group)(observations, weights)
    else:
        weights = entropy_importance_weights(weights, log_ratio, batch.importance, is_clip)

        def per_weighting(p: dict[str, th.Tensor], obs: Any, w: th.Tensor) -> th.Tensor:  # w: (L, E)
            _, pullback = vjp(lambda q: entropy(q, obs), p)
            return flat(pullback(w)[0], ())

        def per_anchor_group(p: dict[str, th.Tensor], obs: Any, w: th.Tensor) -> th.Tensor:
            return vmap(per_weighting, in_dims=(0, None, 0))(p, obs, w)

        grads = vmap(per_anchor_group)(anchored_parameters(policy, batch, anchors), observations, weights)
    return -batch.ent_coef * grads


def learner_means(grads: th.Tensor, batch: LearnerBatch, n_learners: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``(G, K, P)`` gradients of the weightings → ``(M, P)`` learner means (each over its episodes); also the flat
    ``(G·K, P)`` rows and their owners (−1: padding)."""
    grads = grads.reshape(-1, grads.shape[-1])
    owner = th.as_tensor(batch.owner.reshape(-1), device=grads.device)
    n_episodes = th.as_tensor(batch.n_episodes, dtype=grads.dtype, device=grads.device)
    valid = owner >= 0
    means = th.zeros(n_learners, grads.shape[-1], dtype=grads.dtype, device=grads.device)
    means.index_add_(0, owner[valid], grads[valid])
    means /= n_episodes[:, None]
    return means, grads, owner


def learner_gradients(policy: BasePolicy, setting_log_prob: SettingLogProb, batch: LearnerBatch,
                      n_learners: int, setting_entropy: SettingEntropy | None = None) -> tuple[th.Tensor, np.ndarray]:
    """∇̂_m for every learner ``(M, P)`` at the policy's θ, and the variance σ²_m of each mini-batch mean ``(M,)``
    (from the spread of its per-episode gradients when the batch has them, else zeros). A batch with
    ``entropy_weights`` (``ent_coef`` ≠ 0) adds each weighting's :func:`entropy_gradients` (``setting_entropy``)."""
    params = {n: p.detach() for n, p in policy.named_parameters()}
    log_prob, observations = log_prob_function(policy, setting_log_prob, batch)
    if isinstance(policy, MultiAgentPolicy):  # every weighting from one backward pass
        grads = policy.score_gradients(observations, batch.actions, batch.weights)  # (G, K, P)
    else:
        grads = batched_gradients(log_prob, params, observations, batch.actions, batch.weights)
    if batch.entropy_weights is not None:
        grads = grads + entropy_gradients(policy, _needed(setting_entropy), batch).to(grads.dtype)
    fresh, grads, owner = learner_means(grads, batch, n_learners)
    sigma2 = np.zeros(n_learners)
    if batch.per_episode:
        n_episodes = th.as_tensor(batch.n_episodes, dtype=grads.dtype, device=grads.device)
        valid = owner >= 0
        deviations = ((grads[valid] - fresh[owner[valid]]) ** 2).sum(dim=1)
        spread = th.zeros(n_learners, dtype=grads.dtype, device=grads.device)
        spread.index_add_(0, owner[valid], deviations)
        denom = n_episodes * (n_episodes - 1)
        sigma2 = th.where(denom > 0, spread / denom.clamp(min=1), th.zeros_like(spread)).cpu().numpy()
    return fresh, sigma2


def anchored_parameters(policy: BasePolicy, batch: LearnerBatch, flat: th.Tensor) -> dict[str, th.Tensor]:
    """``(M, P)`` flat parameter sets → by name, ``(G, K, *shape)``: the set of each weighting's learner."""
    owner = th.as_tensor(batch.owner, device=flat.device).clamp(min=0)  # padding: any set (its weights are 0)
    per_weighting = flat[owner]  # (G, K, P)
    params, offset = {}, 0
    for name, p in policy.named_parameters():
        params[name] = per_weighting[..., offset : offset + p.numel()].reshape(*owner.shape, *p.shape)
        offset += p.numel()
    return params


def _needed(setting_entropy: SettingEntropy | None) -> SettingEntropy:
    if setting_entropy is None:
        raise ValueError("the batch has entropy_weights (ent_coef != 0): pass the setting's entropy function")
    return setting_entropy


def log_ratios(policy: BasePolicy, log_prob: Any, observations: Any, batch: LearnerBatch,
               anchors: th.Tensor) -> th.Tensor:
    """``(G, K, L)`` log π(a_τ|s_τ; θ̂_m) − log π(a_τ|s_τ; θ^k) of every weighting's learner m (θ^k: the policy's θ).

    Both log-probabilities come from one batched forward pass each, over per-weighting parameter sets of the same
    layout, so θ̂_m = θ^k gives log-ratios of exactly 0."""

    def log_probs(params: dict[str, th.Tensor]) -> th.Tensor:  # (G, K, L)
        def per_group(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor) -> th.Tensor:
            return vmap(lambda q: log_prob(q, obs, actions))(p)

        with th.no_grad():
            return vmap(per_group)(params, observations, batch.actions)

    theta = th.nn.utils.parameters_to_vector(policy.parameters()).detach().clone().to(anchors.dtype)
    current = theta[None].expand(anchors.shape[0], -1).contiguous()
    return log_probs(anchored_parameters(policy, batch, anchors)) - log_probs(
        anchored_parameters(policy, batch, current))


def importance_weights(policy: BasePolicy, log_prob: Any, observations: Any, batch: LearnerBatch,
                       anchors: th.Tensor, estimator: Estimator, is_clip: float | None,
                       log_ratio: th.Tensor | None = None) -> th.Tensor:
    """``(G, K, L)`` the per-step weights of ∇̂_m^IS(θ̂_m) (:func:`~sb3_lapg.common.estimators.importance_weights`)
    with learner m's ratios π(a|s; θ̂_m)/π(a|s; θ^k), truncated at ``is_clip``; θ^k is the policy's θ.

    Both log-probabilities come from one batched forward pass each, over per-weighting parameter sets of the same
    layout, so θ̂_m = θ^k gives ratios of exactly 1 (and the ordinary weights bit for bit).

    :param log_prob: and ``observations``: from :func:`log_prob_function`.
    :param anchors: ``(M, P)`` θ̂_m of every learner, in the policy's dtype and device.
    :param log_ratio: :func:`log_ratios`, when already computed.
    """
    if batch.importance is None:
        raise ValueError("the batch has no importance terms: build it with importance=True")
    if log_ratio is None:
        log_ratio = log_ratios(policy, log_prob, observations, batch, anchors)
    return weights_at_anchor(batch.weights, log_ratio, batch.importance, estimator, is_clip)


def same_sample_gradients(policy: BasePolicy, setting_log_prob: SettingLogProb, batch: LearnerBatch,
                          anchors: th.Tensor, estimator: Estimator, is_clip: float | None,
                          setting_entropy: SettingEntropy | None = None) -> th.Tensor:
    """``(M, P)`` ∇̂_m^IS(θ̂_m): learner m's gradient at its own θ̂_m from its current batch (sampled under θ^k),
    importance weighted (:func:`importance_weights`). One batched vjp over the per-learner parameter sets: no extra
    samples and no communication. The same-sample innovation tests ‖∇̂_m(θ^k) − ∇̂_m^IS(θ̂_m)‖², in which the
    sampling noise of the shared batch largely cancels.

    :param batch: the batch, built with ``importance=True``.
    :param anchors: ``(M, P)`` θ̂_m of every learner, in the policy's dtype and device.
    :param setting_entropy: the setting's entropies, needed when the batch has ``entropy_weights``: then the entropy
        bonus's term at θ̂_m (:func:`entropy_gradients`, prefix-ratio weighted) is added.
    """
    log_prob, observations = log_prob_function(policy, setting_log_prob, batch)  # preprocessed once for both passes
    log_ratio = None
    if batch.entropy_weights is not None:
        log_ratio = log_ratios(policy, log_prob, observations, batch, anchors)
        bonus = entropy_gradients(policy, _needed(setting_entropy), batch, anchors, log_ratio, is_clip)
    if joint_gradients.supports(policy, batch):  # the joint policy: one pass per distinct θ̂_m, no torch.func
        grads = joint_gradients.same_sample_gradients(policy, batch, anchors, estimator, is_clip)
        if batch.entropy_weights is not None:
            grads = grads + bonus.to(grads.dtype)
        return learner_means(grads, batch, anchors.shape[0])[0]
    weights = importance_weights(policy, log_prob, observations, batch, anchors, estimator, is_clip, log_ratio)
    names = [name for name, _ in policy.named_parameters()]

    def per_weighting(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor, w: th.Tensor) -> th.Tensor:
        _, pullback = vjp(lambda q: log_prob(q, obs, actions), p)
        grads = pullback(w)[0]
        return th.cat([grads[name].reshape(-1) for name in names])

    def per_group(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor, w: th.Tensor) -> th.Tensor:
        return vmap(per_weighting, in_dims=(0, None, None, 0))(p, obs, actions, w)

    grads = vmap(per_group)(anchored_parameters(policy, batch, anchors), observations, batch.actions, weights)
    if batch.entropy_weights is not None:
        grads = grads + bonus.to(grads.dtype)
    return learner_means(grads, batch, anchors.shape[0])[0]


def check_finite(fresh: th.Tensor, sigma2: np.ndarray, reference: th.Tensor | None, iteration: int,
                 is_clip: float | None) -> None:
    """Raise :class:`NonFiniteError`, naming the learner, for a non-finite gradient, σ²_m or anchor gradient."""
    # one reduction per tensor; the loop below only visits a learner that failed (to name the first one)
    bad = ~th.isfinite(fresh).all(dim=1).cpu().numpy() | ~np.isfinite(sigma2)
    if reference is not None:
        bad |= ~th.isfinite(reference).all(dim=1).cpu().numpy()
    for m in map(int, np.flatnonzero(bad)[:1]):
        if not bool(th.isfinite(fresh[m]).all()):
            raise NonFiniteError("gradient", iteration, m, detail=(
                "the rollout was finite, so the policy saturated (e.g. a Gaussian's log_std ran off): lower "
                "learning_rate, which only has meaning relative to the reward scale (docs: troubleshooting)"))
        if not np.isfinite(sigma2[m]):
            raise NonFiniteError("sigma2", iteration, m)
        if reference is not None and not bool(th.isfinite(reference[m]).all()):
            raise NonFiniteError("gradient", iteration, m, detail=(
                f"its importance-weighted gradient at θ̂_m (same-sample innovation); set is_clip (now "
                f"{is_clip}) to truncate the ratios"))

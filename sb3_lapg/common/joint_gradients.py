"""The same-sample gradient ∇̂_m^IS(θ̂_m) of the joint policy (:class:`~sb3_lapg.common.multi_agent_policy.
MultiAgentPolicy`), every learner at its own anchor, without ``torch.func``: one forward and one backward pass per
distinct parameter set, and one contraction per learner.

Learner m's gradient at θ̂_m is, block j of θ (agent j's actor),

    Σ_τ w^IS_{m,τ} ∇_{θ_j} log π_j(a_{j,τ} | s_{j,τ}; θ̂_{m,j}),

so with one member network per pair (parameter set, agent) — member (s, j) holds set s's θ_j — a single
:func:`~sb3_lapg.common.stacked.backprop_rows_at` over all the pairs gives every row's log-probability at every set
(hence the ratios, from the forward pass) and every row's backpropagated signal (from the one backward pass); each
learner's gradient is then a weighted contraction of its set's signals
(:func:`~sb3_lapg.common.stacked.weighted_layer_gradients`). The sets are θ^k (for the denominators) and the distinct
anchors: learners that uploaded at the same iteration share θ̂_m, and share its passes.

The arithmetic floor is the contraction: learner m's gradient has N blocks, each a sum over all B rows of an agent,
so M = N learners cost ~2·N²·B·p multiply-adds (p: one actor's parameters) per iteration, as the fresh gradients do.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_lapg.common.batch import ImportanceTerms, LearnerBatch
from sb3_lapg.common.estimators import Estimator
from sb3_lapg.common.estimators import importance_weights as weights_at_anchor
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy, _one_hot
from sb3_lapg.common.stacked import backprop_rows_at, weighted_layer_gradients

#: bound on the entries of one chunk's activations (members × rows × width), to bound memory
MAX_CHUNK_ENTRIES = 1 << 24


def supports(policy: object, batch: LearnerBatch) -> bool:
    """Whether :func:`same_sample_gradients` applies: a joint policy, every group weighted once by every learner in
    order (the layout :class:`~sb3_lapg.common.multi_agent_rl.MultiAgentSetting` builds)."""
    if not isinstance(policy, MultiAgentPolicy) or not policy.fast_gradients or isinstance(batch.observations, dict):
        return False
    owner = np.asarray(batch.owner)
    return owner.ndim == 2 and bool((owner == np.arange(owner.shape[1])[None, :]).all())


def _row_terms(policy: MultiAgentPolicy, out: th.Tensor, acts: th.Tensor, log_std: th.Tensor | None,
               ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
    """Per row of ``out (S, K, B, head)`` (acts ``(K, B, ...)``, the same for every set): log π of the row's action,
    ∂ log π / ∂ out, and for Box actions ∂ log π / ∂ log_std ``(S, K, B, A)`` (``log_std``: ``(S, K, A)``)."""
    space = policy.action_space
    if isinstance(space, spaces.Discrete):
        hot = _one_hot(acts, out.shape[-1])[None]
        log_pi = th.log_softmax(out, dim=-1)
        return (log_pi * hot).sum(-1), hot - log_pi.exp(), None
    if isinstance(space, spaces.MultiDiscrete):
        nvec = [int(n) for n in np.asarray(space.nvec).reshape(-1)]
        hot = th.cat([_one_hot(acts[..., i], n) for i, n in enumerate(nvec)], dim=-1)[None]
        log_pi = th.cat([th.log_softmax(part, dim=-1) for part in th.split(out, nvec, dim=-1)], dim=-1)
        return (log_pi * hot).sum(-1), hot - log_pi.exp(), None
    if isinstance(space, spaces.MultiBinary):
        target = acts.float()[None]
        log_p = target * out - th.nn.functional.softplus(out)  # log Bernoulli(a; logits = out)
        return log_p.sum(-1), target - th.sigmoid(out), None
    std = log_std[:, :, None, :]  # (S, K, 1, A)
    inv_var = th.exp(-2.0 * std)
    diff = acts.reshape(out.shape[1:])[None] - out
    log_p = -0.5 * diff**2 * inv_var - std - 0.5 * float(np.log(2 * np.pi))
    return log_p.sum(-1), diff * inv_var, diff**2 * inv_var - 1.0


def _subset(terms: ImportanceTerms, idx: th.Tensor) -> ImportanceTerms:
    return ImportanceTerms(terms.losses[:, idx], terms.baseline[:, idx], terms.order, terms.start, terms.end,
                           terms.valid)


def same_sample_gradients(policy: MultiAgentPolicy, batch: LearnerBatch, anchors: th.Tensor, estimator: Estimator,
                          is_clip: float | None) -> th.Tensor:
    """``(G, M, P)`` per group, learner m's Σ_τ w^IS_{m,τ} ∇ log π(a_τ|s_τ; θ̂_m) (before the mean over its episodes),
    in θ's ``named_parameters()`` order; the weights are those of
    :func:`~sb3_lapg.common.estimators.importance_weights`, with ratios of exactly 1 where θ̂_m = θ^k.

    :param batch: the joint batch, built with ``importance=True`` (``supports(policy, batch)``).
    :param anchors: ``(M, P)`` θ̂_m, in the policy's dtype and device.
    """
    n_groups, length = batch.observations.shape[:2]
    n_learners, n_params = anchors.shape
    k, n_agents = policy.n_networks, policy.n_agents
    named = list(policy.named_parameters())
    theta = th.cat([p.detach().reshape(-1) for _, p in named]).to(anchors.dtype)
    # the parameter sets: θ^k first, then every distinct anchor (θ̂_m = θ^k is set 0 itself)
    unique, inverse = th.unique(anchors, dim=0, return_inverse=True)
    is_current = (unique == theta[None]).all(dim=1)
    position = th.cumsum((~is_current).long(), 0)
    set_of = th.where(is_current, th.zeros_like(position), position)[inverse]  # (M,)
    sets = th.cat([theta[None], unique[~is_current]])
    # learner m's slot among its set's learners
    rank_of = th.cumsum(set_of[:, None] == th.arange(len(sets), device=set_of.device)[None], 0) - 1
    rank = rank_of.gather(1, set_of[:, None])[:, 0]

    # rows, member-first as in MultiAgentPolicy.score_gradients: (K, B, ...) with B = G · L' (L' = L·N when shared)
    features = policy._features(batch.observations, 3)  # (G, L, N, obs_dim)
    acts = batch.actions.reshape(n_groups, length, n_agents, *batch.actions.shape[3:])
    if policy.share_parameters:
        rows = length * n_agents
        x = features.reshape(1, n_groups * rows, policy.obs_dim)
        acts = acts.reshape(1, n_groups * rows, *batch.actions.shape[3:])
    else:
        rows = length
        x = features.permute(2, 0, 1, 3).reshape(k, n_groups * rows, policy.obs_dim)
        acts = acts.movedim(2, 0).reshape(k, n_groups * rows, *batch.actions.shape[3:])
    widths = [policy.obs_dim, *(layer.out_features for layer in policy.actor.layers)]
    per_set = k * n_groups * rows * 2 * sum(widths)
    chunk = max(1, MAX_CHUNK_ENTRIES // max(1, per_set))

    n_layers = len(policy.actor.layers)

    def members(block: th.Tensor) -> dict[str, th.Tensor]:  # set s's tensor of shape (K, ...) → members (s, j)
        layers, offset = {}, 0
        for name, p in named:
            layers[name] = block[:, offset : offset + p.numel()].reshape(len(block) * k, *p.shape[1:])
            offset += p.numel()
        return layers

    def joint_log_prob(log_p: th.Tensor, c: int) -> th.Tensor:  # rows' log π (c, K, B) → samples' (c, G, L)
        joint = log_p.reshape(c, k, n_groups, rows)
        return joint.reshape(c, n_groups, length, n_agents).sum(-1) if policy.share_parameters else joint.sum(1)

    grads = th.zeros(n_groups, n_learners, n_params, dtype=anchors.dtype, device=anchors.device)
    current, first = None, 0
    if not bool((set_of == 0).any()):  # no learner's θ̂_m is θ^k: its log-probabilities need a forward pass only
        layers = members(sets[:1])
        with th.no_grad():
            h = x
            for i in range(n_layers):
                h = th.baddbmm(layers[f"actor.layers.{i}.bias"].unsqueeze(1), h, layers[f"actor.layers.{i}.weight"])
                h = policy.actor.activation(h) if i < n_layers - 1 else h
            log_std = layers["log_std"].reshape(1, k, -1) if "log_std" in layers else None
            current = joint_log_prob(_row_terms(policy, h[None], acts, log_std)[0], 1)[0]
        first = 1
    for s0 in range(first, len(sets), chunk):
        block = sets[s0 : s0 + chunk]
        c = len(block)
        layers = members(block)
        log_std = layers["log_std"].reshape(c, k, -1) if "log_std" in layers else None
        std_grad: list[th.Tensor] = []
        log_p: list[th.Tensor] = []

        def output_grad(out: th.Tensor, c: int = c, log_std: th.Tensor | None = log_std,
                        log_p: list = log_p, std_grad: list = std_grad) -> th.Tensor:
            lp, g_out, g_std = _row_terms(policy, out.reshape(c, k, *out.shape[1:]), acts, log_std)
            log_p.append(lp)
            if g_std is not None:
                std_grad.append(g_std)
            return g_out.reshape(out.shape)

        _, inputs, deltas = backprop_rows_at(
            [layers[f"actor.layers.{i}.weight"] for i in range(n_layers)],
            [layers[f"actor.layers.{i}.bias"] for i in range(n_layers)], policy.actor.activation,
            x.unsqueeze(0).expand(c, *x.shape).reshape(c * k, *x.shape[1:]), output_grad)
        # the joint log-probability of every sample at every set of the chunk: (c, G, L)
        joint = joint_log_prob(log_p[0], c)
        if current is None:
            current = joint[0]
        learners = th.nonzero((set_of >= s0) & (set_of < s0 + c))[:, 0]
        if len(learners) == 0:
            continue
        local = set_of[learners] - s0
        log_ratio = joint[local].transpose(0, 1) - current[:, None]  # (G, n, L)
        weights = weights_at_anchor(batch.weights[:, learners], log_ratio, _subset(batch.importance, learners),
                                    estimator, is_clip)
        n_w = int(rank[learners].max()) + 1
        slots = th.zeros(c, n_w, n_groups, length, dtype=weights.dtype, device=weights.device)
        slots[local, rank[learners]] = weights.transpose(0, 1)
        row_w = slots.permute(0, 2, 3, 1)  # (c, G, L, W)
        if policy.share_parameters:
            row_w = row_w[:, :, :, None, :].expand(c, n_groups, length, n_agents, n_w).reshape(c, n_groups, rows,
                                                                                                n_w)
        else:
            row_w = row_w[:, None].expand(c, k, n_groups, length, n_w).reshape(c * k, n_groups, rows, n_w)
        parts = {}
        for i, (inp, d) in enumerate(zip(inputs, deltas, strict=True)):
            weight, bias = weighted_layer_gradients(inp.reshape(c * k, n_groups, rows, -1),
                                                    d.reshape(c * k, n_groups, rows, -1), row_w)
            parts[f"actor.layers.{i}.weight"] = weight.reshape(n_groups, n_w, c, -1)
            parts[f"actor.layers.{i}.bias"] = bias.reshape(n_groups, n_w, c, -1)
        if std_grad:
            parts["log_std"] = th.einsum("kglw,kgla->gwka", row_w,
                                         std_grad[0].reshape(c * k, n_groups, rows, -1)).reshape(n_groups, n_w, c, -1)
        picked = [parts[name][:, rank[learners], local] for name, _ in named]  # (G, n, size)
        grads[:, learners] = th.cat(picked, dim=-1).to(grads.dtype)
    return grads

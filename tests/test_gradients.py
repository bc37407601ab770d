"""Each function of sb3_lapg.common.gradients alone, against plain autograd: one backward per group and weighting in
Python loops, on raw observations through SB3's own preprocessing (tests/reference.py), for the parallel and the
multi-agent setting. The estimators' expectations are checked against enumeration elsewhere
(test_estimator_exactness.py, test_same_sample.py); these check that the batched plumbing computes the same sums."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_lapg import LAPG
from sb3_lapg.common import gradients
from sb3_lapg.common.estimators import importance_weights as weights_at_anchor
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers import make_learner_vec_env
from tests.reference import raw_log_prob


def model_and_batch(setting: str, per_episode: bool = False, importance: bool = False):
    if setting == "parallel":
        env = make_learner_vec_env("CartPole-v1", 3, reward_scales=[1.0, 0.5, 0.2],
                                   env_kwargs=dict(max_episode_steps=20), seed=0)
        model = LAPG("MlpPolicy", env, n_steps=45, seed=0, baseline=False, policy_kwargs=dict(net_arch=[8]))
    else:
        env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=6)
        model = LAPG("MultiAgentPolicy", env, n_steps=18, seed=0, baseline=False, policy_kwargs=dict(net_arch=[8]))
    model.collect_round()
    batch = model._setting.learner_batch(model.rollout_buffer, model._last_episode_starts, model.gamma,
                                         model.estimator, per_episode=per_episode, baseline="none",
                                         state_values=None, importance=importance)
    return model, batch


def reference_log_prob(model):
    """log π(a|s; θ) as a plain function of θ: SB3's own distribution on raw observations (parallel), or the joint
    policy's sum of per-agent log-probabilities, eq. (3) (multi-agent; its batched score path is what is tested)."""
    if isinstance(model.policy, MultiAgentPolicy):
        return lambda theta, o, a: _joint(model, theta, o, a)
    return raw_log_prob(model)


def _joint(model, theta: dict[str, th.Tensor], obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    class Joint(th.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = model.policy

        def forward(self, o, a):
            return self.policy.joint_log_prob(o, a)

    return th.func.functional_call(Joint(), {f"policy.{k}": v for k, v in theta.items()}, (obs, actions))


def loop_per_weighting(model, batch, theta: dict[str, th.Tensor], weights: th.Tensor) -> th.Tensor:
    """``(G, K, P)``: ∇ Σ_τ weights[g, k, τ] log π(a_gτ | s_gτ; θ), one autograd backward per (g, k)."""
    log_prob = reference_log_prob(model)
    names = list(theta)
    out = th.zeros(*weights.shape[:2], sum(p.numel() for p in theta.values()), dtype=th.float64)
    for g in range(weights.shape[0]):
        for k in range(weights.shape[1]):
            leaves = {n: p.detach().clone().requires_grad_(True) for n, p in theta.items()}
            objective = (weights[g, k] * log_prob(leaves, batch.observations[g], batch.actions[g])).sum()
            grads = th.autograd.grad(objective, [leaves[n] for n in names], allow_unused=True)
            out[g, k] = th.cat([(gr if gr is not None else th.zeros_like(leaves[n])).reshape(-1).double()
                                for n, gr in zip(names, grads, strict=True)])
    return out


def loop_means(grads: th.Tensor, batch, n_learners: int) -> th.Tensor:
    means = th.zeros(n_learners, grads.shape[-1], dtype=grads.dtype)
    for g in range(grads.shape[0]):
        for k in range(grads.shape[1]):
            if batch.owner[g, k] >= 0:
                means[batch.owner[g, k]] += grads[g, k] / float(batch.n_episodes[batch.owner[g, k]])
    return means


def theta_of(model) -> dict[str, th.Tensor]:
    return {n: p.detach().clone() for n, p in model.policy.named_parameters()}


@pytest.mark.parametrize("setting", ["parallel", "multi_agent"])
def test_learner_gradients_and_variance_match_a_loop(setting: str) -> None:
    model, batch = model_and_batch(setting, per_episode=True)
    fresh, sigma2 = gradients.learner_gradients(model.policy, model._setting.log_prob, batch, model.n_learners)
    per_weighting = loop_per_weighting(model, batch, theta_of(model), batch.weights)
    expected = loop_means(per_weighting, batch, model.n_learners)
    th.testing.assert_close(fresh.double(), expected, rtol=1e-5, atol=1e-6)
    # σ²_m: the spread of the episode gradients around their mean, over N_m (N_m − 1)
    for m in range(model.n_learners):
        rows = [per_weighting[g, k] for g, k in zip(*np.nonzero(batch.owner == m), strict=True)]
        n = len(rows)
        assert n == batch.n_episodes[m]
        spread = sum(float(((r - expected[m]) ** 2).sum()) for r in rows)
        assert sigma2[m] == pytest.approx(spread / (n * (n - 1)) if n > 1 else 0.0, rel=1e-4, abs=1e-9)
    assert (sigma2 > 0).any()


def test_learner_means_match_a_loop() -> None:
    model, batch = model_and_batch("parallel", per_episode=True)
    grads = th.randn(*batch.weights.shape[:2], 7, dtype=th.float64, generator=th.Generator().manual_seed(0))
    means, flat, owner = gradients.learner_means(grads, batch, model.n_learners)
    th.testing.assert_close(means, loop_means(grads, batch, model.n_learners))
    assert flat.shape == (grads.shape[0] * grads.shape[1], 7) and th.equal(owner, th.as_tensor(batch.owner).reshape(-1))


def perturbed_anchors(model, scale: float = 0.05) -> th.Tensor:
    theta = model.parameter_vector()
    noise = th.randn(model.n_learners, theta.numel(), generator=th.Generator().manual_seed(1))
    return theta[None] + scale * noise


def loop_log_ratio(model, batch, anchors: th.Tensor) -> th.Tensor:
    """``(G, K, L)`` log π(a|s; θ̂_m) − log π(a|s; θ^k) of each weighting's learner, one forward at a time."""
    log_prob = reference_log_prob(model)
    theta = theta_of(model)
    out = th.zeros(batch.weights.shape, dtype=th.float64)
    for g in range(batch.weights.shape[0]):
        current = log_prob(theta, batch.observations[g], batch.actions[g])
        for k in range(batch.weights.shape[1]):
            m = max(int(batch.owner[g, k]), 0)
            anchor = {}
            offset = 0
            for name, p in theta.items():
                anchor[name] = anchors[m, offset: offset + p.numel()].reshape(p.shape).to(p.dtype)
                offset += p.numel()
            out[g, k] = (log_prob(anchor, batch.observations[g], batch.actions[g]) - current).double()
    return out


@pytest.mark.parametrize("setting", ["parallel", "multi_agent"])
@pytest.mark.parametrize("clip", [None, 1.5])
def test_importance_weights_match_a_loop(setting: str, clip: float | None) -> None:
    model, batch = model_and_batch(setting, importance=True)
    anchors = perturbed_anchors(model)
    log_prob, observations = gradients.log_prob_function(model.policy, model._setting.log_prob, batch)
    weights = gradients.importance_weights(model.policy, log_prob, observations, batch, anchors, model.estimator,
                                           clip)
    expected = weights_at_anchor(batch.weights, loop_log_ratio(model, batch, anchors).to(batch.weights.dtype),
                                 batch.importance, model.estimator, clip)
    th.testing.assert_close(weights, expected, rtol=1e-4, atol=1e-6)
    # at θ̂_m = θ^k the ratios are exactly 1: the ordinary weights, bit for bit
    same = model.parameter_vector()[None].expand(model.n_learners, -1).contiguous()
    assert th.equal(gradients.importance_weights(model.policy, log_prob, observations, batch, same,
                                                 model.estimator, clip), batch.weights)


@pytest.mark.parametrize("setting", ["parallel", "multi_agent"])
def test_same_sample_gradients_match_a_loop_at_each_anchor(setting: str) -> None:
    model, batch = model_and_batch(setting, importance=True)
    anchors = perturbed_anchors(model)
    got = gradients.same_sample_gradients(model.policy, model._setting.log_prob, batch, anchors, model.estimator,
                                          None)
    weights = weights_at_anchor(batch.weights, loop_log_ratio(model, batch, anchors).to(batch.weights.dtype),
                                batch.importance, model.estimator, None)
    theta = theta_of(model)
    expected = th.zeros(model.n_learners, anchors.shape[1], dtype=th.float64)
    for m in range(model.n_learners):  # learner m's gradient at its own θ̂_m, from the rows it owns
        anchor, offset = {}, 0
        for name, p in theta.items():
            anchor[name] = anchors[m, offset: offset + p.numel()].reshape(p.shape).to(p.dtype)
            offset += p.numel()
        own = th.where(th.as_tensor(batch.owner == m)[..., None], weights, th.zeros_like(weights))
        expected[m] = loop_means(loop_per_weighting(model, batch, anchor, own), batch, model.n_learners)[m]
    th.testing.assert_close(got.double(), expected, rtol=1e-4, atol=1e-6)


def test_check_finite_names_the_learner() -> None:
    from sb3_lapg.common.errors import NonFiniteError

    fresh = th.zeros(3, 4)
    fresh[1, 2] = float("nan")
    with pytest.raises(NonFiniteError, match="learner 1"):
        gradients.check_finite(fresh, np.zeros(3), None, 7, None)
    with pytest.raises(NonFiniteError, match="sigma2"):
        gradients.check_finite(th.zeros(3, 4), np.array([0.0, np.inf, 0.0]), None, 7, None)

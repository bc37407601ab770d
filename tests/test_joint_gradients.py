"""The joint policy's same-sample gradient (sb3_lapg.common.joint_gradients: one pass per distinct θ̂_m, one
contraction per learner) against the general ``torch.func`` path (one vjp per learner's parameter set, the path
every other policy takes and tests/test_gradients.py checks against plain autograd), for every action space, shared
and per-agent actors, one group or one group per episode, shared anchors, θ̂_m = θ^k and memory chunks."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_lapg.common import gradients, joint_gradients
from sb3_lapg.common.batch import LearnerBatch, importance_terms
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting

N_AGENTS = 3
ACTION_SPACES = {
    "discrete": spaces.Discrete(4),
    "box": spaces.Box(-1.0, 1.0, (2,)),
    "multidiscrete": spaces.MultiDiscrete([3, 2]),
    "multibinary": spaces.MultiBinary(3),
}


def _policy(space: spaces.Space, share: bool) -> MultiAgentPolicy:
    th.manual_seed(0)
    policy = MultiAgentPolicy(spaces.Box(-2.0, 2.0, (5,)), space, lambda _: 1e-3, n_agents=N_AGENTS,
                              share_parameters=share, net_arch=[8, 6])
    with th.no_grad():  # away from the orthogonal init's near-uniform head, so the ratios matter
        for p in policy.parameters():
            p.add_(0.3 * th.randn_like(p))
    return policy


def _batch(policy: MultiAgentPolicy, n_groups: int, length: int) -> LearnerBatch:
    rng = np.random.default_rng(1)
    policy.action_space.seed(1)
    obs = th.as_tensor(rng.uniform(-2, 2, (n_groups, length, N_AGENTS, 5)), dtype=th.float32)
    sampled = np.stack([[[policy.action_space.sample() for _ in range(N_AGENTS)] for _ in range(length)]
                        for _ in range(n_groups)])
    actions = th.as_tensor(sampled)
    if isinstance(policy.action_space, spaces.Discrete):
        actions = actions.long()
    elif isinstance(policy.action_space, spaces.Box | spaces.MultiBinary):
        actions = actions.float()
    losses = rng.normal(size=(n_groups, N_AGENTS, length))
    baseline = rng.normal(size=(n_groups, N_AGENTS, length))
    weights = th.as_tensor(losses[..., ::-1].cumsum(-1)[..., ::-1] - baseline, dtype=th.float32)
    episode = np.repeat(np.arange(length // 4 + 1), 4)[None, :length].repeat(n_groups, 0)  # 4-step episodes...
    episode[:, -2:] = -1  # ...and dropped steps
    weights[:, :, -2:] = 0.0
    return LearnerBatch(obs, actions, weights, np.broadcast_to(np.arange(N_AGENTS), (n_groups, N_AGENTS)).copy(),
                        np.full(N_AGENTS, n_groups * int(episode.max() + 1)), n_groups > 1, 0.0,
                        importance_terms(losses, baseline, episode, "cpu"))


def _general_path(policy, batch, anchors, clip, monkeypatch) -> th.Tensor:
    with monkeypatch.context() as patch:
        patch.setattr(joint_gradients, "supports", lambda *_: False)
        return gradients.same_sample_gradients(policy, MultiAgentSetting.log_prob, batch, anchors, "gpomdp", clip)


@pytest.mark.parametrize("space", list(ACTION_SPACES))
@pytest.mark.parametrize("share", [False, True])
@pytest.mark.parametrize("n_groups", [1, 3])
def test_equals_the_general_path(space: str, share: bool, n_groups: int, monkeypatch) -> None:
    policy = _policy(ACTION_SPACES[space], share)
    batch = _batch(policy, n_groups, 14)
    assert joint_gradients.supports(policy, batch)
    theta = th.nn.utils.parameters_to_vector(policy.parameters()).detach()
    noise = 0.2 * th.randn(N_AGENTS, theta.numel(), generator=th.Generator().manual_seed(2))
    anchors = th.stack([theta + noise[0], theta + noise[1], theta + noise[0]])  # learners 0 and 2 share θ̂
    got = gradients.same_sample_gradients(policy, MultiAgentSetting.log_prob, batch, anchors, "gpomdp", 3.0)
    expected = _general_path(policy, batch, anchors, 3.0, monkeypatch)
    assert not th.allclose(expected[0], expected[2], rtol=1e-3)  # the same anchor, other weights
    # float32 sums of ~50 terms in another order: differences at a few ulps of the largest entry
    th.testing.assert_close(got, expected, rtol=1e-4, atol=1e-6 * float(expected.abs().max()))


def test_at_the_current_parameters_it_is_the_fresh_gradient_and_chunks_change_nothing(monkeypatch) -> None:
    policy = _policy(ACTION_SPACES["discrete"], False)
    batch = _batch(policy, 1, 20)
    theta = th.nn.utils.parameters_to_vector(policy.parameters()).detach()
    current = theta[None].expand(N_AGENTS, -1).contiguous()
    got = joint_gradients.same_sample_gradients(policy, batch, current, "gpomdp", None)
    fresh = policy.score_gradients(batch.observations, batch.actions, batch.weights)  # ρ = 1 exactly
    th.testing.assert_close(got, fresh, rtol=1e-4, atol=1e-6)
    anchors = theta[None] + 0.1 * th.randn(N_AGENTS, theta.numel(), generator=th.Generator().manual_seed(3))
    whole = joint_gradients.same_sample_gradients(policy, batch, anchors, "reinforce", 2.0)
    monkeypatch.setattr(joint_gradients, "MAX_CHUNK_ENTRIES", 1)  # one parameter set per pass
    assert th.equal(joint_gradients.same_sample_gradients(policy, batch, anchors, "reinforce", 2.0), whole)


def test_other_layouts_take_the_general_path() -> None:
    policy = _policy(ACTION_SPACES["discrete"], False)
    batch = _batch(policy, 2, 8)
    batch.owner = batch.owner[:, ::-1].copy()
    assert not joint_gradients.supports(policy, batch)


def test_a_learner_at_the_current_parameters_beside_others_equals_the_general_path(monkeypatch) -> None:
    """θ̂_0 = θ^k (its pass is also the ratios' denominator) while the others are elsewhere."""
    policy = _policy(ACTION_SPACES["box"], False)
    batch = _batch(policy, 2, 12)
    theta = th.nn.utils.parameters_to_vector(policy.parameters()).detach()
    noise = 0.2 * th.randn(N_AGENTS, theta.numel(), generator=th.Generator().manual_seed(4))
    anchors = th.stack([theta, theta + noise[1], theta + noise[2]])
    got = gradients.same_sample_gradients(policy, MultiAgentSetting.log_prob, batch, anchors, "gpomdp", None)
    expected = _general_path(policy, batch, anchors, None, monkeypatch)
    th.testing.assert_close(got, expected, rtol=1e-4, atol=1e-6 * float(expected.abs().max()))

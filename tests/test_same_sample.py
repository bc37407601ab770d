"""The same-sample innovation (LAPG ``innovation="same_sample"``): the importance-weighted gradient of the current
batch (sampled under θ^k) at each learner's θ̂_m, against enumeration on the tabular MDP (unbiased without
truncation, both estimators, with and without baselines; the bias of truncation measured and reported), ratios of
exactly 1 at θ̂ = θ^k, the multi-agent joint ratios, save/load/resume, and the option's errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.func import functional_call

from sb3_lapg import LAPG
from sb3_lapg.common.estimators import episode_ids
from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers import AgentVecEnv, LearnerRewardScale
from tests.model_files import continue_both, rewrite_torch_variables
from tests.tabular import (
    HORIZON,
    TabularMDP,
    exact_importance_moments,
    exact_mean_weights,
    exact_return_and_estimator_moments,
    exact_state_values,
)
from tests.test_critics import set_critic
from tests.test_multi_agent import MatrixGame

SCALES = [1.0, 0.5]
N_EPISODES = 4000
GAMMA = 0.9
WEIGHT = th.tensor([[0.4, -0.3], [-0.2, 0.5]])  # θ^k, under which the batch is sampled
BIAS = th.tensor([0.1, -0.1])
# θ̂_m of the two learners: far enough from θ^k that the ratios matter (cumulative ρ up to ~4)
TARGETS = [(WEIGHT + th.tensor([[0.5, -0.3], [-0.4, 0.2]]), BIAS + th.tensor([-0.3, 0.4])),
           (WEIGHT + th.tensor([[-0.4, 0.3], [0.3, -0.5]]), BIAS + th.tensor([0.2, -0.2]))]
CLIPS = [1.2, 1.5, 2.0, 3.0]


def flat(weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    return th.cat([weight.reshape(-1), bias]).float()


ANCHORS = th.stack([flat(*t) for t in TARGETS])


@pytest.fixture(scope="module")
def sampled() -> LAPG:
    """One rollout of N episodes per learner under θ^k (learner m's loss scaled by c_m), reused by every test."""
    env = LearnerRewardScale(DummyVecEnv([TabularMDP for _ in SCALES]), SCALES)
    model = LAPG("MlpPolicy", env, n_steps=HORIZON * N_EPISODES, n_episodes=N_EPISODES, gamma=GAMMA,
                 innovation="same_sample",
                 baseline="critic", seed=3, critic_kwargs=dict(net_arch=[], time_feature=False, leave_one_out=False,
                                                               time_left=False, loss_feature=False),
                 policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0)))
    with th.no_grad():
        model.policy.action_net.weight.copy_(WEIGHT)
        model.policy.action_net.bias.copy_(BIAS)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.collect_round()
    return model


def learner_step(model: LAPG, estimator: str, baseline: str, clip: float | None = None, anchors=ANCHORS):
    model.estimator, model.baseline, model.is_clip = estimator, baseline, clip
    if baseline == "critic":  # the critic of the loss at θ^k (any V keeps the estimate unbiased); refit each step
        set_critic(model, [c * exact_state_values(WEIGHT, BIAS, GAMMA) for c in SCALES])
    return model.learner_step(anchors=anchors)


def exact_moments(m: int, estimator: str, baseline: str, clip: float | None = None):
    c = SCALES[m]
    kwargs = {}
    if baseline == "critic":
        kwargs["state_values"] = c * exact_state_values(WEIGHT, BIAS, GAMMA)
    elif baseline == "leave_one_out":  # with N episodes, the other episodes' mean weight at step j is ≈ E[w_j]
        kwargs["step_baseline"] = exact_mean_weights(WEIGHT, BIAS, GAMMA, estimator, c)
    return exact_importance_moments((WEIGHT, BIAS), TARGETS[m], GAMMA, estimator, clip=clip, scale=c, **kwargs)


def exact_loss_gradient(m: int, estimator: str) -> th.Tensor:
    """∇L_m(θ̂_m) = −c_m ∇J(θ̂_m), by enumeration."""
    _, grad_J, _, _ = exact_return_and_estimator_moments(*TARGETS[m], GAMMA, estimator)
    return -SCALES[m] * grad_J


@pytest.mark.parametrize("baseline", ["none", "leave_one_out", "critic"])
@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_importance_weighted_gradient_is_unbiased_for_the_gradient_at_the_anchor(
        sampled: LAPG, estimator: str, baseline: str) -> None:
    """E[∇̂^IS(θ̂_m)] under sampling from θ^k is ∇L_m(θ̂_m): exact by enumeration, and the package's estimate from N
    episodes is within 5 standard errors (the exact per-episode variance / N) of it, for both learners at once."""
    step = learner_step(sampled, estimator, baseline)
    for m in range(len(SCALES)):
        expected = exact_loss_gradient(m, estimator)
        mean, variance = exact_moments(m, estimator, baseline)
        assert th.allclose(mean, expected, atol=1e-10), "the enumerated importance-weighted estimator is unbiased"
        std = th.sqrt(variance / N_EPISODES)
        error = step.reference[m].double() - expected
        assert th.all(error.abs() <= 5 * std + 1e-9), (m, error, std)
        # the test can fail: the ordinary gradient of the same batch (at θ^k) is far from ∇L_m(θ̂_m)
        assert ((step.fresh[m].double() - expected).abs() > 5 * std).any(), (m, step.fresh[m], expected)


@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_truncated_ratios_bias_is_measured_and_reported(sampled: LAPG, estimator: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Truncation min(ρ, c) biases the estimate; the package's truncated estimate matches the enumerated truncated
    mean within 5 standard errors, and the bias (measured and exact) shrinks as c grows. Printed as a table."""
    lines = [f"{estimator}: bias of min(ρ, c) vs ∇L_m(θ̂_m), N = {N_EPISODES} episodes per learner"]
    exact_norms = {m: [] for m in range(len(SCALES))}
    for clip in CLIPS:
        step = learner_step(sampled, estimator, "none", clip)
        for m in range(len(SCALES)):
            expected = exact_loss_gradient(m, estimator)
            mean, variance = exact_moments(m, estimator, "none", clip)
            std = th.sqrt(variance / N_EPISODES)
            measured = step.reference[m].double()
            assert th.all((measured - mean).abs() <= 5 * std + 1e-9), (clip, m, measured - mean, std)
            exact_bias, measured_bias = mean - expected, measured - expected
            exact_norms[m].append(float(exact_bias.norm()))
            lines.append(f"  c={clip:<4} learner {m}: ‖exact bias‖ = {float(exact_bias.norm()):.4f} "
                         f"({float(exact_bias.norm() / expected.norm()):.1%} of ‖∇L‖ = {float(expected.norm()):.3f}), "
                         f"‖measured bias‖ = {float(measured_bias.norm()):.4f}, "
                         f"max |exact bias|/SE = {float((exact_bias.abs() / std).max()):.1f}")
            if clip == CLIPS[0] and m == 0:  # a tight truncation: the bias is real and the sample resolves it
                assert (exact_bias.abs() > 5 * std).any() and (measured_bias.abs() > 3 * std).any()
            assert exact_bias.norm() < expected.norm(), "bounded: smaller than the gradient itself"
    for norms in exact_norms.values():
        assert all(a >= b - 1e-12 for a, b in zip(norms, norms[1:], strict=False)), norms
    # c = inf is no truncation
    untruncated = learner_step(sampled, estimator, "none", None).reference
    assert th.equal(learner_step(sampled, estimator, "none", math.inf).reference, untruncated)
    with capsys.disabled():
        print("\n" + "\n".join(lines))


@pytest.mark.parametrize("per_episode", [False, True])
@pytest.mark.parametrize("baseline", ["none", "leave_one_out", "critic"])
@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_at_the_current_parameters_the_ratios_are_one(sampled: LAPG, estimator: str, baseline: str,
                                                      per_episode: bool) -> None:
    """θ̂_m = θ^k: every ratio is exactly 1, the weights are the ordinary ones bit for bit, and ∇̂^IS = ∇̂."""
    sampled.sigma2 = "batch" if per_episode else 0.0
    try:
        current = sampled.parameter_vector()[None].repeat(len(SCALES), 1)
        step = learner_step(sampled, estimator, baseline, clip=1.0, anchors=current)  # c = 1 clips no ratio of 1
        assert step.batch.per_episode == per_episode
        assert th.equal(sampled.importance_weights(step.batch, current), step.batch.weights)
        th.testing.assert_close(step.reference, step.fresh, rtol=1e-5, atol=1e-6)
    finally:
        sampled.sigma2 = 0.0


# ---------------------------------------------------------------------------------------- multi-agent
def test_multi_agent_joint_ratio_is_unbiased_on_the_matrix_game() -> None:
    """Learner m's ratio is the joint policy's π(a; θ̂_m)/π(a; θ^k): E[∇̂_m^IS] = ∇L_m(θ̂_m) (enumerated), every
    learner at its own θ̂_m, in one batched pass."""
    n_copies = 12000
    model = LAPG("MultiAgentPolicy", AgentVecEnv([MatrixGame for _ in range(n_copies)]), n_steps=1, seed=0,
                 innovation="same_sample",
                 policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0)))
    with th.no_grad():
        model.policy.actor.layers[0].bias.copy_(th.tensor([[0.3, -0.2], [-0.4, 0.1]]))
    theta = model.parameter_vector()
    anchors = th.stack([theta + th.tensor([0.0, 0.0, 0.0, 0.0, 0.5, -0.4, -0.3, 0.2]),
                        theta + th.tensor([0.0, 0.0, 0.0, 0.0, -0.3, 0.3, 0.6, -0.2])])
    model.collect_round()
    step = model.learner_step(anchors=anchors)
    from tests.test_multi_agent import R

    def log_pi(flat_theta: th.Tensor) -> list[th.Tensor]:  # θ = stacked weight (2, 1, 2), stacked bias (2, 2)
        weight, bias = flat_theta[:4].reshape(2, 1, 2), flat_theta[4:].reshape(2, 2)
        return [th.log_softmax(weight[j, 0] + bias[j], dim=0) for j in range(2)]

    behaviour = [x.exp().detach().double() for x in log_pi(theta.double())]
    for m in range(2):
        target = anchors[m].double().requires_grad_(True)
        pi_hat = log_pi(target)
        J = sum(th.exp(pi_hat[0][a0] + pi_hat[1][a1]) * R[m, a0, a1] for a0 in range(2) for a1 in range(2))
        expected = -th.autograd.grad(J, target, retain_graph=True)[0]
        mean, second = 0.0, 0.0
        for a0 in range(2):
            for a1 in range(2):
                p = behaviour[0][a0] * behaviour[1][a1]
                joint = pi_hat[0][a0] + pi_hat[1][a1]
                rho = float(joint.detach().exp() / p)
                g = -R[m, a0, a1] * rho * th.autograd.grad(joint, target, retain_graph=True)[0]
                mean, second = mean + p * g, second + p * g**2
        assert th.allclose(mean, expected, atol=1e-12)
        std = th.sqrt((second - mean**2) / n_copies)
        error = step.reference[m].double() - expected
        assert th.all(error.abs() <= 5 * std + 1e-9), (m, error, std)
        assert ((step.fresh[m].double() - expected).abs() > 5 * std).any()


def _reference_multi_agent(model: LAPG, anchors: th.Tensor, clip: float | None) -> th.Tensor:
    """∇̂_m^IS(θ̂_m) with a loop over learners, copies and episodes, per-decision ratios of the joint policy and
    autograd: the independent computation the batched one must equal."""
    buffer, n_agents = model.rollout_buffer, model.layout.n_agents
    n_copies = buffer.n_envs // n_agents
    starts = buffer.episode_starts.reshape(-1, n_copies, n_agents)[:, :, 0]
    last = model.rollout_last_dones.reshape(n_copies, n_agents)[:, 0]
    ids, copy_episodes = episode_ids(starts, last)
    obs = th.as_tensor(buffer.observations.reshape(buffer.buffer_size, n_copies, n_agents, -1))
    actions = th.as_tensor(buffer.actions.reshape(buffer.buffer_size, n_copies, n_agents)).long()
    rewards = buffer.rewards.reshape(buffer.buffer_size, n_copies, n_agents)
    names = [name for name, _ in model.policy.named_parameters()]
    shapes = [p.shape for _, p in model.policy.named_parameters()]

    def joint_log_prob(flat_theta: th.Tensor, o: th.Tensor, a: th.Tensor) -> th.Tensor:
        params, offset = {}, 0
        for name, shape in zip(names, shapes, strict=True):
            params[name] = flat_theta[offset : offset + math.prod(shape)].reshape(shape)
            offset += math.prod(shape)
        return functional_call(_JointLogProb(model.policy), {f"policy.{n}": p for n, p in params.items()}, (o, a))

    theta = model.parameter_vector()
    out = th.zeros(n_agents, model.n_params, dtype=th.float64)
    for m in range(n_agents):
        target = anchors[m].clone().requires_grad_(True)
        total = 0.0
        for b in range(n_copies):
            for e in range(int(ids[:, b].max()) + 1):
                steps = np.flatnonzero(ids[:, b] == e)
                o, a = obs[steps, b], actions[steps, b]
                log_hat = joint_log_prob(target, o, a)
                with th.no_grad():
                    log_k = joint_log_prob(theta, o, a)
                log_rho = th.cumsum((log_hat.detach() - log_k).double(), 0)
                if clip is not None:
                    log_rho = log_rho.clamp(max=math.log(clip))
                rho = log_rho.exp()
                losses = th.as_tensor(-rewards[steps, b, m] * GAMMA ** np.arange(len(steps)))
                w = th.flip(th.cumsum(th.flip(rho * losses, [0]), 0), [0])
                total = total + (w.float() * log_hat).sum()
        out[m] = th.autograd.grad(total, target)[0].double() / int(copy_episodes.sum())
    return out


class _JointLogProb(th.nn.Module):
    def __init__(self, policy: th.nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.policy.joint_log_prob(obs, actions)


@pytest.mark.parametrize("per_episode", [False, True])
def test_multi_agent_batched_pass_equals_a_loop_over_learners_and_episodes(per_episode: bool) -> None:
    """Cooperative Navigation, 3 agents, 3 copies whose episodes interleave in the batch: the batched ∇̂_m^IS(θ̂_m)
    (one group of every copy's samples, or one group per episode) equals the per-learner, per-episode loop."""
    env = cooperative_navigation_v0.agent_vec_env(n_copies=3, N=3, max_cycles=7)
    model = LAPG("MultiAgentPolicy", env, n_steps=25, n_episodes=None, gamma=GAMMA, seed=1, innovation="same_sample",
                 is_clip=2.0,
                 baseline=False,  # the reference loop has no baseline
                 sigma2="batch" if per_episode else 0.0, policy_kwargs=dict(net_arch=[8]))
    model.collect_round()
    theta = model.parameter_vector()
    generator = th.Generator().manual_seed(0)
    anchors = theta + 0.3 * th.randn(3, model.n_params, generator=generator)
    step = model.learner_step(anchors=anchors)
    expected = _reference_multi_agent(model, anchors, clip=2.0)
    th.testing.assert_close(step.reference.double(), expected, rtol=2e-4, atol=2e-5)
    assert not th.allclose(step.reference, step.fresh, rtol=1e-2)


# ------------------------------------------------------------------------------- state and errors
def _cartpole(**kwargs) -> LAPG:
    return LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=64, n_episodes=None, learning_rate=0.002, xi=1, seed=4,
                innovation="same_sample", **kwargs)


def test_anchors_follow_the_uploads_and_save_load_resumes_exactly(tmp_path) -> None:
    """θ̂_m is θ^k of learner m's last upload; it is saved, and a loaded model continues exactly as the original."""
    model = _cartpole(is_clip=5.0)
    thetas, uploads = [], []  # θ^k of each iteration (the θ an upload at k records), and who uploaded
    model.set_logger(Logger(folder=None, output_formats=[]))
    for _ in range(5):
        thetas.append(model.parameter_vector())
        model.learn(2 * 64, reset_num_timesteps=False)
        uploads.append(model.communication.uploads[-1].copy())
    assert np.asarray(uploads)[1:].any() and not np.asarray(uploads)[1:].all(), uploads
    for m in range(2):
        last = max(k for k in range(5) if uploads[k][m])
        assert th.equal(model.anchor_parameters[m], thetas[last])
    model.save(tmp_path / "model")
    loaded = LAPG.load(tmp_path / "model", env=model.get_env())
    assert loaded.innovation == "same_sample" and loaded.is_clip == 5.0
    assert th.equal(loaded.anchor_parameters, model.anchor_parameters)
    continue_both(model, loaded, 3 * 2 * 64)


def test_a_file_without_anchors_cannot_resume(tmp_path) -> None:
    model = _cartpole()
    model.learn(2 * 2 * 64)
    model.save(tmp_path / "model.zip")
    rewrite_torch_variables(tmp_path / "model.zip", tmp_path / "old.zip",
                            lambda variables: variables.pop("_anchor_parameters"))
    with pytest.raises(ValueError, match="lacks the learners' upload points"):
        LAPG.load(tmp_path / "old.zip")


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(innovation="same"), "innovation='same' is invalid: allowed values are \\['stale', 'same_sample'\\]"),
    (dict(innovation=None), "innovation=None is invalid: allowed values are"),
    (dict(innovation="same_sample", is_clip=0.5), "is_clip=0.5 is invalid: it must be None or a number >= 1"),
    (dict(innovation="same_sample", is_clip=float("nan")), "is_clip=nan is invalid"),
    (dict(innovation="same_sample", is_clip="2"), "is_clip='2' is invalid"),
    (dict(innovation="same_sample", is_clip=True), "is_clip=True is invalid"),
    (dict(innovation="stale", is_clip=2.0), "is_clip=2.0 applies only with innovation='same_sample'"),
])
def test_bad_option_values_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8, n_episodes=None, **kwargs)


def test_config_types_and_anchor_checks() -> None:
    from sb3_lapg.config import check_hyperparam

    assert check_hyperparam("is_clip", None) is None and check_hyperparam("innovation", "same_sample") == "same_sample"
    with pytest.raises(ValueError, match="is_clip='x' is invalid: it must be a finite number or null"):
        check_hyperparam("is_clip", "x")
    with pytest.raises(ValueError, match="innovation=3 is invalid: it must be a string"):
        check_hyperparam("innovation", 3)
    model = _cartpole()
    model.collect_round()
    for bad in (th.zeros(3, model.n_params), th.full((2, model.n_params), float("nan"))):
        with pytest.raises(ValueError, match="anchors .* must be finite of shape \\(2, "):
            model.learner_step(anchors=bad)


"""Which episodes an iteration keeps must not depend on their own actions: the exact expectation of the package's
estimators over every rollout its sampler can produce (``tests/enumeration.py``), on MDPs with random episode
lengths, for every baseline × estimator, the same-sample innovation and the multi-agent joint score.

Whole episodes (the default, ``n_episodes="auto"``, and an explicit ``n_episodes``): every sub-env's number of
episodes N is fixed before the iteration, so the kept episodes are N independent episodes of θ^k and

    E[∇̂_m] = ∇L_m(θ^k)                for no baseline, the leave-one-out baseline, the critic (fixed: not fitted on
                                       the batch) and the critic followed by leave-one-out, with G(PO)MDP and
                                       REINFORCE;
    E[∇̂_m^IS(θ̂)] = ∇L_m(θ̂)            for the same-sample innovation's importance-weighted gradient.

to 1e-12 (the float64 rounding of the enumeration). A fixed ``n_steps`` that cuts episodes (``n_episodes=None``,
the default of the releases before) keeps an episode only when it ends before the cut, which its own actions decide.
With ``n_steps`` ≥ T the episodes kept are exchangeable given their number, so no baseline and the critic alone stay
exactly unbiased, but the leave-one-out baseline and the package's default critic (V_m, then the residuals'
leave-one-out mean) do not; with ``n_steps`` < T a lone cut episode is kept and no baseline is unbiased. The tests
below measure both; docs/algorithms.md (Whole episodes) quotes them.

``test_the_default_sampling_is_unbiased_where_a_fixed_n_steps_was_not`` builds the model with the package's default
sampling and ``n_steps = 4``. Run against the code before the whole-episode default (commit a89420c, whose default
was the fixed ``n_steps`` with the cut episode dropped; the old code with this file's ``tests/enumeration.py``), it
fails: the leave-one-out baseline is off by 0.083 (G(PO)MDP) and 0.096 (REINFORCE) in the worst coordinate, the
default critic (V, then the residuals' leave-one-out mean) by 0.0055 and 0.016, where the tolerance is 1e-12 and
the largest coordinate of ∇L is 0.32. No baseline and the critic alone stay exact there too (to 9e-9: that code
has float32 weights only), as the exchangeability above says. The same check with T = 2 (``n_steps = 4``) finds no
bias for any baseline on the old code: whether leave-one-out is biased under a fixed ``n_steps`` depends on the task,
which is why the default no longer relies on it.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_lapg import DistPG
from sb3_lapg.common.estimators import importance_weights, steps_in_episode
from sb3_lapg.wrappers import AgentVecEnv
from tests.enumeration import (
    GAMMA,
    T2,
    Holder,
    ScriptedGame,
    ScriptedMDP,
    T,
    batch_estimate,
    exact_loss_gradient,
    learner_batch,
    linear_softmax,
    paths,
    score_table,
    script_policy,
)

ESTIMATORS = ("gpomdp", "reinforce")
BASELINES = ("none", "leave_one_out", "critic", "critic_loo")
TOL = 1e-12
WEIGHT = th.tensor([[0.4, -0.3], [-0.2, 0.5]], dtype=th.float64)  # θ (A, S) of the action net, and its bias
BIAS = th.tensor([0.1, -0.1], dtype=th.float64)
# θ̂, the anchor of the same-sample innovation: ratios up to ~3 over an episode
WEIGHT_HAT = WEIGHT + th.tensor([[0.5, -0.3], [-0.4, 0.2]], dtype=th.float64)
BIAS_HAT = BIAS + th.tensor([-0.3, 0.4], dtype=th.float64)
# a fixed critic V(τ, s) of the loss (any function of the step and the state is a baseline)
VALUES = np.array([[-1.8, -2.6], [-1.1, -1.7], [-0.6, -0.9]])


def _parallel_model(**kwargs) -> tuple[DistPG, Holder]:
    holder = Holder()
    model = DistPG("MlpPolicy", DummyVecEnv([lambda: ScriptedMDP(holder)]), gamma=GAMMA, seed=0,
                   policy_kwargs=dict(net_arch=[]), **kwargs)
    with th.no_grad():
        model.policy.action_net.weight.copy_(WEIGHT.float())
        model.policy.action_net.bias.copy_(BIAS.float())
    assert [n for n, _ in model.policy.named_parameters()] == ["action_net.weight", "action_net.bias"]
    pi = linear_softmax(WEIGHT, BIAS).exp().numpy()
    # the policy's own probabilities are those the paths are weighted with
    own = model.policy.get_distribution(th.eye(2)).distribution.probs.detach().double().numpy()
    assert np.allclose(own, pi, atol=1e-6)
    script_policy(model.policy, holder, lambda i, s: pi[s])
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model, holder


def _leaves(weight: th.Tensor, bias: th.Tensor) -> list[th.Tensor]:
    return [weight.clone().requires_grad_(True), bias.clone().requires_grad_(True)]


SCORES = score_table(lambda p: linear_softmax(*p), _leaves(WEIGHT, BIAS))  # (S, A, P)
SCORES_HAT = score_table(lambda p: linear_softmax(*p), _leaves(WEIGHT_HAT, BIAS_HAT))
LOG_RATIO = (linear_softmax(WEIGHT_HAT, BIAS_HAT) - linear_softmax(WEIGHT, BIAS)).detach()  # (S, A)


def _expectations(model: DistPG, holder: Holder, lengths: list[float] | None = None) -> dict[tuple, th.Tensor]:
    """E[estimate] over every rollout of ``model``'s sampler, for every (estimator, baseline, per_episode) and the
    importance-weighted estimate at θ̂ ("is", estimator, baseline); also the total probability."""
    setting = model._setting

    def run(path):
        holder.path = path
        model.episode_lengths = lengths  # "auto" sizes the iteration from the last one: the same for every path
        model.collect_round()
        buffer = model.rollout_buffer
        states = buffer.observations.argmax(axis=-1)  # (n, 1)
        position = np.minimum(steps_in_episode(buffer.episode_starts), T - 1)
        values = VALUES[position, states]
        out = {}
        for estimator in ESTIMATORS:
            for baseline in BASELINES:
                for per_episode in (False, True):
                    batch = learner_batch(setting, buffer, model._last_episode_starts, estimator=estimator,
                                          per_episode=per_episode, baseline=baseline, state_values=values,
                                          importance=not per_episode)
                    out[estimator, baseline, per_episode] = batch_estimate(batch, SCORES, 1)
                    if not per_episode and baseline != "critic_loo":
                        obs, actions = batch.observations.argmax(dim=-1), batch.actions.long()
                        log_ratio = LOG_RATIO[obs, actions][:, None, :].expand_as(batch.weights).double()
                        weights = importance_weights(batch.weights.double(), log_ratio, batch.importance, estimator)
                        out["is", estimator, baseline] = batch_estimate(batch, SCORES_HAT, 1, weights=weights)
        return out

    total: dict = {}
    mass = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for prob, estimates in paths(run):
            mass += prob
            for key, value in estimates.items():
                total[key] = total.get(key, 0.0) + prob * value
    total["mass"] = mass
    return total


GRAD = exact_loss_gradient(lambda p: [linear_softmax(*p)], _leaves(WEIGHT, BIAS))  # (1, P) ∇L(θ)
GRAD_HAT = exact_loss_gradient(lambda p: [linear_softmax(*p)], _leaves(WEIGHT_HAT, BIAS_HAT))


@pytest.fixture(scope="module")
def default_sampling() -> dict:
    model, holder = _parallel_model(n_steps=2 * T)  # the package's default sampling, n_steps = 2·T
    return _expectations(model, holder)


def test_the_default_sampling_is_two_whole_episodes_here() -> None:
    """What the default does on this MDP: "auto", N = n_steps // T = 2 at the first iteration."""
    model, _ = _parallel_model(n_steps=2 * T)
    assert model.n_episodes == "auto" and list(model.episode_targets(1)) == [2]


def _worst(expected: dict, target: th.Tensor, keys) -> dict:
    return {key: float((expected[key] - target).abs().max()) for key in keys}


def test_the_default_sampling_is_unbiased_for_every_baseline(default_sampling: dict) -> None:
    """n_episodes="auto" (N = 2 episodes of at most T = 3 steps, lengths 1 to 3): every baseline × estimator, with
    per-learner and per-episode gradients, has expectation ∇L exactly."""
    assert abs(default_sampling["mass"] - 1.0) < 1e-12  # every path of the sampler was enumerated
    keys = [(e, b, p) for e in ESTIMATORS for b in BASELINES for p in (False, True)]
    errors = _worst(default_sampling, GRAD, keys)
    assert max(errors.values()) < TOL, errors
    assert float(GRAD.abs().max()) > 0.1  # a gradient worth estimating


def test_the_default_sampling_is_unbiased_where_a_fixed_n_steps_was_not() -> None:
    """The default sampling with n_steps = 4 (here one whole episode per iteration, 4 // T): every baseline ×
    estimator is exactly ∇L. Before the whole-episode default this construction sampled a fixed n_steps = 4 and the
    test failed there (see the module docstring)."""
    model, holder = _parallel_model(n_steps=4)
    expected = _expectations(model, holder)
    assert abs(expected["mass"] - 1.0) < 1e-12
    errors = _worst(expected, GRAD, [(e, b, p) for e in ESTIMATORS for b in BASELINES for p in (False, True)])
    assert max(errors.values()) < TOL, errors


def test_the_same_sample_innovation_is_unbiased_under_the_default_sampling(default_sampling: dict) -> None:
    """The importance-weighted gradient at θ̂ of a batch sampled at θ (whole episodes): E = ∇L(θ̂), every
    baseline × estimator."""
    keys = [("is", e, b) for e in ESTIMATORS for b in ("none", "leave_one_out", "critic")]
    errors = _worst(default_sampling, GRAD_HAT, keys)
    assert max(errors.values()) < TOL, errors
    assert float((GRAD_HAT - GRAD).abs().max()) > 0.1  # θ̂ is far enough from θ to tell the two apart


def test_auto_sizes_the_next_iteration_from_the_last_and_stays_unbiased() -> None:
    """With a measured mean length of 6 steps, "auto" takes N = n_steps / 6 = 1 episode: still exactly ∇L (the
    leave-one-out baseline has no other episode, so it subtracts nothing)."""
    model, holder = _parallel_model(n_steps=2 * T)
    model.episode_lengths = [6.0]
    assert list(model.episode_targets(1)) == [1]
    expected = _expectations(model, holder, lengths=[6.0])
    errors = _worst(expected, GRAD, [(e, b, False) for e in ESTIMATORS for b in BASELINES])
    assert max(errors.values()) < TOL, errors


@pytest.mark.parametrize("n_episodes", [1])
def test_an_explicit_number_of_episodes_is_unbiased(n_episodes: int) -> None:
    """n_episodes=N with the cap n_steps = N·T (it cannot cut an episode)."""
    model, holder = _parallel_model(n_steps=n_episodes * T, n_episodes=n_episodes)
    expected = _expectations(model, holder)
    errors = _worst(expected, GRAD, [(e, b, False) for e in ESTIMATORS for b in BASELINES])
    assert max(errors.values()) < TOL, errors


def test_a_fixed_n_steps_that_cuts_episodes_biases_the_leave_one_out_baselines() -> None:
    """n_episodes=None, n_steps = 4 ≥ T (episodes of 1 to 3 steps, the trailing cut one dropped, so 1 to 4 kept).

    Given N = k kept episodes, they are exchangeable (whether the rollout keeps k depends on them only through their
    total length), so E[(1/N) Σ_i g_i | N] = E[g_1 | N], and the first episode is always whole when n_steps ≥ T:
    without a baseline and with the fixed critic the expectation is ∇L exactly. The leave-one-out baseline of an
    episode is the mean of the OTHER kept episodes, which given N are not independent of it (their lengths add up
    under the cut): biased, and so is the package's default critic, which subtracts the leave-one-out mean of the
    residuals after V (``critic_kwargs["leave_one_out"]``)."""
    model, holder = _parallel_model(n_steps=4, n_episodes=None)
    expected = _expectations(model, holder)
    assert abs(expected["mass"] - 1.0) < 1e-12
    for estimator in ESTIMATORS:
        bias = {b: float((expected[estimator, b, False] - GRAD).abs().max()) for b in BASELINES}
        bias_is = {b: float((expected["is", estimator, b] - GRAD_HAT).abs().max())
                   for b in ("none", "leave_one_out", "critic")}
        print(f"{estimator}, n_steps = 4: max |E − ∇L| by baseline {bias}; same-sample at θ̂ {bias_is} "
              f"(max |∇L| = {float(GRAD.abs().max()):.3g})")
        assert bias["none"] < TOL and bias["critic"] < TOL and bias_is["none"] < TOL and bias_is["critic"] < TOL
        assert bias["leave_one_out"] > 1e-3 and bias["critic_loo"] > 1e-3 and bias_is["leave_one_out"] > 1e-3


def test_a_fixed_n_steps_shorter_than_an_episode_biases_every_baseline() -> None:
    """n_episodes=None, n_steps = 2 < T: when no episode ends within the rollout, the cut one is kept (a learner
    must have data), which its own actions decide: no baseline is unbiased (on this MDP the fixed critic alone
    happens to leave the biased expectation where it is; the leave-one-out baselines move it further)."""
    model, holder = _parallel_model(n_steps=2, n_episodes=None)
    expected = _expectations(model, holder)
    for estimator in ESTIMATORS:
        bias = {b: float((expected[estimator, b, False] - GRAD).abs().max()) for b in BASELINES}
        moved = float((expected[estimator, "critic", False] - expected[estimator, "none", False]).abs().max())
        print(f"{estimator}, n_steps = 2: max |E − ∇L| by baseline {bias}; the critic moves E by {moved:.3g}")
        assert min(bias.values()) > 1e-3, bias


# ------------------------------------------------------------------------------------------- multi-agent
@pytest.fixture(scope="module")
def game() -> tuple:
    holder = Holder()
    env = AgentVecEnv([lambda: ScriptedGame(holder)])
    model = DistPG("MultiAgentPolicy", env, n_steps=2 * T2, gamma=GAMMA, seed=0, policy_kwargs=dict(net_arch=[]))
    assert model.n_episodes == "auto" and list(model.episode_targets(2)) == [2, 2]  # N = 2 for both agents' columns
    names = [n for n, _ in model.policy.named_parameters()]
    assert names == ["actor.layers.0.weight", "actor.layers.0.bias"], names
    layer = model.policy.actor.layers[0]
    with th.no_grad():  # agent j's logits: one_hot(s) @ weight[j] + bias[j]
        layer.weight.copy_(th.tensor([[[0.3, -0.4], [0.2, 0.5]], [[-0.5, 0.1], [0.4, -0.2]]]))
        layer.bias.copy_(th.tensor([[0.1, -0.2], [-0.3, 0.2]]))
    weight, bias = layer.weight.detach().double(), layer.bias.detach().double()
    assert weight.shape == (2, 2, 2) and bias.shape == (2, 2)

    def log_pis(p):
        return [th.log_softmax(p[0][j] + p[1][j], dim=1) for j in range(2)]  # (S, A) per agent

    leaves = [weight.clone().requires_grad_(True), bias.clone().requires_grad_(True)]
    tables = [t.detach().exp().numpy() for t in log_pis(leaves)]
    own = th.softmax(model.policy._rows(th.eye(2).repeat_interleave(2, 0)), dim=-1).detach().double().numpy()
    assert np.allclose(own[[0, 2]], tables[0], atol=1e-6) and np.allclose(own[[1, 3]], tables[1], atol=1e-6)
    script_policy(model.policy, holder, lambda i, s: tables[i % 2][s])
    model.set_logger(Logger(folder=None, output_formats=[]))
    joint_scores = th.stack([score_table(lambda p, j=j: log_pis(p)[j], leaves) for j in range(2)])  # (N, S, A, P)
    hat = [weight + 0.4 * th.tensor([[[1.0, -0.5], [-0.5, 1.0]], [[0.5, 0.5], [-1.0, 0.0]]]),
           bias + 0.4 * th.tensor([[-0.5, 0.5], [0.5, -1.0]])]
    hat_leaves = [x.clone().requires_grad_(True) for x in hat]
    hat_scores = th.stack([score_table(lambda p, j=j: log_pis(p)[j], hat_leaves) for j in range(2)])
    log_ratio = th.stack([(h - t).detach() for h, t in zip(log_pis(hat_leaves), log_pis(leaves), strict=True)])
    exact = exact_loss_gradient(log_pis, leaves, n_agents=2)
    exact_hat = exact_loss_gradient(log_pis, hat_leaves, n_agents=2)

    def run(path):
        holder.path = path
        model.episode_lengths = None
        model.collect_round()
        buffer = model.rollout_buffer
        states = buffer.observations.argmax(axis=-1)  # (n, 2): both agents see the shared state
        position = np.minimum(steps_in_episode(buffer.episode_starts), T2 - 1)
        values = np.stack([VALUES[position[:, m], states[:, m]] * (1.0 + m) for m in range(2)], axis=1)
        out = {}
        for estimator in ESTIMATORS:
            for baseline in BASELINES:
                for per_episode in (False, True):
                    batch = learner_batch(model._setting, buffer, model._last_episode_starts, estimator=estimator,
                                          per_episode=per_episode, baseline=baseline, state_values=values,
                                          importance=baseline != "critic_loo")
                    out[estimator, baseline, per_episode] = batch_estimate(batch, joint_scores, 2, joint=True)
                    if baseline != "critic_loo":  # learner m's ratio: the joint policy's, Σ_j log π̂_j − log π_j
                        obs, actions = batch.observations.argmax(dim=-1), batch.actions.long()
                        agents = th.arange(2)
                        joint = log_ratio[agents, obs, actions].sum(dim=-1)  # (G, L)
                        ratio = joint[:, None, :].expand_as(batch.weights).double()
                        weights = importance_weights(batch.weights.double(), ratio, batch.importance, estimator)
                        out["is", estimator, baseline, per_episode] = batch_estimate(batch, hat_scores, 2, joint=True,
                                                                                     weights=weights)
        return out

    total: dict = {}
    mass = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for prob, estimates in paths(run):
            mass += prob
            for key, value in estimates.items():
                total[key] = total.get(key, 0.0) + prob * value
    return total, mass, exact, exact_hat


def test_the_multi_agent_joint_score_is_unbiased_under_the_default_sampling(game: tuple) -> None:
    """Two agents whose episodes end together (N = 2 episodes of at most T = 2 steps): every agent's gradient of
    its own loss through the joint score, every baseline × estimator, per learner and per episode: E = ∇L_m."""
    total, mass, exact, _ = game
    assert abs(mass - 1.0) < 1e-12
    keys = [(e, b, p) for e in ESTIMATORS for b in BASELINES for p in (False, True)]
    errors = _worst(total, exact, keys)
    assert max(errors.values()) < TOL, errors
    assert float((exact[0] - exact[1]).abs().max()) > 0.1  # the agents' losses differ


def test_the_multi_agent_same_sample_innovation_is_unbiased(game: tuple) -> None:
    total, _, exact, exact_hat = game
    keys = [("is", e, b, p) for e in ESTIMATORS for b in ("none", "leave_one_out", "critic") for p in (False, True)]
    errors = _worst(total, exact_hat, keys)
    assert max(errors.values()) < TOL, errors
    assert float((exact_hat - exact).abs().max()) > 0.05

"""Upload semantics of DistPG and LAPG (Algorithms 1 and 2). The models sample a fixed ``n_steps``
(``n_episodes=None``), so that a budget is a known number of iterations."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.base_class import Uploads
from sb3_lapg.wrappers import make_learner_vec_env
from tests.reference import loop_gradients, one_round, raw_log_prob

SGD = dict(net_arch=[16], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0))
HEAVY_BALL = dict(optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))  # the paper's optimizer


def actor_vector(model) -> th.Tensor:
    return model.parameter_vector()


def test_distpg_uploads_every_learner_every_iteration() -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), n_steps=64, n_episodes=None, seed=0)
    model.learn(64 * 4 * 5)
    ledger = model.communication
    assert ledger.n_iterations == 5
    assert (ledger.uploads_per_iteration == 4).all()
    assert ledger.total_uploads == 20 and ledger.upload_fraction == 1.0
    assert ledger.bytes_uploaded == 20 * 4 * ledger.n_params
    assert ledger.broadcasts == 5


def test_lapg_never_uploads_more_than_distpg() -> None:
    env_kwargs = dict(n_learners=5, reward_scales=[1, 0.5, 0.25, 0.1, 0.05], seed=1)
    lapg = LAPG("MlpPolicy", make_learner_vec_env("CartPole-v1", **env_kwargs), n_steps=100, n_episodes=None, seed=1)
    dist = DistPG("MlpPolicy", make_learner_vec_env("CartPole-v1", **env_kwargs), n_steps=100, n_episodes=None, seed=1)
    lapg.learn(100 * 5 * 8)
    dist.learn(100 * 5 * 8)
    assert lapg.communication.uploads[0].all(), "every learner uploads at the first iteration"
    assert (lapg.communication.uploads_per_iteration <= 5).all()
    assert lapg.communication.total_uploads < dist.communication.total_uploads == 40


def test_threshold_never_met_uploads_once_then_follows_the_stale_aggregate() -> None:
    env = make_vec_env("CartPole-v1", n_envs=3, seed=2)
    model = LAPG("MlpPolicy", env, n_steps=50, sigma2=1e12, policy_kwargs=SGD, learning_rate=0.01, seed=2,
                 n_episodes=None)
    thetas = [actor_vector(model)]
    for _ in range(4):
        model.learn(50 * 3, reset_num_timesteps=False)
        thetas.append(actor_vector(model))
    uploads = model.communication.uploads
    assert uploads[0].all() and not uploads[1:].any()
    steps = [b - a for a, b in zip(thetas[:-1], thetas[1:], strict=True)]
    expected = -0.01 * model.lagged_gradients.sum(dim=0)
    for step in steps:  # plain SGD on a frozen aggregate: the same step every iteration
        assert th.allclose(step, expected, atol=1e-6)
    assert steps[0].abs().max() > 0


def test_zero_threshold_uploads_whenever_the_gradient_changed() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=4), n_steps=50, xi=0.0, sigma2=0.0,
                 n_episodes=None, seed=4)
    model.learn(50 * 3 * 6)
    assert model.communication.uploads.all()


def test_lapg_condition_matches_eq_15_by_hand() -> None:
    """Driven through the public round API, the decisions equal eq. (15) evaluated independently, and
    apply_uploads records exactly them."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=5), n_steps=40, D=3, xi=0.5, seed=5,
                 n_episodes=None, policy_kwargs=SGD, learning_rate=0.01, movement="step")
    model.set_logger(Logger(folder=None, output_formats=[]))
    lagged = th.zeros(4, model.n_params)
    diffs: list[float] = []
    theta = actor_vector(model)
    for k in range(6):
        model.collect_round()
        alpha = model.set_round_learning_rate(1.0)
        step = model.learner_step()
        decision = model.rule.decide(step.fresh, model.lagged_gradients, alpha, step.sigma2, first_iteration=k == 0)
        innovation_sq = ((step.fresh - lagged) ** 2).sum(1).numpy()
        rhs = 0.5 / (0.01**2 * 4**2) * sum(diffs[-3:])
        expected = np.ones(4, bool) if k == 0 else innovation_sq >= rhs
        np.testing.assert_array_equal(decision.uploaded, expected)
        np.testing.assert_allclose(decision.innovation_sq, innovation_sq, rtol=1e-5)
        model.apply_uploads(Uploads(decision.uploaded, step.fresh - model.lagged_gradients, decision.innovation_sq,
                                    decision.threshold, step.batch.mean_return), alpha)
        np.testing.assert_array_equal(model.communication.uploads[k], expected)
        lagged[th.as_tensor(expected)] = step.fresh[th.as_tensor(expected)]
        assert th.allclose(model.lagged_gradients, lagged, atol=1e-6)
        new_theta = actor_vector(model)
        diffs.append(float(((new_theta - theta) ** 2).sum()))
        theta = new_theta
    assert 0 < model.communication.total_uploads < 24


def test_silent_learners_warn() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=6), n_steps=20, sigma2=1e12, seed=6,
                 n_episodes=None)
    with pytest.warns(UserWarning, match="No learner has uploaded"):
        model.learn(20 * 2 * 22)


def test_sigma2_batch_estimates_the_variance_of_the_mean() -> None:
    """σ²_m from per-episode gradients equals the sample variance of the mean computed by a loop."""
    env = make_vec_env("CartPole-v1", n_envs=2, seed=7)
    model = LAPG("MlpPolicy", env, n_steps=200, sigma2="batch", seed=7, policy_kwargs=dict(net_arch=[8]),
                 n_episodes=None)
    params, step = one_round(model)
    batch, fresh, sigma2 = step.batch, step.fresh, step.sigma2

    grads = loop_gradients(raw_log_prob(model), params, batch.observations, batch.actions, batch.weights)
    grads = grads.reshape(-1, grads.shape[-1])
    owner = th.as_tensor(batch.owner.reshape(-1))
    for m in range(2):
        n = int(batch.n_episodes[m])
        episodes = grads[owner == m]
        assert len(episodes) == n
        mean = episodes.mean(0)
        assert th.allclose(fresh[m], mean, atol=1e-5)
        var_of_mean = ((episodes - mean) ** 2).sum() / (n * (n - 1))
        assert np.isclose(sigma2[m], float(var_of_mean), rtol=1e-4)
    assert np.all(sigma2 > 0)


def test_linear_schedule_to_zero_runs_to_the_end() -> None:
    """α reaches 0 at the last iteration of a linear schedule; eq. (15) divides by α²."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=8), n_steps=20, n_episodes=None, seed=8,
                 learning_rate=lambda progress: 0.01 * progress)
    model.learn(20 * 2 * 4)
    assert model.communication.n_iterations == 4


def test_bounded_staleness_forces_an_upload_after_max_staleness_silent_iterations() -> None:
    """max_staleness = D̄ = 3 with a threshold no innovation meets: every learner uploads at k = 1, stays silent for
    3 iterations, is forced at k = 5, and so on; the forced uploads are the ones logged as forced."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=3), n_steps=20, n_episodes=None, sigma2=1e12,
                 max_staleness=3, seed=3)
    model.set_logger(Logger(folder=None, output_formats=[]))
    forced = []
    for k in range(9):
        model.collect_round()
        alpha = model.set_round_learning_rate(1.0)
        step = model.learner_step()
        decision = model.rule.decide(step.fresh, model.lagged_gradients, alpha, step.sigma2, first_iteration=k == 0)
        forced.append(decision.forced.copy())
        model.apply_uploads(Uploads(decision.uploaded, step.fresh - model.lagged_gradients, decision.innovation_sq,
                                    decision.threshold, step.batch.mean_return, forced=decision.forced), alpha)
    uploads = model.communication.uploads
    expected = np.zeros(9, bool)
    expected[[0, 4, 8]] = True
    for m in range(2):
        np.testing.assert_array_equal(uploads[:, m], expected)
        np.testing.assert_array_equal(np.array(forced)[:, m], expected & (np.arange(9) > 0))
    without = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=3), n_steps=20, sigma2=1e12, seed=3,
                   n_episodes=None)
    with pytest.warns(UserWarning):
        without.learn(20 * 2 * 22)
    assert not without.communication.uploads[1:].any()  # the same rule without the bound: silent for good


def test_gradient_movement_term_leaves_out_the_momentum() -> None:
    """movement='gradient' records ‖α ∇̂^k‖² of the lagged aggregate; 'step' records ‖θ^{k+1} − θ^k‖², which with
    heavy-ball momentum 0.6 differs from the second iteration on."""
    histories = {}
    for movement in ("step", "gradient"):
        model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=4), n_steps=50, xi=0.0, seed=4,
                     n_episodes=None, movement=movement, learning_rate=0.01, policy_kwargs=HEAVY_BALL)
        thetas, aggregates = [model.parameter_vector()], []
        for _ in range(3):
            model.learn(50 * 2, reset_num_timesteps=False)
            thetas.append(model.parameter_vector())
            aggregates.append(model.lagged_gradients.sum(0))
        histories[movement] = model.rule.step_history[:3][::-1].copy()
        if movement == "gradient":
            expected = [float((0.01 * a.double()).pow(2).sum()) for a in aggregates]
        else:
            expected = [float((b - a).double().pow(2).sum()) for a, b in zip(thetas[:-1], thetas[1:], strict=True)]
        np.testing.assert_allclose(histories[movement], expected, rtol=1e-4)
    np.testing.assert_allclose(histories["step"][0], histories["gradient"][0], rtol=1e-4)  # first step: no momentum yet
    assert abs(histories["step"][2] - histories["gradient"][2]) > 1e-3 * histories["gradient"][2]


def test_per_learner_entropy_is_the_mean_entropy_of_its_rollout(tmp_path) -> None:
    """train/learner_<m>/entropy equals the mean over learner m's visited states of the softmax entropy, computed by
    hand from the policy's logits W·onehot(s) + b."""
    import csv

    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    from tests.tabular import N_STATES, TabularMDP

    weight, bias = np.array([[0.9, -0.4], [-0.7, 1.2]]), np.array([0.3, -0.1])
    model = DistPG("MlpPolicy", DummyVecEnv([TabularMDP, TabularMDP]), n_steps=30, seed=0, learning_rate=1e-12,
                   n_episodes=None, baseline=False, policy_kwargs=dict(net_arch=[]))
    with th.no_grad():
        model.policy.action_net.weight.copy_(th.as_tensor(weight))
        model.policy.action_net.bias.copy_(th.as_tensor(bias))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(60)
    row = list(csv.DictReader(open(tmp_path / "progress.csv")))[-1]
    states = model.rollout_buffer.observations.argmax(axis=-1)  # (n_steps, M) one-hot → state
    logits = weight.T + bias  # (S, A)
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    entropy_of_state = -(p * np.log(p)).sum(axis=1)
    assert N_STATES == 2
    for m in range(2):
        assert float(row[f"train/learner_{m}/entropy"]) == pytest.approx(entropy_of_state[states[:, m]].mean(),
                                                                           rel=1e-5)

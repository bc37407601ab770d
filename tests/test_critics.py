"""Local critics as baselines: unbiased against enumeration, lower variance, local (never in θ, the aggregate or
the ledger), and saved with the model."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.base_class import Uploads
from sb3_lapg.wrappers import LearnerRewardScale
from tests.tabular import HORIZON, N_STATES, R, TabularMDP, exact_return_and_estimator_moments, exact_state_values

SCALES = [1.0, 0.5]
N_EPISODES = 4000
WEIGHT = th.tensor([[0.4, -0.3], [-0.2, 0.5]])
BIAS = th.tensor([0.1, -0.1])


def tabular_model(model_class, estimator: str, lr: float = 0.05, **kwargs):
    env = LearnerRewardScale(DummyVecEnv([TabularMDP for _ in SCALES]), SCALES)
    model = model_class("MlpPolicy", env, learning_rate=lr, n_steps=HORIZON * N_EPISODES, gamma=0.9,
                        n_episodes=N_EPISODES, estimator=estimator, baseline="critic", seed=3,
                        policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD,
                                           optimizer_kwargs=dict(momentum=0.0)),
                        critic_kwargs=dict(net_arch=[], time_feature=False, leave_one_out=False, time_left=False,
                                           loss_feature=False), **kwargs)
    with th.no_grad():
        model.policy.action_net.weight.copy_(WEIGHT)
        model.policy.action_net.bias.copy_(BIAS)
    return model


def set_critic(model, values_per_learner: list[np.ndarray]) -> None:
    """A linear critic on one-hot states: V_m(s) = values_per_learner[m][s]."""
    layer = model.critics.net.layers[0]
    with th.no_grad():
        layer.weight.copy_(th.tensor(np.stack(values_per_learner), dtype=th.float32)[:, :, None])
        layer.bias.zero_()
        model.critics.scale.fill_(1.0)


@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_critic_baseline_is_unbiased_and_reduces_the_variance(estimator: str) -> None:
    gamma, lr = 0.9, 0.05
    model = tabular_model(DistPG, estimator, lr)
    v = exact_state_values(WEIGHT, BIAS, gamma)  # the true values of the loss: a good baseline
    set_critic(model, [c * v for c in SCALES])  # learner m's own loss is c_m times the base loss
    _, grad_J, mean_plain, var_plain = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, estimator)
    _, _, mean_critic, var_critic = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, estimator, values=v)
    assert th.allclose(mean_critic, -grad_J, atol=1e-10), "the enumerated baseline estimator must be unbiased"
    assert var_critic.sum() < 0.8 * var_plain.sum(), (var_critic, var_plain)  # enumeration: a real reduction

    model.set_logger(Logger(folder=None, output_formats=[]))
    before = model.parameter_vector().double()
    model.learn(len(SCALES) * HORIZON * N_EPISODES)
    step = model.parameter_vector().double() - before
    expected = lr * sum(SCALES) * grad_J
    std = lr * np.sqrt(sum(c**2 for c in SCALES)) * th.sqrt(var_critic / N_EPISODES)
    assert th.all((step - expected).abs() <= 5 * std + 1e-9), (step - expected, std)
    assert ((step + expected).abs() > 5 * std).any(), "the tolerance must be able to tell a sign error"


def test_the_package_variance_with_a_critic_is_lower_by_what_enumeration_says() -> None:
    """σ²_m of the mini-batch mean (per-episode gradients, sigma2='batch') with and without the critic baseline,
    against the exact per-episode variances; tolerances from the sampling error of a variance (≈ √(2/N))."""
    gamma = 0.9
    v = exact_state_values(WEIGHT, BIAS, gamma)
    _, _, _, var_plain = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, "gpomdp")
    _, _, _, var_critic = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, "gpomdp", values=v)
    measured = {}
    for baseline in ("none", "critic"):
        model = tabular_model(LAPG, "gpomdp", sigma2="batch")
        model.baseline = baseline
        if baseline == "critic":
            set_critic(model, [c * v for c in SCALES])
        model.collect_round()
        measured[baseline] = model.learner_step().sigma2 * N_EPISODES  # variance of one episode's estimate
    for m, c in enumerate(SCALES):
        for key, exact in (("none", var_plain), ("critic", var_critic)):
            expected = c**2 * float(exact.sum())
            assert abs(measured[key][m] - expected) < 6 * np.sqrt(2 / N_EPISODES) * expected, (key, m)
        assert measured["critic"][m] < measured["none"][m]


def test_critics_and_policy_never_share_gradients() -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=60, seed=0,
                   baseline="critic")
    model.set_logger(Logger(folder=None, output_formats=[]))
    policy_ids = {id(p) for p in model.policy.parameters()}
    critic_ids = {id(p) for p in model.critics.parameters()}
    assert not policy_ids & critic_ids
    assert {id(p) for g in model.critics.optimizer.param_groups for p in g["params"]} == critic_ids
    assert not {id(p) for g in model.policy.optimizer.param_groups for p in g["params"]} & critic_ids
    assert model.n_params == sum(p.numel() for p in model.policy.parameters())  # θ excludes the critics
    theta = model.parameter_vector()
    critic_before = [p.detach().clone() for p in model.critics.parameters()]
    model.collect_round()
    alpha = model.set_round_learning_rate(1.0)
    step = model.learner_step()  # the learner fits its critic; θ does not move, no policy gradient is left
    assert th.equal(model.parameter_vector(), theta)
    assert all(p.grad is None for p in model.policy.parameters())
    assert any(not th.equal(a, b) for a, b in zip(critic_before, model.critics.parameters(), strict=True))
    critic_after = [p.detach().clone() for p in model.critics.parameters()]
    decision = model.rule.decide(step.fresh, model.lagged_gradients, alpha, step.sigma2, first_iteration=True)
    model.apply_uploads(Uploads(decision.uploaded, step.fresh - model.lagged_gradients, decision.innovation_sq,
                                decision.threshold, step.batch.mean_return), alpha)
    assert all(th.equal(a, b) for a, b in zip(critic_after, model.critics.parameters(), strict=True))
    assert not th.equal(model.parameter_vector(), theta)
    assert model.communication.bytes_per_upload == 4 * model.n_params  # uploads carry θ-sized vectors only


@pytest.mark.parametrize("model_class", [LAPG, DistPG])
def test_save_load_keeps_each_critic_and_its_optimizer(model_class, tmp_path) -> None:
    model = model_class("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=50, seed=0,
                        baseline="critic", critic_kwargs=dict(net_arch=[16], n_epochs=3))
    model.learn(50 * 2 * 3)
    model.save(tmp_path / "m.zip")
    loaded = model_class.load(tmp_path / "m.zip", env=make_vec_env("CartPole-v1", n_envs=2, seed=0))
    for a, b in zip(model.critics.state_dict().values(), loaded.critics.state_dict().values(), strict=True):
        assert th.equal(a, b)
    saved, restored = model.critics.optimizer.state_dict(), loaded.critics.optimizer.state_dict()
    assert saved["state"].keys() == restored["state"].keys() and len(saved["state"]) > 0
    for key in saved["state"]:
        assert all(th.equal(th.as_tensor(saved["state"][key][k]), th.as_tensor(restored["state"][key][k]))
                   for k in saved["state"][key])
    obs, steps = th.as_tensor(make_vec_env("CartPole-v1", n_envs=2, seed=5).reset())[None], th.tensor([[3, 7]])
    last = th.tensor([[-1.0, -1.0]])
    assert np.array_equal(model.critics.values(obs, steps, last), loaded.critics.values(obs, steps, last))
    assert loaded.critic_kwargs == model.critic_kwargs and loaded.critics.loss_feature


def test_critic_options_are_checked() -> None:
    with pytest.raises(ValueError, match="baseline='value' is invalid"):
        LAPG("MlpPolicy", "CartPole-v1", baseline="value")
    with pytest.raises(ValueError, match=r"critic_kwargs\['learning_rate'\]=-1 is invalid"):
        LAPG("MlpPolicy", "CartPole-v1", baseline="critic", critic_kwargs=dict(learning_rate=-1))
    with pytest.raises(ValueError, match="critic_kwargs has unknown keys"):
        LAPG("MlpPolicy", "CartPole-v1", baseline="critic", critic_kwargs=dict(lr=1e-3))
    for key in ("time_left", "loss_feature"):
        with pytest.raises(ValueError, match=rf"critic_kwargs\['{key}'\]='yes' is invalid: True or False"):
            LAPG("MlpPolicy", "CartPole-v1", baseline="critic", critic_kwargs={key: "yes"})
    assert N_STATES == 2


def test_multi_agent_critic_is_agent_m_on_its_own_view() -> None:
    """In the multi-agent setting learner m is agent m: V_m reads agent m's own observation, one member per agent,
    and regresses agent m's own loss."""
    from sb3_lapg.envs import cooperative_navigation_v0

    env = cooperative_navigation_v0.agent_vec_env(n_copies=4, N=3, max_cycles=10)
    model = LAPG("MultiAgentPolicy", env, n_steps=20, seed=0, baseline="critic")
    # agent m's view, the step's position in its episode (the time feature, scaled by max_cycles), and agent m's own
    # loss on the step into it with its flag (the loss feature)
    assert model.critics.n_learners == 3 and model.critics.net.in_features == env.observation_space.shape[0] + 3
    assert model.critic_horizon == 10
    model.collect_round()
    values = model._critic_values()
    obs = th.as_tensor(model.rollout_buffer.observations).reshape(-1, 3, env.observation_space.shape[0])
    steps = th.as_tensor(np.arange(20) % 10)[:, None, None].expand(20, 4, 3).reshape(-1, 3)
    rewards = model.rollout_buffer.rewards.reshape(20, 4, 3)  # (step, copy, agent)
    last = np.zeros_like(rewards)
    last[1:] = -rewards[:-1]
    last[10] = 0.0  # every copy's second episode starts at step 10
    direct = model.critics.values(obs, steps, th.as_tensor(last.reshape(-1, 3))).reshape(values.shape)
    assert np.array_equal(values, direct)
    step = model.learner_step()
    assert th.isfinite(step.fresh).all() and step.fresh.shape == (3, model.n_params)


def test_default_critic_is_unbiased_against_enumeration() -> None:
    """The default critic — V_m = H_γ(τ) f_m(s_τ, τ/T, ℓ_{τ−1}, 1{τ>0}): the time feature, the discounted time left
    H_γ(τ) and the loss received on the step into s_τ, followed by the leave-one-out mean of its residuals — is a
    baseline of the history before a_τ: the expected step equals the exact gradient, whatever the critic's weights.
    The exact mean with that history baseline is enumerated (it equals −∇J exactly); the tolerance comes from its
    exact variance (the residuals' leave-one-out mean over 3,999 other episodes changes it by O(1/N))."""
    gamma, lr = 0.9, 0.05
    model = tabular_model(DistPG, "gpomdp", lr)
    model.critic_kwargs = dict(net_arch=[], horizon=HORIZON)  # every other option at its default
    model.critic_horizon = None
    model._setup_model()
    critics = model.critics
    assert critics.time_feature and critics.time_left and critics.loss_feature and critics.leave_one_out
    with th.no_grad():
        model.policy.action_net.weight.copy_(WEIGHT)
        model.policy.action_net.bias.copy_(BIAS)
    layer = critics.net.layers[0]
    rng = np.random.default_rng(0)
    with th.no_grad():  # arbitrary weights of the state, time, loss and first-step features, per learner
        layer.weight.copy_(th.tensor(rng.normal(size=(len(SCALES), N_STATES + 3, 1)), dtype=th.float32))
        layer.bias.copy_(th.tensor(rng.normal(size=layer.bias.shape), dtype=th.float32))
        critics.scale.fill_(1.0)
    critics.n_epochs = 1
    critics.optimizer.param_groups[0]["lr"] = 0.0  # the critic stays as set (the fit may not move it)
    w, b = layer.weight.detach().double().numpy()[..., 0], layer.bias.detach().double().numpy().reshape(len(SCALES))
    left = (1 - gamma ** (HORIZON - np.arange(HORIZON))) / (1 - gamma)  # H_γ(τ), horizon T = HORIZON

    def history_baseline(m: int, c: float):
        """Learner m's baseline in the units of the unscaled loss (its own loss is c_m times it)."""
        def values(states, actions, rewards) -> np.ndarray:
            out = np.zeros(HORIZON)
            for t in range(HORIZON):
                later = float(t > 0)
                last = -c * R[states[t - 1], actions[t - 1]] * later  # learner m's loss on the step into s_t
                f = w[m, states[t]] + w[m, N_STATES] * t / HORIZON + w[m, N_STATES + 1] * last
                out[t] = left[t] * (f + w[m, N_STATES + 2] * later + b[m]) / c
            return out
        return values

    _, grad_J, _, _ = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, "gpomdp")
    variances = []
    for m, c in enumerate(SCALES):
        _, _, mean_m, var_m = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, "gpomdp",
                                                                 history_baseline(m, c))
        assert th.allclose(mean_m, -grad_J, atol=1e-10)
        variances.append(c**2 * var_m)
    # the history baseline is not a (τ, s) table: a table that ignores the loss feature gives another variance
    _, _, _, var_table = exact_return_and_estimator_moments(WEIGHT, BIAS, gamma, "gpomdp", np.zeros((HORIZON, 2)))
    assert not th.allclose(variances[0], var_table)
    model.set_logger(Logger(folder=None, output_formats=[]))
    before = model.parameter_vector().double()
    model.learn(len(SCALES) * HORIZON * N_EPISODES)
    step = model.parameter_vector().double() - before
    expected = lr * sum(SCALES) * grad_J
    std = lr * th.sqrt(sum(variances) / N_EPISODES)
    assert th.all((step - expected).abs() <= 5 * std + 1e-9), (step - expected, std)


def test_critic_parametrisation_time_left_and_loss_feature() -> None:
    """V_m = H_γ(τ) f_m(features) with the loss feature in units of the target scale; the options are recorded in
    ``critic_kwargs`` (saved with the model), and a model saved before they existed keeps its plain critic."""
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = DistPG("MlpPolicy", env, n_steps=40, gamma=0.95, seed=0, baseline="critic",
                   critic_kwargs=dict(net_arch=[]))
    critics = model.critics
    assert model.critic_kwargs == dict(net_arch=[], time_left=True, loss_feature=True)
    assert critics.horizon == 500 and critics.gamma == 0.95
    assert critics.net.in_features == 4 + 1 + 2  # observation, τ / T, ℓ_{τ−1} / scale, 1{τ > 0}
    obs = th.as_tensor(np.random.default_rng(1).normal(size=(3, 2, 4)), dtype=th.float32)
    steps, last = th.tensor([[0, 5], [499, 7], [12, 600]]), th.tensor([[9.0, -1.0], [-1.0, -2.0], [-1.0, -3.0]])
    critics.scale.copy_(th.tensor([2.0, 4.0]))
    layer = critics.net.layers[0]
    weight, bias = layer.weight.detach().double().numpy()[..., 0], layer.bias.detach().double().numpy().reshape(2)
    for r in range(3):
        for m in range(2):
            tau = int(steps[r, m])
            later = float(tau > 0)
            x = np.r_[obs[r, m].double().numpy(), tau / 500, float(last[r, m]) * later / [2.0, 4.0][m], later]
            h = (1 - 0.95 ** max(500 - tau, 1)) / 0.05  # at least one step left
            expected = h * (weight[m] @ x + bias[m]) * [2.0, 4.0][m]
            assert np.isclose(critics.values(obs, steps, last)[r, m], expected, rtol=1e-5), (r, m)
    with pytest.raises(ValueError, match="loss feature"):
        critics.values(obs, steps)
    model.critic_kwargs = dict(net_arch=[])  # as a model saved before the options existed is loaded
    model._setup_model()
    assert not model.critics.time_left and not model.critics.loss_feature
    assert model.critics.net.in_features == 4 + 1



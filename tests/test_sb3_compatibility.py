"""The four SB3 incompatibilities of issue 26, each against an independent computation or SB3 itself: the episode
horizon through any VecEnv, batch norm (and dropout) in the per-learner gradients, ``policy.save``/``load`` of
every policy class, and SB3's legacy ``[dict(pi=..., vf=...)]`` net_arch."""

import copy
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv, IdentityEnvBox, SimpleMultiObsEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize
from torch import nn

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.horizon import episode_horizon
from sb3_lapg.envs import cooperative_navigation_v0

# the short rollouts here are about layers and files, not about whole episodes
pytestmark = pytest.mark.filterwarnings("ignore:sub-env .* completed no episode",
                                        "ignore:.* steps belong to an episode")

# ------------------------------------------------------------------------------------- 1. the episode horizon
class CappedEnv(IdentityEnvBox):
    """No spec, a PettingZoo-style ``max_cycles``."""

    max_cycles = 23


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_spec_less_env_builds_with_the_critic(vec_env_cls) -> None:
    """The issue's repro: an env without a spec, Monitor-wrapped, behind SubprocVecEnv, with baseline='critic'.
    The horizon falls back to n_steps, the workers survive the lookup, and the model trains."""
    env = make_vec_env(lambda: IdentityEnv(2), n_envs=2, vec_env_cls=vec_env_cls)
    try:
        model = LAPG("MlpPolicy", env, n_steps=64, n_episodes=None, seed=0)
        assert model.critic_horizon == 64
        assert env.get_attr("render_mode") == [None, None]  # every worker still answers
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # IdentityEnv's 100-step episodes do not end in 64 steps
            model.learn(64 * 2 * 2)
        assert model.communication.n_iterations == 2
    finally:
        env.close()


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
@pytest.mark.parametrize(("make_env", "expected"), [
    (lambda: gym.make("CartPole-v1"), 500),  # the registration's spec
    (lambda: gym.wrappers.TimeLimit(IdentityEnvBox(), 37), 37),  # a TimeLimit added by hand: no spec
    (CappedEnv, 23),  # max_cycles, under Monitor
])
def test_horizon_found_through_the_wrapper_stack(vec_env_cls, make_env, expected) -> None:
    env = VecNormalize(make_vec_env(make_env, n_envs=2, vec_env_cls=vec_env_cls))
    try:
        assert episode_horizon(env, default=11) == expected
        assert env.get_attr("render_mode") == [None, None]
    finally:
        env.close()


def test_horizon_of_the_bundled_vec_envs() -> None:
    venv = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=10)
    assert episode_horizon(venv, default=11) == 10
    assert episode_horizon(None, default=11) == 11


# ------------------------------------------------------------------------------------- 2. batch norm, dropout
class BatchNormExtractor(BaseFeaturesExtractor):
    """A linear layer, batch norm (its input is the linear layer's output, computable by hand) and dropout."""

    def __init__(self, observation_space: gym.Space, dropout: float = 0.5) -> None:
        super().__init__(observation_space, 6)
        self.linear = nn.Linear(int(np.prod(observation_space.shape)), 6)
        self.batch_norm = nn.BatchNorm1d(6)
        self.dropout = nn.Dropout(dropout)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.dropout(self.batch_norm(self.linear(observations.flatten(1))))


def batch_norm_model(cls, env_id: str = "CartPole-v1", **kwargs):
    policy_kwargs = dict(net_arch=[8], features_extractor_class=BatchNormExtractor)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the dropout warning (tested below)
        return cls("MlpPolicy", make_vec_env(env_id, n_envs=3, seed=0), n_steps=40, n_episodes=None,
                   policy_kwargs=policy_kwargs,
                   seed=0, **kwargs)


def loop_gradients(policy, batch, training: bool = True) -> th.Tensor:
    """Every learner's ∇̂_m by plain autograd, one learner at a time; in training mode batch norm normalises by the
    learner's own rollout and dropout is off."""
    policy = copy.deepcopy(policy)
    policy.set_training_mode(training)
    if training:
        policy.features_extractor.dropout.eval()
    params = list(policy.parameters())
    rows = []
    for m in range(batch.weights.shape[0]):
        distribution = policy.get_distribution(batch.observations[m])
        loss = (batch.weights[m, 0] * distribution.log_prob(batch.actions[m])).sum() / float(batch.n_episodes[m])
        rows.append(th.cat([g.reshape(-1) for g in th.autograd.grad(loss, params)]))
    return th.stack(rows)


@pytest.mark.parametrize("cls", [LAPG, DistPG])
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_batch_norm_gradients_match_a_per_learner_loop(cls, env_id) -> None:
    model = batch_norm_model(cls, env_id)
    model.collect_round()
    model.set_round_learning_rate(1.0)  # training mode, as train() sets it
    policy = copy.deepcopy(model.policy)
    step = model.learner_step()
    expected = loop_gradients(policy, step.batch)
    assert th.allclose(step.fresh, expected, rtol=1e-4, atol=1e-6), (step.fresh - expected).abs().max()
    # the test can fail: the running statistics (evaluation mode) give other gradients
    eval_rows = loop_gradients(policy, step.batch, training=False)
    assert not th.allclose(step.fresh, eval_rows, rtol=1e-3, atol=1e-5)


def test_batch_norm_same_sample_reference_matches_the_loop() -> None:
    """LAPG's importance-weighted gradient at θ̂_m = θ^k is the ordinary gradient, batch norm included."""
    model = batch_norm_model(LAPG)
    model.collect_round()
    model.set_round_learning_rate(1.0)
    anchors = model.parameter_vector()[None].repeat(model.n_learners, 1)
    step = model.learner_step(anchors=anchors)
    assert th.allclose(step.reference, step.fresh, rtol=1e-4, atol=1e-6)


def test_running_statistics_move_once_per_iteration_by_the_whole_rollout(tmp_path) -> None:
    model = batch_norm_model(DistPG)
    model.set_logger(configure(str(tmp_path), ["csv"]))  # the entropy log runs too, and must not move them
    layer = model.policy.features_extractor.batch_norm
    mean0, var0 = layer.running_mean.clone(), layer.running_var.clone()
    model.collect_round()
    assert th.equal(layer.running_mean, mean0), "the rollout (evaluation mode) must not move them"
    obs = th.as_tensor(model.rollout_buffer.observations).reshape(-1, 4)
    with th.no_grad():
        x = model.policy.features_extractor.linear(obs)
    model.set_round_learning_rate(1.0)
    model.learner_step()
    momentum = layer.momentum
    assert th.allclose(layer.running_mean, (1 - momentum) * mean0 + momentum * x.mean(0), atol=1e-6)
    assert th.allclose(layer.running_var, (1 - momentum) * var0 + momentum * x.var(0, unbiased=True), atol=1e-5)
    assert int(layer.num_batches_tracked) == 1


def test_batch_norm_trains_and_predict_leaves_it_alone() -> None:
    model = batch_norm_model(LAPG)
    layer = model.policy.features_extractor.batch_norm
    mean0 = layer.running_mean.clone()
    model.learn(40 * 3 * 2)
    assert not th.allclose(layer.running_mean, mean0)
    mean1 = layer.running_mean.clone()
    obs = model.env.observation_space.sample()
    first, _ = model.predict(obs, deterministic=True)
    for _ in range(3):
        assert np.array_equal(model.predict(obs, deterministic=True)[0], first)
    assert th.equal(layer.running_mean, mean1)


def test_batch_norm_with_per_episode_gradients_is_refused() -> None:
    with pytest.raises(ValueError, match="sigma2='batch' is not supported with batch-norm layers"):
        batch_norm_model(LAPG, sigma2="batch")
    model = batch_norm_model(LAPG)  # set on a built model: refused too, and the rule keeps its value
    with pytest.raises(ValueError, match="sigma2='batch' is not supported with batch-norm layers"):
        model.sigma2 = "batch"
    assert model.sigma2 == model.rule.sigma2 == 0.0 and not model.rule.per_episode_gradients


def test_dropout_is_announced() -> None:
    with pytest.warns(UserWarning, match="dropout layers are off in the per-learner gradients"):
        LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8,
             policy_kwargs=dict(features_extractor_class=BatchNormExtractor))


# ------------------------------------------------------------------------------------ 3. policy save and load
POLICY_MODELS = {
    "MlpPolicy-Discrete": lambda: LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8, n_episodes=None, seed=0),
    "MlpPolicy-Box": lambda: DistPG("MlpPolicy", "Pendulum-v1", n_envs=2, n_steps=8, n_episodes=None, seed=0,
                                    policy_kwargs=dict(
        net_arch=[5], log_std_init=-0.5, optimizer_kwargs=dict(eps=1e-6))),
    "CnnPolicy": lambda: LAPG("CnnPolicy", FakeImageEnv(screen_height=36, screen_width=36, n_channels=1),
                              n_steps=8, seed=0),
    "MultiInputPolicy": lambda: DistPG("MultiInputPolicy", SimpleMultiObsEnv(random_start=False), n_steps=8,
                                       n_episodes=None, seed=0),
    "MultiAgentPolicy": lambda: LAPG("MultiAgentPolicy", cooperative_navigation_v0.agent_vec_env(n_copies=1, N=2),
                                     n_steps=8, seed=0, policy_kwargs=dict(net_arch=[7])),
}


@pytest.mark.parametrize("name", list(POLICY_MODELS))
def test_policy_save_load_round_trip(name, tmp_path) -> None:
    model = POLICY_MODELS[name]()
    model.learn(16 * model.n_envs)  # θ away from its initialisation
    model.policy.save(tmp_path / "policy.pkl")
    loaded = type(model.policy).load(tmp_path / "policy.pkl")
    assert type(loaded) is type(model.policy)
    assert loaded.state_dict().keys() == model.policy.state_dict().keys()
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.state_dict()[key], value), key
    saved = {k: v for k, v in model.policy._get_constructor_parameters().items() if k != "lr_schedule"}
    assert {k: v for k, v in loaded._get_constructor_parameters().items() if k != "lr_schedule"} == saved
    obs = model.env.reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.policy.predict(obs, deterministic=True)[0])


# --------------------------------------------------------------------------------------- 4. legacy net_arch
def sb3_warning(net_arch) -> str:
    with pytest.warns(UserWarning) as record:
        A2C("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=net_arch))
    return next(str(w.message) for w in record if "shared layers" in str(w.message))


@pytest.mark.parametrize("cls", [LAPG, DistPG])
def test_legacy_net_arch_is_accepted_with_sb3s_warning(cls) -> None:
    legacy = [dict(pi=[4], vf=[8])]
    with pytest.warns(UserWarning) as record:
        model = cls("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8, n_episodes=None,
                    policy_kwargs=dict(net_arch=legacy))
    assert sb3_warning(legacy) in [str(w.message) for w in record]
    assert model.policy.net_arch == [4]
    with pytest.warns(UserWarning, match="shared layers in the mlp_extractor are removed"):
        multi = cls("MultiAgentPolicy", cooperative_navigation_v0.agent_vec_env(n_copies=1, N=2), n_steps=8,
                    policy_kwargs=dict(net_arch=legacy))
    assert multi.policy.net_arch == [4]


def test_legacy_net_arch_of_two_dicts_is_refused() -> None:
    with pytest.warns(UserWarning), pytest.raises(ValueError, match=r"net_arch=.* the legacy form is a list of one"):
        LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8,
             policy_kwargs=dict(net_arch=[dict(pi=[4]), dict(pi=[5])]))

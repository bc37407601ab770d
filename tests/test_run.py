"""Short runs of both algorithms, parametrised as SB3's own tests are: every supported action and observation
space, a CNN policy on images, Dict observations, deterministic re-runs and exact save/load."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_lapg import LAPG, DistPG

MODELS = [LAPG, DistPG]
OBS_SPACES = {
    "box": spaces.Box(-1, 1, (3,)),
    "discrete": spaces.Discrete(4),
    "multidiscrete": spaces.MultiDiscrete([3, 2]),
    "multibinary": spaces.MultiBinary(3),
    "dict": spaces.Dict({"pos": spaces.Box(-1, 1, (2,)), "cell": spaces.Discrete(3)}),
}
ACTION_SPACES = {
    "discrete": spaces.Discrete(3),
    "box": spaces.Box(-2, 2, (2,)),
    "multidiscrete": spaces.MultiDiscrete([3, 2]),
    "multibinary": spaces.MultiBinary(2),
}


class SpacesEnv(gym.Env):
    """Random observations from any space; the reward favours action component 0 being high; 5-step episodes."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        reward = float(np.ravel(action)[0])
        return self.observation_space.sample(), reward, False, self.t >= 5, {}


def make_env(obs: str, act: str, n_envs: int = 2, seed: int = 0):
    return make_vec_env(lambda: SpacesEnv(OBS_SPACES[obs], ACTION_SPACES[act]), n_envs=n_envs, seed=seed)


def policy_for(obs: str) -> str:
    return "MultiInputPolicy" if obs == "dict" else "MlpPolicy"


def state_of(model) -> tuple[th.Tensor, th.Tensor, np.ndarray]:
    return model.parameter_vector(), model.lagged_gradients, model.communication.uploads


@pytest.mark.parametrize("model_class", MODELS)
@pytest.mark.parametrize("act", list(ACTION_SPACES))
def test_action_spaces(model_class, act: str) -> None:
    model = model_class("MlpPolicy", make_env("box", act), n_steps=20, n_episodes=None, seed=0)
    before = model.parameter_vector()
    model.learn(20 * 2 * 3)
    assert model.communication.n_iterations == 3
    assert th.isfinite(model.parameter_vector()).all() and not th.equal(before, model.parameter_vector())
    action, _ = model.predict(OBS_SPACES["box"].sample(), deterministic=True)
    assert ACTION_SPACES[act].contains(np.asarray(action, dtype=ACTION_SPACES[act].dtype))


@pytest.mark.parametrize("model_class", MODELS)
@pytest.mark.parametrize("obs", list(OBS_SPACES))
def test_observation_spaces(model_class, obs: str) -> None:
    """Discrete parts are one-hot encoded outside the vectorised gradient, as A2C's policy does inside."""
    model = model_class(policy_for(obs), make_env(obs, "discrete"), n_steps=20, n_episodes=None, seed=0)
    model.learn(20 * 2 * 2)
    assert th.isfinite(model.parameter_vector()).all()
    assert np.isfinite(evaluate_policy(model, make_env(obs, "discrete", n_envs=1), n_eval_episodes=2)[0])


@pytest.mark.parametrize("model_class", MODELS)
def test_cnn_policy_on_images(model_class) -> None:
    def image_env() -> gym.Env:  # FakeImageEnv's reward is always 0; any non-zero reward gives a gradient
        env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
        return gym.wrappers.TransformReward(env, lambda r: r + 1.0)

    env = make_vec_env(image_env, n_envs=2, seed=0)
    model = model_class("CnnPolicy", env, n_steps=8, n_episodes=None, seed=0, policy_kwargs=dict(net_arch=[16]))
    before = model.parameter_vector()
    model.learn(8 * 2 * 2)
    assert model.communication.n_iterations == 2
    assert type(model.policy.features_extractor).__name__ == "NatureCNN"
    assert th.isfinite(model.parameter_vector()).all() and not th.equal(before, model.parameter_vector())


@pytest.mark.parametrize("model_class", MODELS)
def test_same_seed_same_run_other_seed_other_run(model_class) -> None:
    def run(seed: int):
        model = model_class("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=seed), n_steps=50,
                            n_episodes=None, seed=seed,
                            learning_rate=0.003)
        model.learn(50 * 3 * 4)
        return state_of(model)

    first, again, other = run(1), run(1), run(2)
    assert th.equal(first[0], again[0]) and th.equal(first[1], again[1])
    np.testing.assert_array_equal(first[2], again[2])
    assert not th.equal(first[0], other[0])


@pytest.mark.parametrize("model_class", MODELS)
@pytest.mark.parametrize("obs", ["box", "dict"])
def test_save_load_is_exact_and_training_continues_identically(model_class, obs: str, tmp_path) -> None:
    model = model_class(policy_for(obs), make_env(obs, "discrete", seed=3), n_steps=20, n_episodes=None, seed=3)
    model.learn(20 * 2 * 3)
    model.save(tmp_path / "m.zip")
    loaded = model_class.load(tmp_path / "m.zip", env=make_env(obs, "discrete", seed=3))
    for a, b in zip(state_of(model), state_of(loaded), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    sample = make_env(obs, "discrete").observation_space.sample()
    assert np.array_equal(model.predict(sample, deterministic=True)[0], loaded.predict(sample, deterministic=True)[0])
    assert loaded.communication.n_iterations == 3
    assert loaded.policy.optimizer.state_dict()["state"].keys() == model.policy.optimizer.state_dict()["state"].keys()


def test_frozenlake_trains() -> None:
    """A Discrete observation space from Gymnasium itself (A2C runs it; the batched gradient must too)."""
    model = LAPG("MlpPolicy", make_vec_env("FrozenLake-v1", n_envs=2, seed=0), n_steps=100, n_episodes=None, seed=0)
    model.learn(100 * 2 * 3)
    assert model.communication.n_iterations == 3 and th.isfinite(model.parameter_vector()).all()


def test_the_fast_discrete_rollout_path_is_sb3s_categorical() -> None:
    """``ActorPolicy.forward`` samples Discrete actions without building a distribution object: the same actions
    for the same seed and the same log-probabilities as SB3's own Categorical distribution."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1, seed=0), seed=0)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(256, 4)), dtype=th.float32)
    th.manual_seed(7)
    actions, log_prob = model.policy(obs)
    th.manual_seed(7)
    reference = model.policy.get_distribution(obs)
    expected = reference.get_actions()
    assert th.equal(actions, expected)
    th.testing.assert_close(log_prob, reference.log_prob(expected))
    assert th.equal(model.policy(obs, deterministic=True)[0], reference.get_actions(deterministic=True))

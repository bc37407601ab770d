"""The algorithms behave as SB3 algorithms: predict, evaluate_policy, progress bar, TensorBoard, action spaces."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_lapg import LAPG, DistPG
from sb3_lapg.wrappers import make_learner_vec_env
from tests.tabular import TabularMDP


def test_check_env_on_test_envs() -> None:
    check_env(TabularMDP())


@pytest.mark.parametrize("cls", [LAPG, DistPG])
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1", "MountainCarContinuous-v0"])
def test_learn_predict_evaluate(cls, env_id) -> None:
    # Pendulum's losses are large (about 6 per step): the paper's stepsize 0.01 on an unnormalised sum diverges
    lr = 0.01 if env_id == "CartPole-v1" else 1e-4
    model = cls("MlpPolicy", env_id, n_envs=2, n_steps=50, n_episodes=None, learning_rate=lr, seed=0)
    model.learn(200)
    env = make_vec_env(env_id, n_envs=1, seed=1)
    mean, std = evaluate_policy(model, env, n_eval_episodes=2)
    assert np.isfinite(mean) and np.isfinite(std)
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert env.action_space.contains(np.asarray(action, dtype=env.action_space.dtype).reshape(env.action_space.shape))


def test_cartpole_learns() -> None:
    """PG must really learn: CartPole's episode length rises far above the random policy's (about 22)."""
    env = make_learner_vec_env("CartPole-v1", 2, seed=0, env_kwargs=dict(max_episode_steps=100))
    model = DistPG("MlpPolicy", env, n_steps=500, n_episodes=None, learning_rate=2.5e-3, baseline=True, seed=0,
                   policy_kwargs=dict(net_arch=[32, 32], optimizer_class=th.optim.SGD,
                                      optimizer_kwargs=dict(momentum=0.6)))
    model.learn(500 * 2 * 20)
    returns = model.communication.mean_returns
    assert returns[0] < 30
    assert np.mean(returns[-3:]) > 60, returns


def test_progress_bar_and_tensorboard(tmp_path) -> None:
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    model = LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=32, n_episodes=None, tensorboard_log=str(tmp_path),
                 seed=0)
    model.learn(128, progress_bar=True)
    assert list(tmp_path.glob("LAPG_1/events.out.tfevents.*"))


class DictObsEnv(gym.Env):
    """Dict observations, for MultiInputPolicy."""

    observation_space = gym.spaces.Dict(
        {"position": gym.spaces.Box(-1, 1, (2,)), "velocity": gym.spaces.Box(-1, 1, (2,))}
    )
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), float(action == 1), False, self.t >= 8, {}


@pytest.mark.parametrize("sigma2", [0.0, "batch"])
def test_multi_input_policy_on_dict_observations(sigma2) -> None:
    check_env(DictObsEnv())
    model = LAPG("MultiInputPolicy", make_vec_env(DictObsEnv, n_envs=2, seed=0), n_steps=16, n_episodes=None,
                 sigma2=sigma2, seed=0)
    model.learn(16 * 2 * 3)
    assert model.communication.n_iterations == 3
    action, _ = model.predict(DictObsEnv.observation_space.sample())
    assert DictObsEnv.action_space.contains(int(action))

"""The vmap-batched per-learner gradients equal one autograd backward per learner (the loop reference)."""

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.estimators import loop_gradients


def capture_batch(model):
    captured = {}
    original = model._learner_gradients

    def spy(batch):
        captured["params"] = {n: p.detach().clone() for n, p in model.policy.named_parameters()
                              if n in model._actor_names}
        captured["batch"] = batch
        captured["out"] = original(batch)
        return captured["out"]

    model._learner_gradients = spy
    return captured


def reference_log_prob(model):
    setting = model._setting

    class Wrapped(th.nn.Module):
        def __init__(self):
            super().__init__()
            self.policy = model.policy

        def forward(self, o, a):
            return setting.log_prob(self.policy, o, a)

    wrapped = Wrapped()
    return lambda theta, o, a: th.func.functional_call(wrapped, {f"policy.{k}": v for k, v in theta.items()}, (o, a))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_batched_equals_loop(env_id: str, estimator: str) -> None:
    model = DistPG("MlpPolicy", make_vec_env(env_id, n_envs=4, seed=0), n_steps=60, estimator=estimator, seed=0)
    captured = capture_batch(model)
    model.learn(60 * 4)
    batch = captured["batch"]
    loop = loop_gradients(reference_log_prob(model), captured["params"], batch.observations, batch.actions,
                          batch.weights)
    n_episodes = th.as_tensor(batch.n_episodes, dtype=loop.dtype)
    expected = loop[:, 0] / n_episodes[:, None]
    fresh, _ = captured["out"]
    assert th.allclose(fresh, expected, rtol=1e-4, atol=1e-6)
    assert expected.abs().max() > 0


class ToyMultiDiscrete(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (3,))
    action_space = gym.spaces.MultiDiscrete([3, 2])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), float(action[0] == 2) - 0.5 * action[1], False, self.t >= 5, {}


def test_batched_equals_loop_multidiscrete_with_episode_gradients() -> None:
    model = LAPG("MlpPolicy", make_vec_env(ToyMultiDiscrete, n_envs=3, seed=1), n_steps=25, sigma2="batch", seed=1)
    captured = capture_batch(model)
    model.learn(25 * 3)
    batch = captured["batch"]
    assert batch.weights.shape[1] == 5  # five 5-step episodes per learner
    loop = loop_gradients(reference_log_prob(model), captured["params"], batch.observations, batch.actions,
                          batch.weights)
    fresh, _ = captured["out"]
    assert th.allclose(fresh, loop.sum(1) / 5, rtol=1e-4, atol=1e-6)

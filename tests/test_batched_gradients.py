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
    assert batch.per_episode and batch.weights.shape[0] == 15  # one group per 5-step episode, 5 per learner
    loop = loop_gradients(reference_log_prob(model), captured["params"], batch.observations, batch.actions,
                          batch.weights)
    owner = th.as_tensor(batch.owner.reshape(-1))
    loop = loop.reshape(-1, loop.shape[-1])
    fresh, _ = captured["out"]
    for m in range(3):
        assert th.allclose(fresh[m], loop[owner == m].sum(0) / 5, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("setting", ["parallel", "multi_agent"])
def test_episode_layout_gives_the_same_learner_gradients(setting: str) -> None:
    """Per-episode groups (for σ²_m) and per-learner groups are two layouts of the same sums."""
    from sb3_lapg.envs import cooperative_navigation_v0

    def make(sigma2):
        if setting == "parallel":
            env, policy = make_vec_env("CartPole-v1", n_envs=3, seed=2), "MlpPolicy"
        else:
            env, policy = cooperative_navigation_v0.agent_vec_env(n_copies=3, N=2, max_cycles=7), "MultiAgentPolicy"
        model = LAPG(policy, env, n_steps=70, sigma2=sigma2, seed=2)
        captured = capture_batch(model)
        model.learn(model.n_steps * model.n_envs)  # same seed, same global RNG sequence: the same rollout
        return captured

    plain_out, episodic_out = make(0.0), make("batch")
    assert episodic_out["batch"].per_episode and not plain_out["batch"].per_episode
    assert th.allclose(plain_out["out"][0], episodic_out["out"][0], rtol=1e-4, atol=1e-4)
    assert (episodic_out["out"][1] > 0).all()

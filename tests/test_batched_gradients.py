"""The vmap-batched per-learner gradients equal one autograd backward per learner (the loop reference)."""

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG
from tests.reference import loop_gradients, one_round, raw_log_prob


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_batched_equals_loop(env_id: str, estimator: str) -> None:
    model = DistPG("MlpPolicy", make_vec_env(env_id, n_envs=4, seed=0), n_steps=60, n_episodes=None,
                   estimator=estimator, seed=0)
    params, step = one_round(model)
    batch = step.batch
    loop = loop_gradients(raw_log_prob(model), params, batch.observations, batch.actions, batch.weights)
    n_episodes = th.as_tensor(batch.n_episodes, dtype=loop.dtype)
    expected = loop[:, 0] / n_episodes[:, None]
    fresh = step.fresh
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
    model = LAPG("MlpPolicy", make_vec_env(ToyMultiDiscrete, n_envs=3, seed=1), n_steps=25, n_episodes=None,
                 sigma2="batch", seed=1)
    params, step = one_round(model)
    batch = step.batch
    assert batch.per_episode and batch.weights.shape[0] == 15  # one group per 5-step episode, 5 per learner
    loop = loop_gradients(raw_log_prob(model), params, batch.observations, batch.actions, batch.weights)
    owner = th.as_tensor(batch.owner.reshape(-1))
    loop = loop.reshape(-1, loop.shape[-1])
    fresh = step.fresh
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
        model = LAPG(policy, env, n_steps=120, n_episodes=None, sigma2=sigma2, seed=2)
        return one_round(model)[1]  # same seed, same global RNG sequence: the same rollout

    plain, episodic = make(0.0), make("batch")
    assert episodic.batch.per_episode and not plain.batch.per_episode
    assert th.allclose(plain.fresh, episodic.fresh, rtol=1e-4, atol=1e-4)
    assert (episodic.sigma2 > 0).all()

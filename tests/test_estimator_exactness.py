"""One DistPG iteration with plain SGD moves θ by α Σ_m c_m ∇J (the exact gradient, by enumeration)."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_lapg import DistPG
from sb3_lapg.wrappers import LearnerRewardScale
from tests.tabular import HORIZON, TabularMDP, exact_return_and_estimator_moments

SCALES = [1.0, 0.5]
N_EPISODES = 4000


@pytest.mark.parametrize("estimator", ["gpomdp", "reinforce"])
def test_one_iteration_equals_exact_gradient(estimator: str) -> None:
    gamma, lr = 0.9, 0.05
    env = LearnerRewardScale(DummyVecEnv([TabularMDP for _ in SCALES]), SCALES)
    model = DistPG(
        "MlpPolicy", env, learning_rate=lr, n_steps=HORIZON * N_EPISODES, gamma=gamma, estimator=estimator,
        policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0)), seed=3,
        n_episodes=N_EPISODES,  # episodes of exactly HORIZON steps, which the env does not announce
    )
    net = model.policy.action_net
    with th.no_grad():  # a non-uniform starting policy, so the gradient is not special
        net.weight.copy_(th.tensor([[0.4, -0.3], [-0.2, 0.5]]))
        net.bias.copy_(th.tensor([0.1, -0.1]))
    before = th.cat([net.weight.detach().reshape(-1), net.bias.detach()]).double()
    _, grad_J, mean_loss_grad, var_loss_grad = exact_return_and_estimator_moments(
        net.weight, net.bias, gamma, estimator
    )
    assert th.allclose(mean_loss_grad, -grad_J, atol=1e-10), "the enumerated estimator must be unbiased"

    model.learn(total_timesteps=len(SCALES) * HORIZON * N_EPISODES)

    after = th.cat([net.weight.detach().reshape(-1), net.bias.detach()]).double()
    expected = lr * sum(SCALES) * grad_J
    # Each learner's estimate is a mean of N i.i.d. episode estimates with the exact variance computed above.
    std = lr * np.sqrt(sum(c**2 for c in SCALES)) * th.sqrt(var_loss_grad / N_EPISODES)
    error = (after - before) - expected
    assert th.all(error.abs() <= 5 * std + 1e-9), (error, std)
    assert (expected.abs() > 10 * std).any(), "the test must be able to tell a sign or scale error"
    # the package's own step is far from an ascending (sign-flipped) or a halved update: the tolerance is tight
    assert (((after - before) + expected).abs() > 5 * std).any()
    assert (((after - before) - expected / 2).abs() > 5 * std).any()
    assert model.communication.total_uploads == len(SCALES)

# Ported from Stable-Baselines3 2.9.2, tests/test_run.py (MIT licence, see tests/sb3_compat/README.md).
# The algorithms are swapped for LAPG and DistPG, A2C/PPO-only keywords and off-policy-only tests dropped;
# every other change is marked "sb3-lapg:".
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO  # sb3-lapg: only in the skipped PPO-only tests, kept as SB3 wrote them
from stable_baselines3.common.noise import NormalActionNoise

from sb3_lapg import LAPG, DistPG
from tests.sb3_compat import differences

# sb3-lapg: the off-policy algorithms are not ported; their names stay, as no class, so that SB3's
# branches on them read for LAPG/DistPG as they read for A2C/PPO
DQN = SAC = TD3 = DDPG = None

normal_action_noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))


@pytest.mark.parametrize("model_class", [LAPG, DistPG])
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_a2c(env_id, model_class):
    model = model_class("MlpPolicy", env_id, seed=0, policy_kwargs=dict(net_arch=[16]), verbose=1, n_steps=64)
    model.learn(total_timesteps=64)


@pytest.mark.skip(reason=differences.PPO_A2C_OPTIONS)
@pytest.mark.parametrize("model_class", [LAPG, DistPG])
@pytest.mark.parametrize("normalize_advantage", [False, True])
def test_advantage_normalization(model_class, normalize_advantage):
    model = model_class("MlpPolicy", "CartPole-v1", n_steps=64, normalize_advantage=normalize_advantage)
    model.learn(64)


@pytest.mark.skip(reason=differences.CLIP_RANGE)
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
@pytest.mark.parametrize("clip_range_vf", [None, 0.2, -0.2])
def test_ppo(env_id, clip_range_vf):
    if clip_range_vf is not None and clip_range_vf < 0:
        # Should throw an error
        with pytest.raises(AssertionError):
            model = PPO(
                "MlpPolicy",
                env_id,
                seed=0,
                policy_kwargs=dict(net_arch=[16]),
                verbose=1,
                clip_range_vf=clip_range_vf,
            )
    else:
        model = PPO(
            "MlpPolicy",
            env_id,
            n_steps=512,
            seed=0,
            policy_kwargs=dict(net_arch=[16]),
            verbose=1,
            clip_range_vf=clip_range_vf,
            n_epochs=2,
        )
        model.learn(total_timesteps=1000)


@pytest.mark.skip(reason=differences.PPO_A2C_OPTIONS)
def test_ppo_warnings():
    """
    Test that PPO warns and errors correctly on
    problematic rollout buffer sizes,
    and recommend using CPU.
    """

    # Only 1 step: advantage normalization will return NaN
    with pytest.raises(AssertionError):
        PPO("MlpPolicy", "Pendulum-v1", n_steps=1)

    # batch_size of 1 is allowed when normalize_advantage=False
    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=1, batch_size=1, normalize_advantage=False)
    model.learn(4)

    # Truncated mini-batch
    # Batch size 1 yields NaN with normalized advantage because
    # torch.std(some_length_1_tensor) == NaN
    # advantage normalization is automatically deactivated
    # in that case
    with pytest.warns(UserWarning, match=r"there will be a truncated mini-batch of size 1"):
        model = PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=63, verbose=1)
        model.learn(64)

    loss = model.logger.name_to_value["train/loss"]
    assert loss > 0
    assert not np.isnan(loss)  # check not nan (since nan does not equal nan)

    with pytest.warns(UserWarning, match=r"You are trying to run PPO on the GPU"):
        model = PPO("MlpPolicy", "Pendulum-v1")
        # Pretend to be on the GPU
        model.device = th.device("cuda")
        model._maybe_recommend_cpu()

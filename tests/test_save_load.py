"""Save/load restores the lazy state: lagged gradients, θ-difference history, ledger and momentum."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG


def actor_vector(model) -> th.Tensor:
    return model.parameter_vector()


def test_resumed_run_continues_lazily(tmp_path) -> None:
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    # a threshold that is never met: after iteration 1 θ moves along the stored aggregate with momentum only,
    # so continuing is deterministic, and differs if the lagged gradients or the momentum buffer are lost
    model = LAPG("MlpPolicy", env, n_steps=40, n_episodes=None, sigma2=1e12, seed=0)
    model.learn(40 * 3 * 3)
    model.save(tmp_path / "lapg")
    loaded = LAPG.load(tmp_path / "lapg", env=make_vec_env("CartPole-v1", n_envs=3, seed=1))

    assert th.equal(loaded.lagged_gradients, model.lagged_gradients)
    assert np.array_equal(loaded.rule.step_history, model.rule.step_history)
    assert np.array_equal(loaded.communication.uploads, model.communication.uploads)
    assert loaded.communication.timesteps == model.communication.timesteps

    model.learn(40 * 3, reset_num_timesteps=False)
    loaded.learn(40 * 3, reset_num_timesteps=False)
    assert th.allclose(actor_vector(loaded), actor_vector(model), atol=1e-6)
    assert loaded.communication.n_iterations == 4
    assert loaded.communication.total_uploads == 3, "a resumed run must not force every learner to upload"


def test_step_history_is_restored(tmp_path) -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=30, n_episodes=None, D=4, seed=0)
    model.learn(30 * 2 * 3)
    assert (model.rule.step_history[:3] > 0).all()
    model.save(tmp_path / "m.zip")
    loaded = LAPG.load(tmp_path / "m.zip")
    assert loaded.D == 4 and loaded.xi == pytest.approx(0.25)
    np.testing.assert_allclose(loaded.rule.step_history, model.rule.step_history)


def test_distpg_round_trip(tmp_path) -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=30, n_episodes=None, seed=0)
    model.learn(120)
    model.save(tmp_path / "d")
    loaded = DistPG.load(tmp_path / "d")
    assert loaded.communication.total_uploads == 4
    obs = np.zeros((1, 4), dtype=np.float32)
    assert loaded.predict(obs, deterministic=True)[0] == model.predict(obs, deterministic=True)[0]

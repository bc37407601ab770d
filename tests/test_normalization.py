"""One behaviour on every entry point (the Python constructor, ``set_env``, ``learn`` and ``load``; ``sb3-lapg train``
and its configs; the RL Zoo shim; torchrun): running-statistics normalisation is refused in one line naming the
wrapper, the reason and what to do instead; a frozen ``VecNormalize`` (``training=False``) is accepted; frame
stacking (``VecFrameStack``, the ``frame_stack`` key) is accepted and trains, and configs stack as the Python API
does (the same observations)."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

from sb3_lapg import LAPG, DistPG
from sb3_lapg.config import ConfigError, load_experiment

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # short rollouts cut CartPole episodes

N_STEPS = 32


def cartpole(n_envs: int = 2, **kwargs) -> object:
    return make_vec_env("CartPole-v1", n_envs=n_envs, seed=0, **kwargs)


def assert_refusal(message: str, wrapper: str) -> None:
    assert "\n" not in message
    assert wrapper in message and "running statistics" in message
    assert "TransformObservation" in message and "training=False" in message


# ------------------------------------------------------------------------------------------------ Python API
@pytest.mark.parametrize("algo", [LAPG, DistPG])
@pytest.mark.parametrize("kwargs", [{}, {"norm_obs": False}, {"norm_reward": False}])
def test_the_constructor_refuses_running_statistics(algo, kwargs) -> None:
    with pytest.raises(ValueError) as error:
        algo("MlpPolicy", VecNormalize(cartpole(), **kwargs), n_steps=N_STEPS)
    assert_refusal(str(error.value), "VecNormalize(training=True")


@pytest.mark.parametrize("wrapper", [gym.wrappers.NormalizeObservation, gym.wrappers.NormalizeReward])
def test_gymnasium_running_normalisers_are_refused_and_frozen_ones_accepted(wrapper) -> None:
    with pytest.raises(ValueError) as error:
        LAPG("MlpPolicy", cartpole(wrapper_class=wrapper), n_steps=N_STEPS)
    assert_refusal(str(error.value), wrapper.__name__)
    with pytest.raises(ValueError, match=wrapper.__name__):  # a gym.Env, wrapped by SB3 into a DummyVecEnv
        LAPG("MlpPolicy", wrapper(gym.make("CartPole-v1")), n_steps=N_STEPS)

    def frozen(env: gym.Env) -> gym.Env:
        env = wrapper(env)
        env.update_running_mean = False
        return env

    LAPG("MlpPolicy", cartpole(wrapper_class=frozen), n_steps=N_STEPS, n_episodes=None).learn(2 * N_STEPS)


def test_a_frozen_vec_normalize_is_a_fixed_transform_and_trains(tmp_path: Path) -> None:
    fitted = VecNormalize(cartpole())
    fitted.reset()
    for _ in range(50):  # fit the statistics beforehand, as a user would (or VecNormalize.load)
        fitted.step(np.array([fitted.action_space.sample() for _ in range(2)]))
    fitted.training = False
    mean = fitted.obs_rms.mean.copy()
    model = LAPG("MlpPolicy", fitted, n_steps=N_STEPS, n_episodes=None, seed=0).learn(2 * 2 * N_STEPS)
    assert model.communication.n_iterations == 2
    np.testing.assert_array_equal(fitted.obs_rms.mean, mean)  # nothing moved during training
    # nothing to normalise: accepted even while "training"
    LAPG("MlpPolicy", VecNormalize(cartpole(), norm_obs=False, norm_reward=False), n_steps=N_STEPS)


def test_set_env_learn_and_load_refuse_running_statistics(tmp_path: Path) -> None:
    frozen = VecNormalize(cartpole(), training=False)
    model = LAPG("MlpPolicy", frozen, n_steps=N_STEPS, n_episodes=None, seed=0)
    with pytest.raises(ValueError) as error:
        model.set_env(VecNormalize(cartpole()))
    assert_refusal(str(error.value), "VecNormalize(training=True")
    frozen.training = True  # switched on after the constructor checked it
    with pytest.raises(ValueError, match="running statistics"):
        model.learn(2 * N_STEPS)
    assert model.communication.n_iterations == 0
    frozen.training = False
    model.learn(2 * 2 * N_STEPS)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="running statistics"):
        LAPG.load(tmp_path / "model.zip", env=VecNormalize(cartpole()))
    assert LAPG.load(tmp_path / "model.zip", env=frozen).communication.n_iterations == 2


@pytest.mark.parametrize("algo", [LAPG, DistPG])
def test_frame_stacking_trains_saves_and_loads(algo, tmp_path: Path) -> None:
    env = VecFrameStack(cartpole(), 3)
    model = algo("MlpPolicy", env, n_steps=N_STEPS, n_episodes=None, seed=0)
    assert model.observation_space.shape == (12,) and model.n_learners == 2
    model.learn(2 * 2 * N_STEPS)
    assert model.communication.n_iterations == 2
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=env)
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                  loaded.predict(obs, deterministic=True)[0])
    loaded.learn(2 * N_STEPS * 2, reset_num_timesteps=False)  # a resumed run goes on
    assert loaded.communication.n_iterations == 4


# ------------------------------------------------------------------------------------------------ configs
BASE = """\
CartPole-v1:
  n_envs: 2
  n_timesteps: 256
  n_steps: 32
  n_episodes: null
"""


def entry(tmp_path: Path, extra: str) -> str:
    path = tmp_path / "conf.yml"
    path.write_text(BASE + extra)
    return str(path)


def test_frame_stack_key_stacks_as_the_python_api_does(tmp_path: Path) -> None:
    exp = load_experiment(entry(tmp_path, "  frame_stack: 3\n"), "CartPole-v1", "lapg")
    assert exp.frame_stack == 3
    from_config = exp.make_env(seed=5)
    by_hand = VecFrameStack(make_vec_env("CartPole-v1", n_envs=2, seed=5), 3)
    np.testing.assert_array_equal(from_config.reset(), by_hand.reset())
    for _ in range(5):
        actions = np.array([1, 0])
        np.testing.assert_array_equal(from_config.step(actions)[0], by_hand.step(actions)[0])
    model = exp.make_model(from_config, seed=0)
    assert model.observation_space.shape == (12,)


@pytest.mark.parametrize("extra", [
    "  vec_env_wrapper: {stable_baselines3.common.vec_env.VecFrameStack: {n_stack: 2}}\n",
    "  env_wrapper: {gymnasium.wrappers.FrameStackObservation: {stack_size: 2}}\n",
    "  vec_env_wrapper: {stable_baselines3.common.vec_env.VecNormalize: {training: false}}\n",
])
def test_configs_accept_what_the_python_api_accepts(tmp_path: Path, extra: str) -> None:
    exp = load_experiment(entry(tmp_path, extra), "CartPole-v1", "lapg")
    env = exp.make_env(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exp.make_model(env, seed=0).learn(2 * 2 * N_STEPS)


@pytest.mark.parametrize(("extra", "wrapper"), [
    ("  normalize: true\n", "normalize (RL Zoo's VecNormalize"),
    ("  vec_env_wrapper: stable_baselines3.common.vec_env.VecNormalize\n", "VecNormalize(training=True"),
    ("  vec_env_wrapper: {stable_baselines3.common.vec_env.VecNormalize: {norm_obs: false}}\n",
     "VecNormalize(training=True, norm_obs=False, norm_reward=True)"),
    ("  env_wrapper: gymnasium.wrappers.NormalizeObservation\n", "gymnasium.wrappers.NormalizeObservation"),
])
def test_configs_refuse_what_the_python_api_refuses(tmp_path: Path, extra: str, wrapper: str) -> None:
    with pytest.raises(ConfigError) as error:
        load_experiment(entry(tmp_path, extra), "CartPole-v1", "lapg")
    assert_refusal(str(error.value), wrapper)
    assert ":6:" in str(error.value)  # the key's line


@pytest.mark.parametrize("value", [0, -1, 65, "two", 2.5, True])
def test_a_bad_frame_stack_is_one_line(tmp_path: Path, value) -> None:
    with pytest.raises(ConfigError, match=r":6: frame_stack=") as error:
        load_experiment(entry(tmp_path, f"  frame_stack: {value}\n"), "CartPole-v1", "lapg")
    assert "\n" not in str(error.value)


def test_train_with_frame_stack_writes_a_stacked_model(tmp_path: Path, capsys) -> None:
    from sb3_lapg.cli import main

    conf = entry(tmp_path, "")
    assert main(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path / "runs"),
                 "--log-every", "0", "-params", "frame_stack:2"]) == 0
    model = LAPG.load(next((tmp_path / "runs").rglob("model.zip")))
    assert model.observation_space.shape == (8,) and model.communication.n_iterations == 4
    capsys.readouterr()
    assert main(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path / "bad"),
                 "-params", "normalize:true"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert_refusal(err[0], "normalize")


# ------------------------------------------------------------------------------------------------ RL Zoo shim
def test_the_zoo_shim_stacks_and_refuses_as_train_does(tmp_path: Path, capsys) -> None:
    pytest.importorskip("rl_zoo3")
    from sb3_lapg.zoo.__main__ import cli

    base = ["train", "--algo", "lapg", "--env", "CartPole-v1", "-n", "128", "-f", str(tmp_path)]
    assert cli([*base, "-params", "frame_stack:2", "n_steps:32"]) == 0
    model = LAPG.load(next(tmp_path.rglob("CartPole-v1.zip")))
    assert model.observation_space.shape == (8,)
    capsys.readouterr()
    assert cli([*base, "-params", "normalize:True"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert_refusal(err[0], "normalize")


# ------------------------------------------------------------------------------------------------ torchrun
def test_torchrun_stacks_each_learners_env_and_refuses_normalize(tmp_path: Path, capsys) -> None:
    from sb3_lapg.torchrun import build_config, simulate
    from sb3_lapg.torchrun.cli import main

    config = build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=2 * N_STEPS * 3, seed=0,
                          conf_file=None, config_name=None, params=[f"n_steps:{N_STEPS}", "n_episodes:null",
                                                                    "frame_stack:3"], logdir=str(tmp_path / "run"))
    assert config.frame_stack == 3
    result = simulate(config)
    assert result.controller.model.observation_space.shape == (12,)
    assert all(learner.env.observation_space.shape == (12,) for learner in result.learners)
    assert result.controller.ledger.n_iterations == 3
    # the checkpoint is the train model's kind: LAPG.load opens it, stacked
    assert LAPG.load(tmp_path / "run" / "checkpoint.zip").observation_space.shape == (12,)
    # a resume must keep the frame stacking: another one is another run (its observation space differs; the
    # fingerprint holds frame_stack too)
    assert result.controller.model.run_fingerprint["frame_stack"] == "3"
    resumed = build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=2 * N_STEPS * 3, seed=0,
                           conf_file=None, config_name=None, params=[f"n_steps:{N_STEPS}", "n_episodes:null"],
                           logdir=str(tmp_path / "run"), resume=True)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        simulate(resumed)
    capsys.readouterr()
    assert main(["--simulate", "--algo", "lapg", "--env", "CartPole-v1", "-n", "64", "--n-learners", "2", "-f",
                 str(tmp_path / "bad"), "-params", "normalize:true"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert_refusal(err[0], "normalize")

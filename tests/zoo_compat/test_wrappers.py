"""Port of RL Zoo 2.9.2's tests/test_wrappers.py (MIT, see README.md): RL Zoo's wrappers named in an entry, checked
by the shim's validator for lapg and distpg, built by RL Zoo's ``get_wrapper_class``, then trained on.

RL Zoo's tests use Ant-v4 (MuJoCo, not a dependency here): Pendulum-v1 has the same kind of spaces (Box
observations and actions), which is what these wrappers need."""

import gymnasium as gym
import numpy as np
import pytest
import yaml

from tests.zoo_compat._zoo import ALGOS, DOCS, _assert_eq, zoo

pytest.importorskip("rl_zoo3")
import rl_zoo3.import_envs  # noqa: E402, F401
import rl_zoo3.wrappers  # noqa: E402
from rl_zoo3.utils import SimpleLinearSchedule, get_wrapper_class, linear_schedule  # noqa: E402
from rl_zoo3.wrappers import ActionNoiseWrapper, DelayedRewardWrapper, HistoryWrapper  # noqa: E402
from sb3_contrib.common.wrappers import TimeFeatureWrapper  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.env_util import DummyVecEnv  # noqa: E402

from sb3_lapg.config import ALGOS as CLASSES  # noqa: E402
from sb3_lapg.config import ConfigError, ConfigFile, build_experiment  # noqa: E402

ENV_ID = "Pendulum-v1"


def checked(algo, hyperparams):
    """``hyperparams`` as an entry of a config file, through the validator ``python -m sb3_lapg.zoo`` applies."""
    build_experiment(ConfigFile("wrappers.yml", {ENV_ID: {"policy": "MlpPolicy", **hyperparams}}, {}), ENV_ID, algo)
    return hyperparams


def test_wrappers():
    env = gym.make(ENV_ID)
    env = DelayedRewardWrapper(env)
    env = ActionNoiseWrapper(env)
    env = HistoryWrapper(env)
    env = TimeFeatureWrapper(env)
    check_env(env)


@pytest.mark.parametrize("algo", ALGOS)
def test_wrappers_from_the_command_line(tmp_path, algo):
    # test_wrappers' chain, as RL Zoo builds it from an entry's env_wrapper, trained on
    chain = ("[{'rl_zoo3.wrappers.DelayedRewardWrapper': {'delay': 2}}, 'rl_zoo3.wrappers.ActionNoiseWrapper', "
             "{'rl_zoo3.wrappers.HistoryWrapper': {'horizon': 2}}, 'rl_zoo3.wrappers.TimeFeatureWrapper']")
    cmd = (f"-n 100 --algo {algo} --env {ENV_ID} --log-folder {tmp_path} -params n_envs:1 n_steps:100 "
           f"env_wrapper:\"{chain}\"")
    _assert_eq(zoo("train", cmd), 0)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    "env_wrapper",
    [
        None,
        {"rl_zoo3.wrappers.HistoryWrapper": dict(horizon=2)},
        [{"rl_zoo3.wrappers.HistoryWrapper": dict(horizon=3)}, "rl_zoo3.wrappers.TimeFeatureWrapper"],
        [{rl_zoo3.wrappers.HistoryWrapper: dict(horizon=3)}, "rl_zoo3.wrappers.TimeFeatureWrapper"],
    ],
)
def test_get_wrapper(env_wrapper, algo):
    env = gym.make(ENV_ID)
    hyperparams = {"env_wrapper": env_wrapper}
    if isinstance(env_wrapper, list) and not isinstance(next(iter(env_wrapper[0])), str):
        with pytest.raises(ConfigError, match="is not a dotted path"):
            checked(algo, hyperparams)
        pytest.skip(f"documented refusal (verified): {DOCS}: wrappers are dotted paths, not classes")
    wrapper_class = get_wrapper_class(checked(algo, hyperparams))
    if env_wrapper is not None:
        env = wrapper_class(env)
    check_env(env)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    "vec_env_wrapper",
    [
        None,
        {"stable_baselines3.common.vec_env.VecFrameStack": dict(n_stack=2)},
        [{"stable_baselines3.common.vec_env.VecFrameStack": dict(n_stack=3)},
         "stable_baselines3.common.vec_env.VecMonitor"],
        "stable_baselines3.common.vec_env.VecMonitor",
    ],
)
def test_get_vec_env_wrapper(vec_env_wrapper, algo):
    env = gym.make(ENV_ID)
    env = DummyVecEnv([lambda: env])
    hyperparams = {"vec_env_wrapper": vec_env_wrapper}
    wrapper_class = get_wrapper_class(checked(algo, hyperparams), "vec_env_wrapper")
    if wrapper_class is not None:
        env = wrapper_class(env)
    CLASSES[algo]("MlpPolicy", env, n_steps=16).learn(16)


def test_linear_schedule():
    schedule = linear_schedule(100)
    assert isinstance(schedule, SimpleLinearSchedule)
    assert np.allclose(schedule(1.0), 100.0)
    assert np.allclose(schedule(0.5), 50.0)
    assert np.allclose(schedule(0.0), 0.0)


@pytest.mark.parametrize("algo", ALGOS)
def test_linear_schedule_in_an_entry(algo):
    # RL Zoo's "lin_<x>" learning rate, as the shim's validator reads it
    config = ConfigFile("lin.yml", yaml.safe_load(f"{ENV_ID}:\n  learning_rate: lin_100\n"), {})
    schedule = build_experiment(config, ENV_ID, algo).hyperparams["learning_rate"]
    assert np.allclose([schedule(1.0), schedule(0.5), schedule(0.0)], [100.0, 50.0, 0.0])

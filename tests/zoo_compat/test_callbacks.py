"""Port of RL Zoo 2.9.2's tests/test_callbacks.py (MIT, see README.md): callbacks named in an entry, checked by
the shim's validator for lapg and distpg, then built by RL Zoo's ``get_callback_list``."""

import pytest
import stable_baselines3 as sb3
import yaml

from tests.zoo_compat._zoo import ALGOS, _assert_eq, refused, zoo

pytest.importorskip("rl_zoo3")
from rl_zoo3.utils import get_callback_list  # noqa: E402

from sb3_lapg.config import ConfigError, ConfigFile, build_experiment  # noqa: E402

REFUSED = "rl_zoo3.callbacks.* are refused (callbacks name classes under sb3_lapg, SB3 or Gymnasium)"


@pytest.mark.parametrize("algo", ALGOS)
def test_raw_stat_callback(tmp_path, algo):
    refused("train", f"-n 200 --algo {algo} --env CartPole-v1 --log-folder {tmp_path} --tensorboard-log {tmp_path} "
            "-params callback:\"'rl_zoo3.callbacks.RawStatisticsCallback'\"", "is outside the allowed packages",
            REFUSED)


@pytest.mark.parametrize("algo", ALGOS)
def test_callback_from_the_command_line(tmp_path, algo):
    # test_raw_stat_callback with a callback the shim accepts
    cmd = (
        f"-n 200 --algo {algo} --env CartPole-v1 --log-folder {tmp_path} --tensorboard-log {tmp_path} -params "
        "n_steps:100 callback:\"[{'stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes': "
        "{'max_episodes': 3}}]\""
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


def checked(algo, hyperparams):
    """``hyperparams`` as an entry of a YAML file, through the validator ``python -m sb3_lapg.zoo`` applies."""
    text = yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy", "n_timesteps": 100, **hyperparams}})
    config = ConfigFile("callbacks.yml", yaml.safe_load(text), {})
    build_experiment(config, "CartPole-v1", algo)
    return hyperparams


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    "callback",
    [
        None,
        "rl_zoo3.callbacks.RawStatisticsCallback",
        [
            {"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": dict(max_episodes=3)},
            "rl_zoo3.callbacks.RawStatisticsCallback",
        ],
        [
            {"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": dict(max_episodes=3)},
            "sb3_lapg.callbacks.CommunicationCallback",
        ],
        [sb3.common.callbacks.StopTrainingOnMaxEpisodes(3)],
    ],
)
def test_get_callback(callback, algo):
    hyperparams = {"callback": callback}
    if isinstance(callback, list) and not isinstance(callback[0], dict):
        with pytest.raises(ConfigError, match="is not a dotted path"):
            build_experiment(ConfigFile("callbacks.py", {"CartPole-v1": {"policy": "MlpPolicy", **hyperparams}}, {}),
                             "CartPole-v1", algo)
        pytest.skip("documented refusal (verified): docs/zoo.md, 'What RL Zoo does that the shim does not': "
                    "callbacks are dotted paths, not objects")
    if "rl_zoo3.callbacks.RawStatisticsCallback" in str(callback):
        with pytest.raises(ConfigError, match="is outside the allowed packages"):
            checked(algo, hyperparams)
        pytest.skip(f"documented refusal (verified): docs/zoo.md, 'What RL Zoo does that the shim does not': {REFUSED}")
    callback_list = get_callback_list(checked(algo, hyperparams))
    if callback is None:
        assert len(callback_list) == 0
    elif isinstance(callback, str):
        assert len(callback_list) == 1
    else:
        assert len(callback_list) == len(callback)

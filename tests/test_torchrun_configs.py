"""sb3_lapg.torchrun takes what ``sb3-lapg train`` takes: the packaged configs (their learner_reward_scales wrapper
becomes the runner's reward_scales), experiment names and ``-params``; what it cannot honour is refused in one line
naming the key and why."""

from __future__ import annotations

import pytest
import yaml

from sb3_lapg.config import load_experiment
from sb3_lapg.resources import packaged_config
from sb3_lapg.torchrun.config import REWARD_SCALES_WRAPPER, ConfigError, build_config


def entries(algo: str) -> dict:
    with open(packaged_config(algo)) as file:
        return yaml.safe_load(file)


CASES = [(algo, name) for algo in ("lapg", "distpg") for name in entries(algo)]


@pytest.mark.parametrize("algo, name", CASES)
def test_every_packaged_entry_runs_or_is_refused_in_one_line(algo: str, name: str) -> None:
    entry = entries(algo)[name]
    n_learners = entry.get("n_envs", 5)
    # an experiment name is found in the packaged file without -conf; a Gymnasium id needs -conf (without it the
    # runner uses the algorithm's defaults, as documented in docs/distributed.md)
    conf = packaged_config(algo) if "env_id" not in entry else None
    kwargs = dict(algo=algo, env_id=name, n_learners=n_learners, n_timesteps=None, seed=0, conf_file=conf,
                  config_name=None)
    multi_agent = "agent_learners" in str(entry.get("vec_env_wrapper")) or entry.get("policy") == "MultiAgentPolicy"
    if multi_agent:
        with pytest.raises(ConfigError) as error:
            build_config(**kwargs)
        message = str(error.value)
        assert "\n" not in message and "agent_learners" in message and "multi-agent setting" in message
        return
    config = build_config(**kwargs)
    core = load_experiment(packaged_config(algo), name, algo)  # what sb3-lapg train reads from the same entry
    assert config.env_id == core.env_id and config.n_learners == n_learners
    assert config.hyperparams == core.hyperparams and config.env_kwargs == core.env_kwargs
    assert config.n_timesteps == core.n_timesteps
    wrapper = entry.get("vec_env_wrapper")
    expected = wrapper[0][REWARD_SCALES_WRAPPER]["reward_scales"] if wrapper else None
    assert config.reward_scales == expected


def test_the_parallel_entries_all_run() -> None:
    runnable = [(a, n) for a, n in CASES if "agent_learners" not in str(entries(a)[n].get("vec_env_wrapper"))]
    assert len(runnable) >= 18  # 9 per algorithm: the parallel Cooperative Navigation ones, CartPole, Pendulum, ...


def test_experiment_names_and_params_as_train_takes_them(tmp_path) -> None:
    config = build_config(algo="lapg", env_id="coopnav-parallel-M2", n_learners=2, n_timesteps=4000, seed=1,
                          conf_file=None, config_name=None, params=["n_steps:100", "learning_rate:0.001"])
    assert config.env_id == "sb3_lapg/CooperativeNavigation-v0" and config.env_kwargs["N"] == 2
    assert config.hyperparams["n_steps"] == 100 and config.hyperparams["learning_rate"] == 0.001
    assert config.reward_scales == [1.0, 0.2]
    with pytest.raises(ConfigError, match="n_envs=2 in the config but the run has M=3 learners"):
        build_config(algo="lapg", env_id="coopnav-parallel-M2", n_learners=3, n_timesteps=4000, seed=1,
                     conf_file=None, config_name=None)
    with pytest.raises(ConfigError, match="--env 'nope' is neither a registered Gymnasium env id nor an entry"):
        build_config(algo="lapg", env_id="nope", n_learners=2, n_timesteps=10, seed=0, conf_file=None,
                     config_name=None)


def test_another_wrapper_or_both_scales_are_refused_by_name(tmp_path) -> None:
    conf = tmp_path / "c.yml"
    conf.write_text("CartPole-v1:\n  vec_env_wrapper: stable_baselines3.common.vec_env.VecMonitor\n")
    with pytest.raises(ConfigError, match="vec_env_wrapper 'stable_baselines3.common.vec_env.vec_monitor.VecMonitor'"
                                          " cannot be honoured by the distributed runner"):
        build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=10, seed=0, conf_file=str(conf),
                     config_name=None)
    conf.write_text("CartPole-v1:\n  reward_scales: [1.0, 0.5]\n  vec_env_wrapper:\n"
                    f"    - {REWARD_SCALES_WRAPPER}:\n        reward_scales: [1.0, 0.5]\n")
    with pytest.raises(ConfigError, match="reward_scales and vec_env_wrapper .* both set"):
        build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=10, seed=0, conf_file=str(conf),
                     config_name=None)

"""Port of RL Zoo 2.9.2's tests/test_train.py (MIT, see README.md): RL Zoo's train through ``python -m
sb3_lapg.zoo train``, over lapg and distpg."""

import os

import pytest

from tests.zoo_compat._zoo import ALGOS, DATA, _assert_eq, other_algorithms, refused, zoo

N_STEPS = 100

ENV_IDS = ("CartPole-v1", "Pendulum-v1")  # RL Zoo trains CartPole with ppo/a2c/dqn and Pendulum with sac/td3/ddpg

experiments = {f"{algo}-{env_id}": (algo, env_id) for algo in ALGOS for env_id in ENV_IDS}
# Test for vecnormalize and frame-stack
experiments.update({f"{algo}-BipedalWalkerHardcore-v3": (algo, "BipedalWalkerHardcore-v3") for algo in ALGOS})


@pytest.mark.parametrize("experiment", experiments.keys())
def test_train(tmp_path, experiment):
    algo, env_id = experiments[experiment]
    if env_id == "BipedalWalkerHardcore-v3":
        # RL Zoo's entry for it normalizes and frame-stacks; the packaged configs have no such entry. Frame
        # stacking trains (RL Zoo's own VecFrameStack, as sb3-lapg train applies it); normalize is refused
        stacked = f"-n {N_STEPS} --algo {algo} --env CartPole-v1 --log-folder {tmp_path} -params frame_stack:2"
        _assert_eq(zoo("train", stacked), 0)
        refused("train", f"-n {N_STEPS} --algo {algo} --env CartPole-v1 --log-folder {tmp_path} "
                "-params normalize:True frame_stack:2", "normalize (RL Zoo's VecNormalize with running statistics) "
                "is refused", "normalize (running statistics) is refused")

    cmd = f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ["lapg", pytest.param("distpg", marks=pytest.mark.zoo_slow)])
def test_continue_training(tmp_path, algo):
    # RL Zoo continues a2c from its rl-trained-agents/ (not in the sdist): here the agent is trained first
    env_id = "CartPole-v1"
    return_code = zoo("train", f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path / 'first'}")
    _assert_eq(return_code, 0)

    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
        f"-i {tmp_path}/first/{algo}/{env_id}_1/{env_id}.zip"
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)
    assert os.path.isfile(os.path.join(tmp_path, f"{algo}/{env_id}_1/{env_id}.zip"))


@pytest.mark.parametrize("algo", ALGOS)
def test_env_kwargs_and_eval_env_kwargs(tmp_path, algo):
    # the part of RL Zoo's test_save_load_replay_buffer that is not about replay buffers
    env_id = "Pendulum-v1"
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
        "-params n_envs:1 n_steps:100 --env-kwargs g:8.0 --eval-env-kwargs g:5.0 --eval-freq 100 --eval-episodes 1 "
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)

    saved_model = os.path.join(tmp_path, f"{algo}/{env_id}_1/{env_id}.zip")
    assert os.path.isfile(saved_model)
    cmd += f"-i {saved_model}"
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


def test_save_load_replay_buffer(tmp_path):
    other_algorithms("replay buffers (--save-replay-buffer) are off-policy algorithms'; LAPG/DistPG keep none")


@pytest.mark.parametrize("algo", ALGOS)
def test_parallel_train(tmp_path, algo):
    refused("train", f"-n 1000 --algo {algo} --env Pendulum-v1 --log-folder {tmp_path} "
            "-params callback:\"'rl_zoo3.callbacks.ParallelTrainCallback'\"", "is outside the allowed packages",
            "rl_zoo3.callbacks.* are refused (ParallelTrainCallback is for off-policy algorithms)")


@pytest.mark.parametrize("algo", ALGOS)
def test_custom_yaml(tmp_path, algo):
    other = {"lapg": "distpg", "distpg": "lapg"}[algo]
    entry = "CartPole-v1" if algo == "lapg" else "Pendulum-v1"  # lapg's CartPole entry has D/xi, which DistPG lacks
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {entry} --log-folder {tmp_path} "
        # Use the other algorithm's hyperparams (RL Zoo: A2C's for ppo)
        f"-conf zoo_configs/{other}.yml "
        "-params n_envs:2 n_steps:50 "
    )
    if algo == "distpg":
        # lapg's Pendulum entry has LAPG-only keys: refused by name, as sb3-lapg train refuses them
        return_code = zoo("train", cmd)
        _assert_eq(return_code, 2)
        cmd = cmd.replace("zoo_configs/lapg.yml", "zoo_configs/distpg.yml")
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ALGOS)
def test_custom_policy_path(tmp_path, algo):
    # the last flag of RL Zoo's test_custom_yaml
    refused("train", f"-n {N_STEPS} --algo {algo} --env CartPole-v1 --log-folder {tmp_path} "
            "-params policy:\"'stable_baselines3.ppo.MlpPolicy'\"", "policy=",
            "a policy is one of the algorithm's aliases, not a dotted path")


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("config_file", ["tests.zoo_compat.data.python.config_example",
                                         "tests/zoo_compat/data/python/config_example.py"])
def test_python_config_file(tmp_path, config_file, algo):
    # Use the example python config file for training
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env MountainCarContinuous-v0 --log-folder {tmp_path} "
        f"-conf {config_file} "
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ALGOS)
def test_default_hyperparameters(tmp_path, algo):
    # Test that 'default' hyperparameters are used when env-specific ones are missing.
    # Create a custom config file with a 'default' entry but no specific env entry.
    config_content = """
default:
  policy: 'MlpPolicy'
  n_timesteps: 200
  n_steps: 32
"""
    config_path = tmp_path / "default_hyperparams.yml"
    config_path.write_text(config_content)

    cmd = f"-n {N_STEPS} --algo {algo} --env CartPole-v1 --log-folder {tmp_path} -conf {config_path} "
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)

    missing_default_config_content = """
CartPole-v1:
  policy: 'MlpPolicy'
  n_timesteps: 200
"""
    missing_default_config_path = tmp_path / "missing_default_hyperparams.yml"
    missing_default_config_path.write_text(missing_default_config_content)

    cmd = (
        f"-n {N_STEPS} --algo {algo} --env Pendulum-v1 --log-folder {tmp_path} "
        f"-conf {missing_default_config_path} "
    )
    return_code = zoo("train", cmd, process=True)  # RL Zoo's status for a missing entry, from a real process
    _assert_eq(return_code, 1)


@pytest.mark.parametrize("algo", [pytest.param("lapg", marks=pytest.mark.zoo_slow), "distpg"])
def test_gym_packages(tmp_path, algo):
    # Update python path so the test_env package is found
    env_variables = os.environ.copy()
    python_path = env_variables.get("PYTHONPATH", "") + ":" + os.path.join(DATA, "dummy_env")
    env_variables["PYTHONPATH"] = python_path

    # Test gym packages
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env TestEnv-v0 --log-folder {tmp_path} "
        f"--gym-packages test_env --conf-file test_env.config "
    )
    return_code = zoo("train", cmd, env=env_variables)
    _assert_eq(return_code, 0)

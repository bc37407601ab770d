"""RL Baselines3 Zoo trains lapg/distpg through its own train(); the models load with LAPG.load / DistPG.load."""

from __future__ import annotations

import glob
import os

import numpy as np
import pytest
import yaml

from sb3_lapg import LAPG, DistPG
from sb3_lapg.envs import COOPERATIVE_NAVIGATION_ID, cooperative_navigation_v0
from sb3_lapg.zoo.__main__ import cli
from sb3_lapg.zoo.train import translate_argv
from sb3_lapg.zoo.wrappers import agent_learners, learner_reward_scales

pytest.importorskip("rl_zoo3")

CONF = os.path.join(os.path.dirname(__file__), "..", "zoo_configs")


def zoo_train(tmp_path, algo: str, env: str, n: int, *extra: str) -> str:
    assert cli(["train", "--algo", algo, "--env", env, "-conf", f"{CONF}/{algo}.yml", "-n", str(n),
                "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "3", *extra]) == 0
    (path,) = [p for p in glob.glob(os.path.join(str(tmp_path), algo, "*_1", "*.zip")) if "best_model" not in p]
    return path


def test_experiment_entry_is_handed_to_rl_zoo_keyed_by_its_env_id(tmp_path) -> None:
    argv = translate_argv(["--algo", "lapg", "--env", "coopnav-parallel-M2", "-conf", f"{CONF}/lapg.yml",
                           "-f", str(tmp_path)])
    assert argv[argv.index("--env") + 1] == COOPERATIVE_NAVIGATION_ID
    i = argv.index("--eval-env-kwargs")  # RL Zoo would otherwise evaluate on the default world
    assert argv[i + 1 : i + 4] == ["N:2", "reward:'lapg'", "max_cycles:20"]
    copy = argv[argv.index("-conf") + 1]
    assert copy == os.path.join(str(tmp_path), "lapg", "zoo_configs", "coopnav-parallel-M2.yml")
    with open(copy) as file:
        data = yaml.safe_load(file)
    with open(f"{CONF}/lapg.yml") as file:
        original = yaml.safe_load(file)["coopnav-parallel-M2"]
    original.pop("env_id")
    assert data == {COOPERATIVE_NAVIGATION_ID: original}
    # entries keyed by a Gymnasium id are passed through unchanged
    plain = ["--algo", "lapg", "--env", "Pendulum-v1", "--conf-file", f"{CONF}/lapg.yml"]
    assert translate_argv(plain) == plain


def test_rl_zoo_trains_lapg_parallel_and_the_model_loads(tmp_path) -> None:
    path = zoo_train(tmp_path, "lapg", "coopnav-parallel-M2", 800, "--eval-freq", "400", "--eval-episodes", "2")
    model = LAPG.load(path)
    assert model.n_learners == 2 and model.layout.setting == "parallel"
    assert model.communication.n_iterations == 2 and model.communication.uploads[0].all()
    assert model.lr_schedule(1.0) == pytest.approx(0.003) and model.baseline is True  # RL Zoo: ConstantSchedule
    assert [m.out_features for m in model.policy.mlp_extractor.policy_net if hasattr(m, "out_features")] == [30, 10]
    from rl_zoo3 import utils

    assert utils.ALGOS["lapg"] is LAPG and utils.ALGOS["distpg"] is DistPG


def test_rl_zoo_trains_distpg_multi_agent(tmp_path) -> None:
    model = DistPG.load(zoo_train(tmp_path, "distpg", "coopnav-multiagent-M2", 800))
    assert model.layout.setting == "multi_agent" and model.n_learners == 2
    assert model.communication.total_uploads == 4


def test_rl_zoo_trains_an_env_id_entry(tmp_path) -> None:
    model = LAPG.load(zoo_train(tmp_path, "lapg", "CartPole-v1", 500, "-params", "n_steps:100"))
    assert model.n_learners == 5 and model.communication.n_iterations == 1 and model.n_steps == 100


def test_zoo_usage_and_missing_entry(capsys) -> None:
    assert cli([]) == 2 and "usage" in capsys.readouterr().err
    assert cli(["train", "--env", "x", "-conf", "missing.yml"]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_agent_learners_keeps_the_world_settings_and_seeds() -> None:
    from stable_baselines3.common.env_util import make_vec_env

    kwargs = dict(N=2, reward="lapg", max_cycles=7, reward_coefs=[1.0, 0.25], spawn_low=-0.5, spawn_high=0.5)
    venv = make_vec_env(COOPERATIVE_NAVIGATION_ID, n_envs=3, seed=11, env_kwargs=kwargs)
    agents = agent_learners(venv)
    reference = cooperative_navigation_v0.agent_vec_env(n_copies=3, **kwargs)
    reference.seed(11)
    assert agents.num_envs == 6 and agents.n_agents == 2
    np.testing.assert_array_equal(agents.reset(), reference.reset())
    actions = np.random.default_rng(0).integers(0, 5, size=(7, 6))
    for a in actions:
        o1, r1, d1, _ = agents.step(a)
        o2, r2, d2, _ = reference.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
    assert d1.all()  # max_cycles=7 was kept: the 7th step ends the episodes


def test_learner_reward_scales() -> None:
    venv = cooperative_navigation_v0.vec_env(n_envs=1, N=2)
    assert list(learner_reward_scales(venv, [1.0, 0.5]).reward_scales) == [1.0]  # RL Zoo's 1-env eval env
    with pytest.raises(ValueError, match="one scale per learner"):
        learner_reward_scales(cooperative_navigation_v0.vec_env(n_envs=3, N=2), [1.0, 0.5])

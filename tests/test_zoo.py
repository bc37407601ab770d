"""RL Baselines3 Zoo runs lapg/distpg through its own train/optimize/enjoy/record_video; the models load with
LAPG.load / DistPG.load; nothing the shim forwards to RL Zoo (which evaluates it) can run code."""

from __future__ import annotations

import csv
import glob
import os

import numpy as np
import pytest
import yaml

from sb3_lapg import LAPG, DistPG
from sb3_lapg.envs import COOPERATIVE_NAVIGATION_ID, cooperative_navigation_v0
from sb3_lapg.resources import packaged_config
from sb3_lapg.zoo.__main__ import cli
from sb3_lapg.zoo.arguments import literal_pairs
from sb3_lapg.zoo.hyperparams import convert_lapg_params
from sb3_lapg.zoo.wrappers import agent_learners, learner_reward_scales

pytest.importorskip("rl_zoo3")
from sb3_lapg.zoo.callbacks import IterationFrequencyWarning  # noqa: E402 (needs rl_zoo3)
from sb3_lapg.zoo.parsing import parse  # noqa: E402
from sb3_lapg.zoo.train import check_pair_flags, prepare_train, register_algos  # noqa: E402

CONF = os.path.join(os.path.dirname(__file__), "..", "zoo_configs")


def prepared(*argv: str):
    """What RL Zoo's train is handed for ``argv`` (parsed by its own parser, then checked)."""
    register_algos()
    return prepare_train(*parse("train", argv))


def check_flags(*argv: str):
    """Only the key:value flags of ``argv`` checked (RL Zoo's StoreDict flags)."""
    register_algos()
    parser, args = parse("train", argv)
    check_pair_flags(parser, args)
    return args


def zoo_train(tmp_path, algo: str, env: str, n: int, *extra: str) -> str:
    assert cli(["train", "--algo", algo, "--env", env, "-conf", f"{CONF}/{algo}.yml", "-n", str(n),
                "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "3", *extra]) == 0
    zips = glob.glob(os.path.join(str(tmp_path), algo, "*_1", "*.zip"))
    (path,) = [p for p in zips if not os.path.basename(p).startswith(("best_model", "rl_model"))]
    return path


def test_experiment_entry_is_handed_to_rl_zoo_keyed_by_its_env_id(tmp_path) -> None:
    args = prepared("--algo", "lapg", "--env", "coopnav-parallel-M2", "-conf", f"{CONF}/lapg.yml", "-f", str(tmp_path))
    assert args.env == COOPERATIVE_NAVIGATION_ID
    # RL Zoo would otherwise evaluate on the default world
    assert args.eval_env_kwargs == {"N": 2, "reward": "lapg", "max_cycles": 20}
    copy = args.conf_file
    assert copy == os.path.join(str(tmp_path), "lapg", "zoo_configs", "coopnav-parallel-M2.yml")
    with open(copy) as file:
        data = yaml.safe_load(file)
    with open(f"{CONF}/lapg.yml") as file:
        original = yaml.safe_load(file)["coopnav-parallel-M2"]
    original.pop("env_id")
    assert data == {COOPERATIVE_NAVIGATION_ID: original}
    # entries keyed by a Gymnasium id are passed through unchanged
    plain = prepared("--algo", "lapg", "--env", "Pendulum-v1", "--conf-file", f"{CONF}/lapg.yml")
    assert (plain.env, plain.conf_file, plain.eval_env_kwargs) == ("Pendulum-v1", f"{CONF}/lapg.yml", None)


def test_rl_zoo_trains_lapg_parallel_and_the_model_loads(tmp_path) -> None:
    path = zoo_train(tmp_path, "lapg", "coopnav-parallel-M2", 800, "--eval-freq", "400", "--eval-episodes", "2")
    model = LAPG.load(path)
    assert model.n_learners == 2 and model.layout.setting == "parallel"
    assert model.communication.n_iterations == 2 and model.communication.uploads[0].all()
    assert model.lr_schedule(1.0) == pytest.approx(0.003) and model.baseline is True  # RL Zoo: ConstantSchedule
    assert [m.out_features for m in model.policy.policy_net if hasattr(m, "out_features")] == [30, 10]
    from rl_zoo3 import utils

    assert utils.ALGOS["lapg"] is LAPG and utils.ALGOS["distpg"] is DistPG


def test_rl_zoo_trains_distpg_multi_agent(tmp_path) -> None:
    model = DistPG.load(zoo_train(tmp_path, "distpg", "coopnav-multiagent-M2", 800))
    assert model.layout.setting == "multi_agent" and model.n_learners == 2
    assert model.communication.total_uploads == 4


def test_rl_zoo_trains_an_env_id_entry(tmp_path) -> None:
    model = LAPG.load(zoo_train(tmp_path, "lapg", "CartPole-v1", 500, "-params", "n_steps:100",
                                 "n_episodes:None"))  # exactly n_steps: a 500-step budget is one iteration
    assert model.n_learners == 5 and model.communication.n_iterations == 1 and model.n_steps == 100


def test_zoo_usage_and_missing_entry(tmp_path, capsys) -> None:
    assert cli([]) == 2 and "usage" in capsys.readouterr().err
    assert cli(["play"]) == 2 and "usage" in capsys.readouterr().err
    # what RL Zoo itself stops on (an exception: exit status 1), said in one line
    assert cli(["train", "--env", "CartPole-v1", "-conf", "missing.yml"]) == 1
    assert "cannot be read" in capsys.readouterr().err
    assert cli(["train", "--algo", "lapg", "--env", "NoSuchEntry-v0"]) == 1
    err = capsys.readouterr().err
    assert "'NoSuchEntry-v0' not found in gym registry" in err and len(err.strip().splitlines()) == 1
    only = tmp_path / "only.yml"
    only.write_text("CartPole-v1:\n  n_timesteps: 100\n")
    for algo in ("lapg", "ppo"):
        assert cli(["train", "--algo", algo, "--env", "Pendulum-v1", "-conf", str(only)]) == 1
        err = capsys.readouterr().err
        assert "no entry 'Pendulum-v1' and no 'default'" in err and "CartPole-v1" in err
        assert len(err.strip().splitlines()) == 1


def test_default_conf_is_the_packaged_file(tmp_path) -> None:
    conf = prepared("--algo", "distpg", "--env", "CartPole-v1").conf_file
    assert conf == packaged_config("distpg") and os.path.isfile(conf)
    with open(conf) as file:
        assert "CartPole-v1" in yaml.safe_load(file)


# ------------------------------------------------------------------------------------------ what RL Zoo evals
def crafted_conf(tmp_path, **entry_updates) -> str:
    with open(f"{CONF}/lapg.yml") as file:
        entry = yaml.safe_load(file)["CartPole-v1"]
    entry.update(entry_updates)
    path = tmp_path / "crafted.yml"
    path.write_text(yaml.safe_dump({"CartPole-v1": entry}))
    return str(path)


def test_a_crafted_env_kwargs_key_is_refused_by_name(tmp_path, capsys) -> None:
    marker = tmp_path / "PWNED"
    key = f"x:__import__('pathlib').Path({str(marker)!r}).touch() or 1#"
    conf = crafted_conf(tmp_path, env_kwargs={key: 1})
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "env_kwargs key" in err and "x:__import__" in err and "identifiers" in err
    assert len(err.strip().splitlines()) == 1 and not marker.exists()


def test_non_literal_values_and_strings_rl_zoo_would_eval_are_refused(tmp_path, capsys) -> None:
    import datetime

    with pytest.raises(ValueError, match=r"env_kwargs\['day'\]=datetime.date\(2020, 1, 1\) is refused"):
        literal_pairs({"day": datetime.date(2020, 1, 1)}, "env_kwargs")
    with pytest.raises(ValueError, match="only finite numbers"):
        literal_pairs({"x": [1.0, float("nan")]}, "env_kwargs")
    assert literal_pairs({"N": 2, "coefs": [1.0, 0.5], "mode": "lapg", "o": {"a": None}}, "e") == [
        "N:2", "coefs:[1.0, 0.5]", "mode:'lapg'", "o:{'a': None}"]
    # the command line's key:value flags (RL Zoo's StoreDict evals them), abbreviations included
    for flag in ("--env-kwargs", "--env-kw", "--eval-env-kwargs", "--eval-env", "-params", "--hyperparams", "-p",
                 "--hyper"):
        with pytest.raises(ValueError, match="must be a Python literal"):
            check_flags("--algo", "lapg", flag, "N:2", "x:__import__('os').getcwd()")
    args = check_flags("--env", "CartPole-v1", "--env-kwargs", "N:2", "mode:'a'", "--seed", "-1")
    assert args.env_kwargs == {"N": 2, "mode": "a"} and args.seed == -1 and args.eval_env_kwargs is None
    with pytest.raises(ValueError, match="must be Python identifiers"):
        check_flags("--env-kwargs", "a b:1")
    with pytest.raises(ValueError, match="not understood|not allowed|not a|policy_kwargs"):
        check_flags("-params", "policy_kwargs:__import__('os').system('true')")
    # YAML strings RL Zoo would eval: policy_kwargs outside the safe subset, normalize strings
    for updates in ({"policy_kwargs": "dict(net_arch=__import__('os').getcwd())"},
                    {"normalize": "dict(norm_obs=__import__('os').getcwd())"}):
        conf = crafted_conf(tmp_path, **updates)
        assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("sb3_lapg.zoo: error:") and list(updates)[0] in err


def test_entries_are_checked_as_sb3_lapg_train_checks_them(tmp_path, capsys) -> None:
    marker = tmp_path / "RAN"
    for updates, message in (
        ({"callback": [{"os.system": {"command": f"touch {marker}"}}]}, "'os.system' is outside the allowed"),
        ({"learnin_rate": 0.1}, "unknown key 'learnin_rate'"),
    ):
        conf = crafted_conf(tmp_path, **updates)
        assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"sb3_lapg.zoo: error: {conf}:") and message in err and len(err.splitlines()) == 1
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-f", str(tmp_path), "-params", "gama:0.9"]) == 2
    assert "unknown key 'gama'" in capsys.readouterr().err
    assert not marker.exists()


# ------------------------------------------------------------------------------------ iterations, uploads
def test_frequencies_count_whole_iterations_and_uploads_are_logged(tmp_path) -> None:
    # iteration = 5 learners x n_steps 200 = 1000 env steps; RL Zoo alone would evaluate every 300 // 5 = 60 calls
    with pytest.warns(IterationFrequencyWarning, match=r"--eval-freq 300 is smaller than one iteration"):
        path = zoo_train(tmp_path, "lapg", "CartPole-v1", 3000, "-params", "n_steps:200", "n_episodes:None",
                         "--eval-freq", "300", "--eval-episodes", "1", "--save-freq", "2000")
    run = os.path.dirname(path)
    evaluations = np.load(os.path.join(run, "evaluations.npz"))
    np.testing.assert_array_equal(evaluations["timesteps"], [1000, 2000, 3000])  # once per iteration
    assert sorted(os.path.basename(p) for p in glob.glob(os.path.join(run, "rl_model_*"))) == [
        "rl_model_2000_steps.zip"]  # 2000 env steps = every 2 iterations
    model = LAPG.load(path)
    with open(os.path.join(run, "communication.csv"), newline="") as file:
        rows = list(csv.DictReader(file))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert [int(r["cumulative_uploads"]) for r in rows] == list(np.cumsum(model.communication.uploads.sum(axis=1)))
    assert int(rows[0]["uploads"]) == 5  # everyone uploads at the first iteration


def test_a_budget_below_one_iteration_warns(tmp_path) -> None:
    with pytest.warns(IterationFrequencyWarning, match=r"-n 300 is smaller than one iteration .* one whole"):
        path = zoo_train(tmp_path, "lapg", "CartPole-v1", 300, "-params", "n_steps:100", "n_episodes:None")
    assert LAPG.load(path).num_timesteps == 500


def test_train_then_enjoy_without_rendering(tmp_path, capsys) -> None:
    zoo_train(tmp_path, "distpg", "CartPole-v1", 1000, "-params", "n_steps:100", "n_episodes:None")
    capsys.readouterr()
    assert cli(["enjoy", "--algo", "distpg", "--env", "CartPole-v1", "-f", str(tmp_path), "--no-render",
                "-n", "300", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "Episodes" in out and "Mean reward:" in out


def test_enjoy_refuses_a_multi_agent_entry_in_one_line(tmp_path, capsys) -> None:
    assert cli(["enjoy", "--algo", "lapg", "--env", "coopnav-multiagent-M2", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "multi-agent run has one per agent" in err and len(err.strip().splitlines()) == 1


def _record(tmp_path, *extra: str) -> list[str]:
    zoo_train(tmp_path, "lapg", "CartPole-v1", 500, "-params", "n_steps:100", "n_episodes:None")
    out = tmp_path / "videos"
    assert cli(["record_video", "--algo", "lapg", "--env", "CartPole-v1", "-f", str(tmp_path), "-n", "30",
                "-o", str(out), *extra]) == 0
    return glob.glob(str(out / "*.mp4"))


def test_record_video_headless_with_one_env_per_learner(tmp_path) -> None:
    pytest.importorskip("moviepy", reason="VecVideoRecorder writes mp4 files with moviepy")
    pytest.importorskip("pygame", reason="CartPole renders its frames with pygame")
    (video,) = _record(tmp_path, "--n-envs", "5")
    assert os.path.getsize(video) > 1000


def test_record_video_headless_on_one_env(tmp_path) -> None:
    pytest.importorskip("moviepy", reason="VecVideoRecorder writes mp4 files with moviepy")
    pytest.importorskip("pygame", reason="CartPole renders its frames with pygame")
    (video,) = _record(tmp_path)
    assert os.path.getsize(video) > 1000


def test_optimize_two_trials_with_our_sampler(tmp_path) -> None:
    assert cli(["optimize", "--algo", "lapg", "--env", "CartPole-v1", "-n", "1000", "--n-trials", "2",
                "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none",
                "-f", str(tmp_path), "--seed", "0", "--no-optim-plots", "-params", "n_envs:2"]) == 0
    (report,) = glob.glob(str(tmp_path / "lapg" / "report_CartPole-v1_2-trials-1000-random-none_*.csv"))
    with open(report, newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 2 and all(r["state"] == "COMPLETE" for r in rows)
    searched = {"params_learning_rate", "params_n_steps", "params_baseline", "params_D", "params_xi_times_D"}
    assert searched <= set(rows[0])
    assert os.path.exists(report[: -len(".csv")] + ".pkl")


def test_sampler_and_converter_agree_and_are_registered() -> None:
    import optuna
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    from sb3_lapg.zoo.train import register_algos

    register_algos()
    params = {"learning_rate": 0.003, "n_steps": 200, "baseline": "critic", "D": 4, "xi_times_D": 2.0}
    sampled = HYPERPARAMS_SAMPLER["lapg"](optuna.trial.FixedTrial(params), 0, 5, {})
    assert sampled == convert_lapg_params(params) == HYPERPARAMS_CONVERTER["lapg"](params)
    assert sampled["xi"] == pytest.approx(0.5) and sampled["D"] == 4
    distpg = HYPERPARAMS_SAMPLER["distpg"](optuna.trial.FixedTrial(params), 0, 5, {})
    assert distpg == {"learning_rate": 0.003, "n_steps": 200, "baseline": "critic"}  # the critic is searched
    for baseline in ("none", "leave_one_out"):
        trial = optuna.trial.FixedTrial({**params, "baseline": baseline})
        assert HYPERPARAMS_SAMPLER["distpg"](trial, 0, 5, {})["baseline"] == baseline
    assert convert_lapg_params({**params, "baseline": True})["baseline"] is True  # a study stored before
    LAPG("MlpPolicy", "CartPole-v1", n_envs=2, **sampled)  # every sampled key is a constructor argument
    DistPG("MlpPolicy", "CartPole-v1", n_envs=2, **distpg)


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

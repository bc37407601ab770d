"""The RL Zoo shim parses as RL Zoo parses: every spelling of the config flag reaches the check (for lapg, distpg
and a plain SB3 algorithm), Python config files are read as RL Zoo reads them and checked as YAML is,
``--gym-packages`` are imported before the entry check, and errors exit with RL Zoo's statuses."""

from __future__ import annotations

import argparse
import os
import sys

import pytest
import yaml

pytest.importorskip("rl_zoo3")

from sb3_lapg.zoo.__main__ import cli  # noqa: E402
from sb3_lapg.zoo.configs import HANDED_OVER  # noqa: E402
from sb3_lapg.zoo.parsing import parse, zoo_parser  # noqa: E402
from sb3_lapg.zoo.train import prepare_train, register_algos  # noqa: E402

CONF = os.path.join(os.path.dirname(__file__), "..", "zoo_configs")
ALGOS = ("lapg", "distpg", "ppo")


def prepared(*argv: str) -> argparse.Namespace:
    register_algos()
    return prepare_train(*parse("train", argv))


def conf_spellings() -> list[list[str]]:
    """Every way RL Zoo's own train parser accepts to give ``-conf``/``--conf-file`` a value: each option string
    and each prefix argparse resolves to it (``allow_abbrev``), as ``flag value`` and ``flag=value``."""
    register_algos()
    parser = zoo_parser("train")
    (action,) = [a for a in parser.actions if a.dest == "conf_file"]
    candidates = {option[:n] for option in action.option_strings for n in range(2, len(option) + 1)}
    spellings = []
    for flag in sorted(candidates):
        for form in ([flag, "F.yml"], [f"{flag}=F.yml"]):
            try:
                if parser.parse_args(form).conf_file == "F.yml":
                    spellings.append(form)
            except SystemExit:  # not a spelling of -conf (ambiguous, or another flag)
                pass
    return spellings


def test_the_spellings_include_the_abbreviations_rl_zoo_accepts() -> None:
    spellings = {" ".join(s) for s in conf_spellings()}
    # RL Zoo's own test_load uses -c; --conf is the other common one
    assert {"-c F.yml", "-conf F.yml", "--conf F.yml", "--conf-file F.yml", "--conf-file=F.yml", "-conf=F.yml",
            "--c F.yml", "-co F.yml"} <= spellings
    assert len(spellings) >= 20


@pytest.mark.parametrize("algo", ALGOS)
def test_every_spelling_of_the_config_flag_reaches_the_check(tmp_path, capsys, algo: str) -> None:
    marker = tmp_path / "RAN"
    crafted = tmp_path / "crafted.yml"
    code = f"__import__('pathlib').Path({str(marker)!r}).touch() or [8]"
    crafted.write_text(yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy", "n_timesteps": 100,
                                                       "policy_kwargs": f"dict(net_arch={code})"}}))
    spellings = conf_spellings()
    capsys.readouterr()  # argparse's messages about the prefixes that are not spellings of -conf
    for spelling in spellings:
        flag = [item.replace("F.yml", str(crafted)) for item in spelling]
        status = cli(["train", "-n", "100", "--algo", algo, "--env", "CartPole-v1", "-f", str(tmp_path), *flag])
        err = capsys.readouterr().err
        assert status == 2, (flag, err)
        assert f"{crafted}:" in err and "policy_kwargs" in err and "unsupported expression" in err, (flag, err)
        assert len(err.strip().splitlines()) == 1
    assert not marker.exists()


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("flag", ["-c", "--conf", "-conf", "--conf-file"])
def test_the_users_file_wins_over_the_packaged_one(tmp_path, algo: str, flag: str) -> None:
    with open(f"{CONF}/{'distpg' if algo == 'distpg' else 'lapg'}.yml") as file:
        entry = yaml.safe_load(file)["CartPole-v1"]
    entry["env_kwargs"] = {"max_episode_steps": 50}
    if algo == "ppo":
        entry = {"policy": "MlpPolicy", "n_timesteps": 100, "env_kwargs": {"max_episode_steps": 50}}
    user = tmp_path / "user.yml"
    user.write_text(yaml.safe_dump({"CartPole-v1": entry}))
    args = prepared("--algo", algo, "--env", "CartPole-v1", flag, str(user), "-f", str(tmp_path))
    assert args.conf_file == str(user) and args.eval_env_kwargs == {"max_episode_steps": 50}


def test_the_users_env_kwargs_reach_config_yml(tmp_path) -> None:
    with open(f"{CONF}/lapg.yml") as file:
        entry = yaml.safe_load(file)["CartPole-v1"]
    entry.update(env_kwargs={"max_episode_steps": 50}, n_envs=2, n_steps=100)
    user = tmp_path / "user.yml"
    user.write_text(yaml.safe_dump({"CartPole-v1": entry}))
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-c", str(user), "-n", "200", "-f",
                str(tmp_path), "--eval-freq", "-1"]) == 0
    with open(tmp_path / "lapg" / "CartPole-v1_1" / "CartPole-v1" / "config.yml") as file:
        saved = dict(yaml.unsafe_load(file))  # RL Zoo writes an OrderedDict
    assert saved["env_kwargs"] == {"max_episode_steps": 50}


# ---------------------------------------------------------------------------------------------- Python configs
PY_CONFIG = '''"""A Python config, as RL Zoo's hyperparams/python/*.py."""
import torch

with open({log!r}, "a") as log:  # how often the file runs
    log.write("ran\\n")

hyperparams = {{
    "CartPole-v1": dict(n_envs=2, n_timesteps=200, policy="MlpPolicy", n_steps=100, learning_rate=0.01,
                        policy_kwargs=dict(net_arch=[16], activation_fn=torch.nn.Tanh){extra}),
}}
'''


def write_py(path, log, extra: str = "") -> str:
    path.write_text(PY_CONFIG.format(log=str(log), extra=extra))
    return str(path)


def test_a_python_file_runs_once_and_rl_zoo_gets_the_checked_entry(tmp_path) -> None:
    from sb3_lapg import LAPG

    log = tmp_path / "runs.log"
    conf = write_py(tmp_path / "lapg_config.py", log)
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-n", "200", "-f", str(tmp_path),
                "--eval-freq", "-1"]) == 0
    assert log.read_text().splitlines() == ["ran"]
    model = LAPG.load(tmp_path / "lapg" / "CartPole-v1_1" / "CartPole-v1.zip")
    assert model.n_envs == 2 and model.n_steps == 100
    assert [m.out_features for m in model.policy.policy_net if hasattr(m, "out_features")] == [16]
    assert sys.modules[conf + HANDED_OVER].hyperparams["CartPole-v1"]["policy_kwargs"]["activation_fn"] is (
        __import__("torch").nn.Tanh)


@pytest.mark.parametrize("algo", ["lapg", "distpg"])
def test_a_python_module_path_is_read_as_rl_zoo_reads_it(tmp_path, monkeypatch, algo: str) -> None:
    package = tmp_path / f"my_{algo}_hyperparams"  # a package of its own: sys.modules keeps the first
    package.mkdir()
    (package / "__init__.py").write_text("")
    write_py(package / f"{algo}_conf.py", tmp_path / "runs.log")
    monkeypatch.syspath_prepend(str(tmp_path))
    args = prepared("--algo", algo, "--env", "CartPole-v1", "-conf", f"my_{algo}_hyperparams.{algo}_conf")
    assert args.conf_file == f"my_{algo}_hyperparams.{algo}_conf" + HANDED_OVER
    assert list(sys.modules[args.conf_file].hyperparams) == ["CartPole-v1"]


def test_python_configs_pass_the_same_validator_as_yaml(tmp_path, capsys) -> None:
    log = tmp_path / "runs.log"
    for extra, message in ((", learnin_rate=0.1", "['CartPole-v1']['learnin_rate']: unknown key 'learnin_rate'"),
                           (", normalize=True", "normalize (RL Zoo's VecNormalize with running statistics) is refused"),
                           (", env_wrapper=['os.system']", "is outside the allowed packages"),
                           (", env_kwargs={'x:__import__(\"os\")#': 1}", "must be Python identifiers")):
        conf = write_py(tmp_path / "bad.py", log, extra)
        assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", conf, "-f", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"sb3_lapg.zoo: error: {conf}") and message in err, err
        assert len(err.strip().splitlines()) == 1


def test_a_broken_python_config_is_one_line_with_rl_zoos_status(tmp_path, capsys) -> None:
    broken = tmp_path / "broken.py"
    broken.write_text("x = 1\ny = 1 / 0\n")
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", str(broken)]) == 1
    err = capsys.readouterr().err
    assert f"{broken}:2: ZeroDivisionError" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "empty.py").write_text("x = 1\n")
    assert cli(["train", "--algo", "distpg", "--env", "CartPole-v1", "-conf", str(tmp_path / "empty.py")]) == 1
    assert "defines no 'hyperparams'" in capsys.readouterr().err
    assert cli(["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", "no_such_module_27.config"]) == 1
    assert "there is no module 'no_such_module_27'" in capsys.readouterr().err


# -------------------------------------------------------------------------------------------- --gym-packages
GYM_PACKAGE = '''import gymnasium as gym

gym.register(id="SB3LapgParsingTestEnv-v0", entry_point="gymnasium.envs.classic_control.cartpole:CartPoleEnv",
             max_episode_steps=20)
'''


@pytest.mark.parametrize("algo", ["lapg", "distpg"])
def test_envs_registered_by_gym_packages_are_accepted(tmp_path, monkeypatch, capsys, algo: str) -> None:
    (tmp_path / "sb3_lapg_parsing_test_env.py").write_text(GYM_PACKAGE)
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = tmp_path / "env.yml"
    conf.write_text(yaml.safe_dump({"SB3LapgParsingTestEnv-v0": {"policy": "MlpPolicy", "n_timesteps": 100,
                                                                 "n_steps": 20}}))
    if "SB3LapgParsingTestEnv-v0" not in __import__("gymnasium").registry:  # not yet imported by this process
        assert cli(["train", "--algo", algo, "--env", "SB3LapgParsingTestEnv-v0", "-conf", str(conf)]) == 1
        assert "not found in gym registry" in capsys.readouterr().err
    args = prepared("--algo", algo, "--env", "SB3LapgParsingTestEnv-v0", "-conf", str(conf), "--gym-packages",
                    "sb3_lapg_parsing_test_env")
    assert args.env == "SB3LapgParsingTestEnv-v0" and args.conf_file == str(conf)
    assert cli(["train", "--algo", algo, "--env", "CartPole-v1", "--gym-packages", "no_such_package_27"]) == 1
    err = capsys.readouterr().err
    assert "--gym-packages 'no_such_package_27' cannot be imported" in err and len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------------------------- statuses
def test_usage_errors_exit_2_as_argparse(capsys) -> None:
    assert cli(["train", "--algo", "lapg", "--no-such-flag"]) == 2
    assert "unrecognized arguments: --no-such-flag" in capsys.readouterr().err
    assert cli(["train", "--algo", "nope"]) == 2
    assert "invalid choice: 'nope'" in capsys.readouterr().err
    assert cli(["enjoy", "--c", "x.yml"]) == 2  # ambiguous in enjoy: --conf-file, --custom-objects
    assert "ambiguous option" in capsys.readouterr().err
    assert cli(["train", "-h"]) == 0 and "--conf-file" in capsys.readouterr().out


def test_a_default_entry_is_checked_as_the_envs_entry(tmp_path, capsys) -> None:
    marker = tmp_path / "RAN"
    conf = tmp_path / "default.yml"
    conf.write_text(yaml.safe_dump({"default": {"policy": "MlpPolicy", "n_timesteps": 100,
                                                "callback": [{"os.system": {"command": f"touch {marker}"}}]}}))
    for algo in ALGOS:
        assert cli(["train", "--algo", algo, "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path)]) == 2
        assert "'os.system' is outside the allowed packages" in capsys.readouterr().err
    assert not marker.exists()


def test_plain_algorithms_name_only_classes_of_the_right_kind(tmp_path, capsys) -> None:
    def conf(**entry) -> str:
        path = tmp_path / "ppo.yml"
        path.write_text(yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy", "n_timesteps": 100, **entry}}))
        return str(path)

    for entry, message in (({"callback": [{"subprocess.run": {"args": "true"}}]}, "outside the allowed packages"),
                           ({"callback": "rl_zoo3.utils.get_class_by_name"}, "not a subclass of"),
                           ({"env_wrapper": "rl_zoo3.wrappers._private"}, "only public names"),
                           ({"policy": "builtins.object"}, "outside the allowed packages"),
                           ({"normalize": "dict(norm_obs=__import__('os'))"}, "would evaluate this string")):
        assert cli(["train", "--algo", "ppo", "--env", "CartPole-v1", "-conf", conf(**entry)]) == 2
        assert message in capsys.readouterr().err, entry
    # RL Zoo's own classes are fine for its algorithms
    args = prepared("--algo", "ppo", "--env", "CartPole-v1", "-conf", conf(
        callback="rl_zoo3.callbacks.RawStatisticsCallback", env_wrapper=[{"rl_zoo3.wrappers.HistoryWrapper": {
            "horizon": 2}}], policy="stable_baselines3.ppo.MlpPolicy"))
    assert args.conf_file.endswith("ppo.yml")
    assert cli(["train", "--algo", "ppo", "--env", "CartPole-v1", "-params",
                "callback:'builtins.print'"]) == 2  # -params too

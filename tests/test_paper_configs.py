"""The committed YAML entries of the paper's four set-ups: their settings, and a smoke run of each."""

from __future__ import annotations

import csv
import os

import pytest
import torch as th
import yaml

from sb3_lapg.cli import main
from sb3_lapg.config import load_experiment

CONF = os.path.join(os.path.dirname(__file__), "..", "zoo_configs")
#: entry -> (setting, M learners, hidden layers)
SETUPS = {
    "coopnav-parallel-M2": ("parallel", 2, [30, 10]),
    "coopnav-parallel-M5": ("parallel", 5, [50, 20]),
    "coopnav-multiagent-M2": ("multi_agent", 2, [30, 10]),
    "coopnav-multiagent-M5": ("multi_agent", 5, [50, 20]),
}
LAPG_ONLY = {"D", "xi", "sigma2", "sigma2_coef", "movement", "max_staleness", "innovation", "is_clip", "upload"}


def read(algo: str) -> dict:
    with open(os.path.join(CONF, f"{algo}.yml")) as file:
        return yaml.safe_load(file)


def test_distpg_file_is_the_lapg_file_without_lapg_keys() -> None:
    lapg, distpg = read("lapg"), read("distpg")
    assert set(lapg) == set(distpg)
    for name, entry in lapg.items():
        assert distpg[name] == {k: v for k, v in entry.items() if k not in LAPG_ONLY}, name


@pytest.mark.parametrize("entry", list(SETUPS))
@pytest.mark.parametrize("algo", ["lapg", "distpg"])
def test_paper_settings(entry: str, algo: str) -> None:
    setting, n_learners, arch = SETUPS[entry]
    exp = load_experiment(os.path.join(CONF, f"{algo}.yml"), entry, algo)
    env = exp.make_env(seed=0)
    model = exp.make_model(env, seed=0)
    assert model.layout.setting == setting and model.n_learners == n_learners
    assert exp.hyperparams["gamma"] == 0.99 and exp.n_steps == 200
    assert exp.env_kwargs["max_cycles"] == 20 and exp.n_steps == 10 * exp.env_kwargs["max_cycles"]  # N = 10, T = 20
    assert exp.policy_kwargs["net_arch"] == arch and exp.policy_kwargs["activation_fn"] is th.nn.ReLU
    optimizer = model.policy.optimizer
    assert isinstance(optimizer, th.optim.SGD) and optimizer.defaults["momentum"] == 0.6
    if setting == "parallel":
        scales = exp.vec_env_wrappers[0][1]["reward_scales"]
        assert exp.n_envs == n_learners
    else:
        scales = exp.env_kwargs["reward_coefs"]
        assert exp.env_kwargs["N"] == n_learners
    assert len(scales) == n_learners and len(set(scales)) == n_learners  # heterogeneous learners
    assert exp.n_iterations(env) >= 50
    if algo == "lapg":
        assert model.xi == pytest.approx(1 / model.D) and model.sigma2 == 0.0


@pytest.mark.parametrize("entry", ["coopnav-parallel-M2-paper", "coopnav-multiagent-M2-paper"])
def test_literal_paper_entries(entry: str) -> None:
    exp = load_experiment(os.path.join(CONF, "lapg.yml"), entry, "lapg")
    assert exp.hyperparams["learning_rate"] == 0.01 and not exp.hyperparams.get("baseline", False)
    assert exp.policy_kwargs["optimizer_kwargs"] == {"momentum": 0.6}


@pytest.mark.parametrize("entry", [*SETUPS, "coopnav-parallel-M5-N5", "CartPole-v1", "Pendulum-v1"])
def test_compare_smoke(entry: str, tmp_path, capsys) -> None:
    """``sb3-lapg compare`` from the committed YAML: two iterations of both algorithms."""
    exp = load_experiment(os.path.join(CONF, "distpg.yml"), entry, "distpg")
    n_steps = exp.n_steps if entry.startswith("coopnav") else 200  # the classics: shorter smoke iterations
    per_iteration = n_steps * exp.make_env(0).num_envs
    argv = ["compare", "--env", entry, "-n", str(2 * per_iteration), "-f", str(tmp_path), "--log-every", "0",
            "-conf", f"{CONF}/distpg.yml", f"{CONF}/lapg.yml"]
    if n_steps != exp.n_steps:  # a fixed n_steps (n_episodes:null), so that the budget is exactly two iterations
        argv += ["-params", f"n_steps:{n_steps}", "n_episodes:null"]
    assert main(argv) == 0
    assert capsys.readouterr().out.count(f"| {entry} |") == 2
    for algo in ("distpg", "lapg"):
        path = os.path.join(str(tmp_path), entry.replace("/", "_"), f"{algo}-gpomdp", "seed0", "communication.csv")
        with open(path, newline="") as file:
            rows = list(csv.DictReader(file))
        assert len(rows) == 2
        n_learners = SETUPS.get(entry, (None, 5))[1]
        assert int(rows[0]["uploads"]) == n_learners

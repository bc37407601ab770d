"""The wheel works outside the repository, and every extra is complete: the wheel is built once from the sources,
then installed with one extra at a time into a fresh virtual environment (``pip install "sb3_lapg[EXTRA] @ wheel"``
with the lock's versions as constraints), and each verb the docs show for that extra is run from a folder outside the
repository. A missing dependency of an extra (rl_zoo3's ``requests``, CartPole's ``pygame`` for record_video) fails
here, where the test venv, which holds every extra, would hide it.

The venvs are made once per test session, one after the other (a session fixture, no parallel pip), so a busy
machine is not flooded with processes.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import sys
import zipfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOCK = os.path.join(REPO, "requirements", "lock.txt")
#: what a wheel build reads from the repository
SOURCES = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "sb3_lapg", "zoo_configs")
#: installing torch and the rest into a fresh venv takes about a minute with a warm pip cache
INSTALL_TIMEOUT = 1200


class Installed:
    """A fresh venv holding the wheel with one extra; :meth:`run` runs a command from a folder outside the repo."""

    def __init__(self, root: str, wheel: str) -> None:
        self.root = root
        self.venv = os.path.join(root, "venv")
        self.work = os.path.join(root, "work")
        self.wheel = wheel

    def bin(self, name: str) -> str:
        return os.path.join(self.venv, "bin", name)

    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        env.update(PYTHONNOUSERSITE="1", MPLBACKEND="Agg", SDL_VIDEODRIVER="dummy", PIP_DISABLE_PIP_VERSION_CHECK="1")
        env["PATH"] = os.path.dirname(self.bin("python")) + os.pathsep + env.get("PATH", "")
        return env

    def run(self, *args: str, timeout: float = 600, cwd: str | None = None) -> subprocess.CompletedProcess:
        result = subprocess.run(list(args), cwd=cwd or self.work, env=self.env(), capture_output=True, text=True,
                                timeout=timeout, stdin=subprocess.DEVNULL)
        assert result.returncode == 0, (f"{args} failed ({result.returncode}):\n{result.stdout[-3000:]}\n"
                                        f"{result.stderr[-3000:]}")
        return result

    def python(self, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
        return self.run(self.bin("python"), *args, timeout=timeout)


def _build_wheel(root: str) -> str:
    src = os.path.join(root, "src")  # a clean copy: no build/ or egg-info of earlier builds ends up in the wheel
    for name in SOURCES:
        source = os.path.join(REPO, name)
        if os.path.isdir(source):
            shutil.copytree(source, os.path.join(src, name), ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            os.makedirs(src, exist_ok=True)
            shutil.copy(source, src)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    # the running environment's setuptools (the tests extra installs a recent one): no build-time download
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", os.path.join(root, "dist"), src],
                   check=True, cwd=root, timeout=300)
    (wheel,) = glob.glob(os.path.join(root, "dist", "sb3_lapg-*.whl"))
    return wheel


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> str:
    return _build_wheel(str(tmp_path_factory.mktemp("wheel")))


@pytest.fixture(scope="session")
def venvs(tmp_path_factory, wheel):
    """``venvs(extra)``: the venv holding the wheel with ``extra`` ("" for none), made on first use, then reused."""
    made: dict[str, Installed] = {}

    def get(extra: str) -> Installed:
        if extra not in made:
            inst = Installed(str(tmp_path_factory.mktemp(f"venv-{extra or 'core'}")), wheel)
            os.makedirs(inst.work)
            subprocess.run([sys.executable, "-m", "venv", inst.venv], check=True, timeout=300)
            pip = [inst.bin("python"), "-m", "pip", "--disable-pip-version-check", "-q", "install", "-c", LOCK]
            # torch first (the CPU build), as the README says, then the wheel with the extra
            inst.run(*pip, "torch==2.13.0", timeout=INSTALL_TIMEOUT, cwd=inst.root)
            spec = f"sb3_lapg[{extra}] @ file://{wheel}" if extra else f"sb3_lapg @ file://{wheel}"
            inst.run(*pip, spec, timeout=INSTALL_TIMEOUT, cwd=inst.root)
            made[extra] = inst
        return made[extra]

    return get


@pytest.fixture(scope="module")
def installed(venvs) -> Installed:
    """The wheel with no extra: the core dependencies only."""
    return venvs("")


def test_the_wheel_holds_the_configs_and_the_licence(wheel) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    assert {"sb3_lapg/zoo_configs/lapg.yml", "sb3_lapg/zoo_configs/distpg.yml"} <= set(names)
    (licence,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert "MIT License" in zipfile.ZipFile(wheel).read(licence).decode()
    packages = {os.path.dirname(n) for n in names if n.endswith("/__init__.py")}
    in_repo = {os.path.relpath(os.path.dirname(p), REPO)
               for p in glob.glob(os.path.join(REPO, "sb3_lapg", "**", "__init__.py"), recursive=True)}
    assert packages == in_repo  # every subpackage of the source tree is in the wheel
    metadata = zipfile.ZipFile(wheel).read(f"{os.path.basename(wheel).split('-py')[0]}.dist-info/METADATA").decode()
    assert "License-Expression: MIT" in metadata and "Project-URL: Repository, https://github.com" in metadata
    # the zoo extra declares what rl_zoo3's verbs import without declaring (enjoy: requests; record_video: pygame)
    zoo = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:") and "extra == \"zoo\"" in line]
    assert any("requests" in line for line in zoo) and any("pygame" in line for line in zoo)


def test_the_package_and_its_configs_come_from_the_wheel(installed) -> None:
    out = installed.python("-c", "import sb3_lapg, sb3_lapg.resources as r; print(sb3_lapg.__file__); "
                                 "print(r.packaged_config('lapg'))").stdout.split()
    assert os.path.realpath(out[0]).startswith(os.path.realpath(installed.venv))  # not the editable checkout
    assert out[0].endswith(os.path.join("site-packages", "sb3_lapg", "__init__.py"))
    assert out[1].endswith(os.path.join("site-packages", "sb3_lapg", "zoo_configs", "lapg.yml"))


def test_the_core_install_has_no_extra(installed) -> None:
    """The core dependencies only: what the extras add is absent, so the core tests below prove it is not needed."""
    out = installed.python("-c", "import importlib.util as u; "
                                 "print([m for m in ('rl_zoo3', 'matplotlib', 'tensorboard', 'mpe2', 'pytest') "
                                 "if u.find_spec(m)])").stdout
    assert out.strip() == "[]"


def test_cli_trains_with_the_packaged_config(installed) -> None:
    result = installed.run(installed.bin("sb3-lapg"), "train", "--algo", "lapg", "--env", "CartPole-v1",
                           "-n", "3000", "-f", "logs")
    assert re.search(r"CartPole-v1 lapg-gpomdp seed 0: trained, \d+ iterations?\b", result.stdout)
    assert os.path.exists(os.path.join(installed.work, "logs", "CartPole-v1", "lapg-gpomdp", "seed0", "model.zip"))


FOUR_LEARNERS = """
import sys
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from sb3_lapg import LAPG
from sb3_lapg.wrappers import make_learner_vec_env

env = make_learner_vec_env("CartPole-v1", 4, reward_scales=[1, 0.5, 0.2, 0.1], seed=0)
LAPG("MlpPolicy", env, n_steps=100, seed=0).learn(400).save("four")
one = make_vec_env("CartPole-v1", n_envs=1, seed=1)
model = LAPG.load("four", env=one) if sys.argv[1] == "env" else LAPG.load("four")
mean, std = evaluate_policy(model, one, n_eval_episodes=3)
print("n_learners", model.n_learners, "mean", mean)
"""


def test_a_four_learner_model_is_evaluated_on_one_env(installed) -> None:
    out = installed.python("-c", FOUR_LEARNERS, "predict").stdout
    assert "n_learners 4 mean" in out


def test_a_four_learner_model_loads_onto_one_env(installed) -> None:
    out = installed.python("-c", FOUR_LEARNERS, "env").stdout
    assert "n_learners 4 mean" in out


def test_extra_every_cli_verb(venvs) -> None:
    """``[extra]``: train with TensorBoard and the progress bar, compare, report and plot, as the README shows them."""
    inst = venvs("extra")
    cli = inst.bin("sb3-lapg")
    inst.run(cli, "train", "--algo", "lapg", "--env", "CartPole-v1", "--seed", "0", "-n", "2000", "-f", "logs",
             "-tb", "logs/tb", "--progress", "-params", "n_steps:200")
    assert glob.glob(os.path.join(inst.work, "logs", "tb", "**", "events.out.tfevents.*"), recursive=True)
    out = inst.run(cli, "compare", "--env", "CartPole-v1", "--seed", "0", "-n", "2000", "-f", "cmp",
                   "-params", "n_steps:200").stdout
    assert "lapg" in out and "distpg" in out
    report = inst.run(cli, "report", "-f", "cmp", "--csv", "curves.csv").stdout
    assert "|" in report and os.path.getsize(os.path.join(inst.work, "curves.csv")) > 0
    inst.run(cli, "plot", "-f", "cmp", "-o", "figures", "--format", "png")
    assert glob.glob(os.path.join(inst.work, "figures", "*.png"))


def test_zoo_every_verb_the_docs_show(venvs) -> None:
    """``[zoo]`` alone: RL Zoo's train, enjoy, record_video and optimize through the shim (docs/zoo.md)."""
    inst = venvs("zoo")
    zoo = (inst.bin("python"), "-m", "sb3_lapg.zoo")
    inst.run(*zoo, "train", "--algo", "lapg", "--env", "CartPole-v1", "-n", "1000", "-params", "n_steps:100",
             "-f", "zoo", "--eval-freq", "-1")
    out = inst.run(*zoo, "enjoy", "--algo", "lapg", "--env", "CartPole-v1", "-f", "zoo", "--no-render",
                   "-n", "200").stdout
    assert "Mean reward:" in out
    inst.run(*zoo, "record_video", "--algo", "lapg", "--env", "CartPole-v1", "-f", "zoo", "-n", "30",
             "-o", "videos")
    (video,) = glob.glob(os.path.join(inst.work, "videos", "*.mp4"))
    assert os.path.getsize(video) > 1000
    inst.run(*zoo, "optimize", "--algo", "lapg", "--env", "CartPole-v1", "-n", "1000", "--n-trials", "2",
             "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none",
             "-f", "opt", "--seed", "0", "--no-optim-plots", "-params", "n_envs:2")
    assert glob.glob(os.path.join(inst.work, "opt", "lapg", "report_CartPole-v1_2-trials-*.csv"))


def test_readme_links_work_on_a_package_index_page() -> None:
    with open(os.path.join(REPO, "README.md"), encoding="utf-8") as file:
        targets = re.findall(r"\]\(([^)\s]+)\)", file.read())
    assert targets, "the README has no links at all"
    relative = [t for t in targets if not t.startswith(("https://", "http://", "#"))]
    assert relative == []  # a package index renders the README without the repository's files

"""Hostile and mistaken input to the configs and the command lines (issue 9 items 1, 3, 4, 5, 6).

Each test feeds what a hostile-input review tried: YAML that names code, alias bombs, wrong types and sizes,
full or read-only folders, concurrent runs into one directory, repeated seeds and resumes with changed
hyper-parameters. Every mistake must be one line on stderr with exit status 2, and nothing from the file may run.
"""

from __future__ import annotations

import errno
import fcntl
import importlib
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sb3_lapg import LAPG
from sb3_lapg.cli import main, run_lock
from sb3_lapg.config import (
    MAX_LAYER_WIDTH,
    MAX_N_ENVS,
    MAX_N_STEPS,
    MAX_N_TIMESTEPS,
    ConfigError,
    load_experiment,
    parse_override,
    read_config_file,
)
from sb3_lapg.demo import main as demo_main
from sb3_lapg.torchrun.cli import main as torchrun_main

ENTRY = "CartPole-v1"
#: a tiny, fast entry: 2 learners, 50 steps each per iteration (100 env steps)
BASE = """\
CartPole-v1:
  n_envs: 2
  n_timesteps: 200
  n_steps: 50
  learning_rate: 0.01
  policy_kwargs: {net_arch: [8]}
"""


class Marker:
    """Unpickling this creates the file ``path``: proof that a pickle from the config was loaded."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def conf(tmp_path: Path, extra: str = "", base: str = BASE, name: str = "conf.yml") -> str:
    """``base`` with the keys of ``extra`` (indented as entry keys) replaced by ``extra``."""
    extra = textwrap.indent(textwrap.dedent(extra), "  ")
    keys = {line.split(":")[0].strip() for line in extra.splitlines() if line.startswith("  ") and line[2] != " "}
    kept = [line for line in base.splitlines() if not (line.startswith("  ") and line.split(":")[0].strip() in keys)]
    path = tmp_path / name
    path.write_text("\n".join(kept) + "\n" + extra)
    return str(path)


def train(conf_file: str, folder: Path, *extra: str) -> int:
    return main(["train", "--algo", "lapg", "--env", ENTRY, "-conf", conf_file, "-f", str(folder), "--log-every", "0",
                 *extra])


def one_line_error(capsys: pytest.CaptureFixture[str], prog: str = "sb3-lapg") -> str:
    err = capsys.readouterr().err
    assert err.startswith(f"{prog}: error:") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def run_dir(folder: Path, seed: int = 0) -> Path:
    return folder / ENTRY / "lapg-gpomdp" / f"seed{seed}"


# ------------------------------------------------------------------------------------ item 1: code in configs
def test_pickle_loader_callback_is_refused_before_it_runs(tmp_path: Path, capsys) -> None:
    marker = tmp_path / "PWNED"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(Marker(str(marker))))
    path = conf(tmp_path, f"""\
      callback:
        - stable_baselines3.common.save_util.load_from_pkl: {{path: {evil}}}
    """)
    assert train(path, tmp_path / "logs") == 2
    err = one_line_error(capsys)
    assert "load_from_pkl" in err and "not a subclass of stable_baselines3.common.callbacks.BaseCallback" in err
    assert not marker.exists()
    assert not (tmp_path / "logs").exists()  # refused while validating, before any run directory exists


def test_pickle_writer_is_refused_and_writes_nothing(tmp_path: Path) -> None:
    target = tmp_path / "written.pkl"
    for key in ("callback", "env_wrapper", "vec_env_wrapper"):
        path = conf(tmp_path, f"  {key}:\n    - stable_baselines3.common.save_util.save_to_pkl: {{path: {target}}}\n")
        with pytest.raises(ConfigError, match=rf"{key} 'stable_baselines3.common.save_util.save_to_pkl' is refused: "
                                              "it is a function"):
            load_experiment(path, ENTRY, "lapg")
    assert not target.exists()


@pytest.mark.parametrize(("extra", "match"), [
    ("  vec_env_wrapper: stable_baselines3.common.vec_env.VecNormalize\n", "running statistics"),
    ("  vec_env_wrapper:\n    - stable_baselines3.common.vec_env.VecNormalize: {norm_reward: true}\n",
     "running statistics"),
    ("  env_wrapper: gymnasium.wrappers.NormalizeReward\n", "running statistics"),
    # right package, wrong kind: a VecEnv wrapper as a gym wrapper, a gym wrapper as a callback, a plain class
    ("  env_wrapper: sb3_lapg.wrappers.LearnerRewardScale\n", "not a subclass of gymnasium.core.Wrapper"),
    ("  callback: gymnasium.wrappers.TimeLimit\n", "not a subclass of stable_baselines3.common.callbacks"),
    ("  callback: stable_baselines3.common.logger.Logger\n", "not a subclass"),
    ("  vec_env_wrapper: sb3_lapg.validation.check_int\n", "it is a function"),
    # a __main__ module would run a program when imported
    ("  callback: sb3_lapg.zoo.__main__.main\n", "only public names"),
    ("  env_wrapper: os.system\n", "outside the allowed packages"),
    # a misspelt and a missing keyword argument are named
    ("  env_wrapper: {gymnasium.wrappers.TimeLimit: {max_episod_steps: 8}}\n", "unknown argument 'max_episod_steps'"),
    ("  env_wrapper: gymnasium.wrappers.TimeLimit\n", "needs the argument 'max_episode_steps'"),
    ("  callback: {stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes: {max_episode: 1}}\n",
     "unknown argument 'max_episode'"),
])
def test_dotted_paths_must_name_a_class_of_the_right_kind(tmp_path: Path, extra: str, match: str,
                                                         monkeypatch) -> None:
    imported = []
    real_import = importlib.import_module
    monkeypatch.setattr(importlib, "import_module", lambda name, *a: imported.append(name) or real_import(name, *a))
    with pytest.raises(ConfigError, match=match) as info:
        load_experiment(conf(tmp_path, extra), ENTRY, "lapg")
    assert "\n" not in str(info.value)
    assert not any("__main__" in name or name.startswith("os") for name in imported)


def test_allowed_classes_and_factories_still_work(tmp_path: Path) -> None:
    path = conf(tmp_path, """\
      env_wrapper: {gymnasium.wrappers.TimeLimit: {max_episode_steps: 8}}
      vec_env_wrapper: [{sb3_lapg.zoo.wrappers.learner_reward_scales: {reward_scales: [1.0, 0.5]}}]
      callback: [{stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes: {max_episodes: 1000}}]
    """)
    exp = load_experiment(path, ENTRY, "lapg")
    env = exp.make_env(seed=0)
    assert list(env.reward_scales) == [1.0, 0.5] and env.get_attr("spec")[0].max_episode_steps == 8
    assert type(exp.make_callbacks()[0]).__name__ == "StopTrainingOnMaxEpisodes"


# --------------------------------------------------------------------------------- item 3: alias bombs, repr
BILLION_LAUGHS = """\
a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]
b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]
d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]
e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]
f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]
g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]
h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]
i: &i [*h, *h, *h, *h, *h, *h, *h, *h, *h]
CartPole-v1:
  n_envs: *i
"""


def test_billion_laughs_is_refused_with_a_short_message(tmp_path: Path, capsys) -> None:
    path = conf(tmp_path, base=BILLION_LAUGHS)
    with pytest.raises(ConfigError, match=r"conf.yml:1: invalid YAML: anchors and aliases") as info:
        read_config_file(path)
    assert len(str(info.value)) < 300
    assert train(path, tmp_path / "logs") == 2
    assert len(one_line_error(capsys)) < 300
    # an alias alone, and in a -params value, are refused as well
    with pytest.raises(ConfigError, match="anchors and aliases"):
        read_config_file(conf(tmp_path, "  gamma: &g 0.9\n  xi: *g\n"))
    with pytest.raises(ConfigError, match="anchors and aliases"):
        parse_override("net:&a [1]")


def test_oversized_and_binary_files_are_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.yml"
    big.write_bytes(b"CartPole-v1:\n  n_envs: 2\n" + b"#" * (1 << 20))
    with pytest.raises(ConfigError, match=r"is larger than 1048576 bytes"):
        read_config_file(str(big))
    binary = tmp_path / "binary.yml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        read_config_file(str(binary))
    deep = tmp_path / "deep.yml"
    deep.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="deep.yml"):
        read_config_file(str(deep))


@pytest.mark.parametrize(("extra", "size"), [
    ("  gamma: {}\n", 200_000),
    ("  policy: {}\n", 200_000),
    ("  {}: 1\n", 1000),  # YAML's longest plain key is 1024 characters
    ("  env_kwargs: {{{}: 1}}\n", 1000),
    ("  env_wrapper: {}\n", 200_000),
    ("  policy_kwargs: \"dict(net_arch={})\"\n", 200_000),
    ("  policy_kwargs: \"dict(net_arch=[1], x={})\"\n", 200_000),
])
def test_long_values_are_shortened_in_messages(tmp_path: Path, extra: str, size: int) -> None:
    with pytest.raises(ConfigError) as info:
        load_experiment(conf(tmp_path, extra.format("A" * size)), ENTRY, "lapg")
    # the value is shortened; the rest of the line is the list of allowed keys
    assert len(str(info.value)) < 800 and "AAAA" in str(info.value)


# --------------------------------------------------------------------------- item 4: types, sizes, OS errors
@pytest.mark.parametrize(("extra", "match"), [
    ("  gamma: high\n", r"conf.yml:7: gamma='high' is invalid: it must be a finite number"),
    ("  xi: big\n", r"xi='big' is invalid: it must be a finite number or null"),
    ("  sigma2: null\n", r"sigma2=None is invalid: it must be a finite number or 'batch'"),
    ("  gamma: true\n", r"gamma=True is invalid"),  # a bool is not a number
    ("  D: 2.5\n", r"D=2.5 is invalid: it must be an integer"),
    ("  D: yes\n", r"D=True is invalid: it must be an integer"),
    ("  baseline: 1\n", r"baseline=1 is invalid: allowed values are True, False"),
    ("  estimator: 3\n", r"estimator=3 is invalid: it must be a string"),
    ("  sigma2_coef: .inf\n", r"sigma2_coef=inf is invalid"),
    ("  learning_rate: lin_1e999\n", r"learning_rate='lin_1e999' is invalid"),
    ("  n_envs: true\n", r"n_envs=True is invalid"),
    # caps, stated in the message
    ("  n_envs: 100000000\n", rf"n_envs=100000000 is invalid: it must be an integer in \[1, {MAX_N_ENVS}\]"),
    ("  n_timesteps: 1e15\n", rf"n_timesteps=.* is invalid: it must be an integer in \[1, {MAX_N_TIMESTEPS}\]"),
    ("  n_steps: 100000000\n", rf"n_steps=100000000 is invalid: it must be an integer <= {MAX_N_STEPS}"),
    ("  n_steps: 900000\n  n_envs: 4000\n", r"rollout rows per iteration; at most"),
    ("  D: 10000000\n", r"D=10000000 is invalid: it must be an integer <= 1000000"),
    ("  policy_kwargs: {net_arch: [1000000000000]}\n", rf"width 1000000000000 is invalid: .*\[1, {MAX_LAYER_WIDTH}\]"),
    ("  policy_kwargs: {net_arch: [8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8,"
     " 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8,"
     " 8]}\n", r"net_arch has 65 layers; at most 64"),
    ("  policy_kwargs: {net_arch: {pi: [65536, 65536], vf: [8]}}\n", r"net_arch\['pi'\]=.* weights"),
    ("  policy_kwargs: {net_arch: [true]}\n", r"must be a list of layer widths"),
])
def test_wrong_types_and_sizes_name_the_key(tmp_path: Path, extra: str, match: str, capsys) -> None:
    path = conf(tmp_path, extra)
    with pytest.raises(ConfigError, match=match) as info:
        load_experiment(path, ENTRY, "lapg")
    assert "\n" not in str(info.value) and str(info.value).startswith(path)
    assert train(path, tmp_path / "logs") == 2
    one_line_error(capsys)


def test_constructor_errors_become_one_line_config_errors(tmp_path: Path, capsys) -> None:
    # the types are right, the values out of range or of the wrong kind: the constructors' checks, named
    for extra, match in (("  gamma: 2\n", "gamma=2"), ("  estimator: natural\n", "estimator"),
                         ("  policy_kwargs: {features_extractor_kwargs: 5}\n", "conf.yml:1:"),
                         ("  env_kwargs: {max_episode_steps: abc}\n", "env_kwargs")):
        assert train(conf(tmp_path, extra), tmp_path / "logs", "--overwrite") == 2
        assert match in one_line_error(capsys)


@pytest.mark.parametrize(("argv", "match"), [
    (["-params", "gamma:abc"], "-params: gamma='abc' is invalid: it must be a finite number"),
    (["--hp", "gamma:abc"], "-params: gamma='abc' is invalid"),  # --hp is an alias of -params
    (["-params", "n_steps:true"], "-params: n_steps=True is invalid"),
    (["-params", "policy_kwargs:{net_arch: [100000000]}"], "width 100000000 is invalid"),
    (["--device", "nope"], "--device 'nope' is invalid"),
    (["-n", "0"], "--n-timesteps 0 is invalid"),
    (["-n", str(10**13)], f"--n-timesteps {10**13} is invalid: it must be an integer in [1, {MAX_N_TIMESTEPS}]"),
    (["--seed", "-1"], "--seed -1 is invalid"),
    (["--jobs", "0"], "--jobs 0 is invalid"),
    (["--checkpoint-freq", "0"], "--checkpoint-freq 0 is invalid"),
])
def test_bad_flags_are_one_line(tmp_path: Path, argv: list[str], match: str, capsys) -> None:
    assert train(conf(tmp_path), tmp_path / "logs", *argv) == 2
    assert match in one_line_error(capsys)
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(("argv", "match"), [
    (["--iterations", "0"], "--iterations 0 is invalid: it must be an integer in [1, 10000]"),
    (["--seed", "-3"], "--seed -3 is invalid"),
    (["--iterations", "many"], "invalid int value: 'many'"),
])
def test_demo_flags_are_one_line(argv: list[str], match: str, capsys) -> None:
    assert demo_main(argv) == 2  # every front end's usage status (sb3_lapg.frontend)
    assert match in one_line_error(capsys, "python -m sb3_lapg.demo")


def test_output_folder_errors_are_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    path = conf(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert train(path, blocker / "logs") == 2  # a file where the folder should be: a real OS error
    assert "Not a directory" in one_line_error(capsys)

    real_makedirs = os.makedirs

    def read_only(name, *args, **kwargs):
        if str(tmp_path / "ro") in str(name):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(name))
        return real_makedirs(name, *args, **kwargs)

    monkeypatch.setattr(os, "makedirs", read_only)  # root ignores chmod, so the read-only mount is simulated
    assert train(path, tmp_path / "ro") == 2
    err = one_line_error(capsys)
    assert "Read-only file system" in err and str(tmp_path / "ro") in err


def test_full_disk_keeps_the_last_good_checkpoint(tmp_path: Path, capsys, monkeypatch) -> None:
    """A model save that fails half-way (ENOSPC) is one line, status 2, and leaves the previous checkpoint whole."""
    real_save = LAPG.save
    calls = []

    def save(self, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 1:
            return real_save(self, path, *args, **kwargs)
        path.write(b"half a zip")  # what a full disk leaves behind, before the error
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(LAPG, "save", save)
    folder = tmp_path / "logs"
    assert train(conf(tmp_path), folder, "--checkpoint-freq", "1") == 2
    assert "No space left on device" in one_line_error(capsys)
    directory = run_dir(folder)
    monkeypatch.setattr(LAPG, "save", real_save)
    assert LAPG.load(directory / "checkpoint.zip").communication.n_iterations == 1
    assert sorted(p.name for p in directory.iterdir()) == [".lock", "checkpoint.zip", "communication.csv",
                                                            "config.yml", "trigger.csv"]


# ------------------------------------------------------------------------ item 5: runs clobbering each other
def test_a_locked_run_directory_is_refused(tmp_path: Path, capsys) -> None:
    path, folder = conf(tmp_path), tmp_path / "logs"
    directory = run_dir(folder)
    directory.mkdir(parents=True)
    with run_lock(str(directory)):  # another run of this process holds it
        assert train(path, folder) == 2
        assert "is in use by another sb3-lapg run" in one_line_error(capsys)
    assert not (directory / "communication.csv").exists()
    # another process holds it: the same, and the lock goes with the process
    lock = directory / ".lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
         "fcntl.flock(fd, fcntl.LOCK_EX); os.ftruncate(fd, 0); os.write(fd, b'4242'); print('locked', flush=True); "
         "sys.stdin.read()",
         str(lock)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert train(path, folder) == 2
        assert "(pid '4242')" in one_line_error(capsys)
    finally:
        holder.stdin.close()
        holder.wait(30)
    assert train(path, folder) == 0
    assert len((directory / "communication.csv").read_text().splitlines()) == 1 + 2
    fd = os.open(lock, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released after the run
    finally:
        os.close(fd)


def test_duplicate_seeds_run_once_with_a_note(tmp_path: Path, capsys) -> None:
    assert train(conf(tmp_path), tmp_path / "logs", "--seed", "0", "0", "1", "0") == 0
    err = capsys.readouterr().err
    assert "note: --seed 0 given more than once; each seed runs once" in err
    for seed in (0, 1):
        rows = (run_dir(tmp_path / "logs", seed) / "communication.csv").read_text().splitlines()
        assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


def test_torchrun_refuses_to_overwrite_a_run(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "dist"
    argv = ["--simulate", "--algo", "lapg", "--env", "CartPole-v1", "--n-learners", "2", "--n-timesteps", "128",
            "-params", "n_steps:32", "learning_rate:0.01", "-f", str(folder), "--checkpoint-freq", "1"]
    assert torchrun_main(argv) == 0
    checkpoint = (folder / "checkpoint.zip").read_bytes()
    capsys.readouterr()
    assert torchrun_main(argv) == 2
    assert "already holds a run (checkpoint.zip, traffic.csv); pass --resume" in one_line_error(capsys,
                                                                                                  "sb3_lapg.torchrun")
    assert (folder / "checkpoint.zip").read_bytes() == checkpoint
    assert torchrun_main([*argv, "--overwrite", "--hp", "n_steps=16"]) == 0  # -params wins over --hp
    assert len((folder / "traffic.csv").read_text().splitlines()) == 1 + 2


@pytest.mark.parametrize(("argv", "match"), [
    (["-params", "gamma:abc"], "-params gamma='abc' is invalid: it must be a finite number"),
    (["--hp", "n_steps=true"], "--hp n_steps=True is invalid: it must be an integer"),
    (["-params", "xi:.nan"], "-params xi=nan is invalid"),
    (["-params", "n_steps:&a 3"], "anchors and aliases"),
    (["--device", "nope"], "--device 'nope' is invalid"),
    (["--checkpoint-freq", "0"], "--checkpoint-freq 0 is invalid"),
    (["--seed", str(2**40)], "--seed 1099511627776 is invalid: it must be an integer in [0, 4294967295]"),
    (["--n-learners", "100000"], "M=100000 is invalid: it must be an integer in [1, 4096]"),
    (["-f", "{file}/run"], "Not a directory"),
])
def test_torchrun_user_and_os_errors_are_one_line(tmp_path: Path, argv: list[str], match: str, capsys) -> None:
    (tmp_path / "file").write_text("")
    base = ["--simulate", "--algo", "lapg", "--env", "CartPole-v1", "--n-learners", "2", "--n-timesteps", "64",
            "-f", str(tmp_path / "run"), "-params", "n_steps:32"]
    argv = [a.replace("{file}", str(tmp_path / "file")) for a in argv]
    for flag in ("--n-learners", "-f"):
        if flag in argv:
            i = base.index(flag)
            del base[i:i + 2]
    if argv[0] == "-params":  # one -params list
        base = base[:-2]
        argv = [*argv, "n_steps:32"] if "n_steps" not in argv[1] else argv
    assert torchrun_main([*base, *argv]) == 2
    assert match in one_line_error(capsys, "sb3_lapg.torchrun")


# ----------------------------------------------------------------------- item 6: resume with changed settings
def test_resume_with_changed_hyperparameters_is_refused(tmp_path: Path, capsys) -> None:
    path, folder = conf(tmp_path), tmp_path / "logs"
    assert train(path, folder, "-n", "200") == 0
    capsys.readouterr()
    assert train(path, folder, "--resume", "-n", "400", "-params", "gamma:0.5", "n_steps:50") == 2
    err = one_line_error(capsys)
    assert "--resume: the hyper-parameters differ from the run's config.yml: gamma (unset -> 0.5)" in err
    assert "n_steps" not in err  # unchanged keys are not listed
    # the file itself changed
    edited = conf(tmp_path, "  D: 3\n", name="edited.yml")
    assert train(edited, folder, "--resume", "-n", "400") == 2
    assert "D (unset -> 3)" in one_line_error(capsys)
    # unchanged settings and a larger budget continue the run
    assert train(path, folder, "--resume", "-n", "400") == 0
    model = LAPG.load(run_dir(folder) / "model.zip")
    assert model.communication.n_iterations == 4 and model.gamma == pytest.approx(0.99)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(N=10**9), r"N=1000000000 is invalid: it must be an integer in \[1, 256\]"),
    (dict(n_copies=10**8), r"n_copies=100000000 is invalid"),
])
def test_cooperative_navigation_sizes_are_capped(kwargs: dict, match: str) -> None:
    from sb3_lapg.envs import cooperative_navigation_v0

    with pytest.raises(ValueError, match=match):
        cooperative_navigation_v0.agent_vec_env(**kwargs)

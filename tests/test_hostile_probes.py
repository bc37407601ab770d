"""The probes of the hostile-input review that did not hold (issue 22, items 3 to 6), each a test named after it:
huge rewards, sizes before allocation, YAML size, torchrun flags and secrets, concurrent runs, and the messages."""

from __future__ import annotations

import fcntl
import os
import re
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.cli import main as train_main
from sb3_lapg.config import ConfigError, load_experiment, read_config_file
from sb3_lapg.limits import MAX_GRADIENT_NORM, MAX_YAML_NODES
from sb3_lapg.torchrun.auth import MAX_SECRET_FILE_NBYTES, SECRET_ENV, MessageAuth, read_secret
from sb3_lapg.torchrun.cli import main as torchrun_main

ENTRY = "CartPole-v1"
BASE = "CartPole-v1:\n  n_envs: 2\n  n_timesteps: 64\n  n_steps: 16\n  policy_kwargs: {net_arch: [8]}\n"


def conf(tmp_path: Path, extra: str = "") -> str:
    path = tmp_path / "conf.yml"
    path.write_text(BASE + extra)
    return str(path)


def train(tmp_path: Path, extra: str = "", *flags: str) -> int:
    return train_main(["train", "--algo", "lapg", "--env", ENTRY, "-conf", conf(tmp_path, extra), "-f",
                       str(tmp_path / "logs"), "--log-every", "0", *flags])


def one_line(capsys: pytest.CaptureFixture[str], prog: str = "sb3-lapg") -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def adam_state(model) -> list[th.Tensor]:
    return [v for s in model.policy.optimizer.state.values() for v in s.values() if th.is_tensor(v)]


# ------------------------------------------------------------------------------------- item 3: huge numbers
@pytest.mark.parametrize("baseline", [False, "critic"])
def test_rewards_of_1e30_keep_theta_adam_and_checkpoint_finite_and_theta_moving(baseline, tmp_path: Path) -> None:
    """The probe: rewards of 1e30 overflowed Adam's second moment, θ froze and the run exited 0. Now the step is
    bounded (MAX_GRADIENT_NORM, with a warning): θ keeps moving, Adam's state, the critic and the saved file stay
    finite, and the file loads."""
    env = make_vec_env(ENTRY, n_envs=2, seed=0, wrapper_class=gym.wrappers.TransformReward,
                       wrapper_kwargs={"func": lambda r: r * 1e30})
    model = LAPG("MlpPolicy", env, n_steps=32, seed=0, baseline=baseline, policy_kwargs={"net_arch": [8]})
    with pytest.warns(UserWarning, match="MAX_GRADIENT_NORM"):
        model.learn(2 * 32 * 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        before = model.parameter_vector()
        model.learn(2 * 32 * 2, reset_num_timesteps=False)
    after = model.parameter_vector()
    assert bool(th.isfinite(after).all()) and not th.equal(before, after)  # not frozen
    assert all(bool(th.isfinite(v).all()) for v in adam_state(model))
    if model.critics is not None:
        assert all(bool(th.isfinite(p).all()) for p in model.critics.parameters())
    model.save(tmp_path / "huge.zip")
    loaded = LAPG.load(tmp_path / "huge.zip")
    assert th.equal(loaded.parameter_vector(), after)


def test_the_gradient_bound_is_far_above_ordinary_gradients() -> None:
    """Ordinary runs never reach the bound (so the golden traces are unchanged): CartPole's gradients are O(10^2)."""
    model = LAPG("MlpPolicy", ENTRY, n_envs=2, n_steps=64, seed=0)
    model.learn(2 * 64 * 3)
    assert float(model.lagged_gradients.sum(0).norm()) < MAX_GRADIENT_NORM / 1e9


# ------------------------------------------------------------------------------------- item 4: sizes
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"n_envs": 256, "policy_kwargs": {"net_arch": [10000, 10000]}}, "the learners' gradients"),
    ({"n_envs": 2, "critic_kwargs": {"net_arch": [65536, 65536, 65536]}}, "the learners' critics"),
])
def test_n_envs_256_x_net_arch_10000_and_critic_65536_cubed_are_refused_before_allocation(kwargs, match) -> None:
    with pytest.raises(ValueError, match=f"would allocate about .* GiB, more than the limit .*{match}"):
        LAPG("MlpPolicy", ENTRY, **kwargs)


def test_the_size_limit_is_overridable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SB3_LAPG_MAX_MODEL_BYTES", "1000")
    with pytest.raises(ValueError, match="SB3_LAPG_MAX_MODEL_BYTES"):
        LAPG("MlpPolicy", ENTRY, n_envs=2)
    monkeypatch.setenv("SB3_LAPG_MAX_MODEL_BYTES", "nonsense")
    with pytest.raises(ValueError, match=r"\$SB3_LAPG_MAX_MODEL_BYTES='nonsense' is invalid"):
        LAPG("MlpPolicy", ENTRY, n_envs=2)


def test_a_yaml_list_of_1_mib_is_refused_quickly(tmp_path: Path) -> None:
    path = tmp_path / "big.yml"
    path.write_text("CartPole-v1:\n  n_envs: 2\n  env_kwargs: {xs: [" + ",".join(["1"] * 400_000) + "]}\n")
    assert path.stat().st_size < 1 << 20
    start = time.monotonic()
    with pytest.raises(ConfigError, match=f"more than {MAX_YAML_NODES} YAML nodes"):
        read_config_file(str(path))
    assert time.monotonic() - start < 60  # it took 34 s and 650 MB before; now it stops at the node limit


# ------------------------------------------------------------------------------------- item 5: torchrun
TORCHRUN = ["--algo", "distpg", "--env", ENTRY, "--n-learners", "2", "-n", "256", "--simulate"]


@pytest.mark.parametrize(("flags", "match"), [
    (["--torch-threads", "100000"], "--torch-threads 100000 is invalid: it must be an integer in [1, 1024]"),
    (["--learner-timeout-s", "1e308"], "--learner-timeout-s 1e+308 is invalid"),
    (["--controller-timeout-s", "1e308"], "--controller-timeout-s 1e+308 is invalid"),
    (["--link-latency-ms", "1e12"], "--link-latency-ms 1000000000000.0 is invalid"),
    (["--link-bandwidth-mbps", "1e300"], "--link-bandwidth-mbps 1e+300 is invalid"),
    (["--checkpoint-freq", str(10**12)], "--checkpoint-freq 1000000000000 is invalid"),
    (["-v", "7"], "--verbose 7 is invalid"),
])
def test_torch_threads_100000_and_timeouts_of_1e308_are_refused(flags, match, tmp_path: Path, capsys) -> None:
    assert torchrun_main([*TORCHRUN, "-f", str(tmp_path / "run"), *flags]) == 2
    assert match in one_line(capsys, "sb3_lapg.torchrun")


def test_empty_sb3_lapg_secret_is_refused_not_no_authentication(tmp_path: Path, monkeypatch, capsys) -> None:
    with pytest.raises(ValueError, match=rf"\${SECRET_ENV} is invalid: the secret has 0 bytes"):
        read_secret(None, {SECRET_ENV: ""})
    monkeypatch.setenv(SECRET_ENV, "")
    assert torchrun_main([*TORCHRUN, "-f", str(tmp_path / "run")]) == 2
    assert "the secret has 0 bytes" in one_line(capsys, "sb3_lapg.torchrun")
    assert read_secret(None, {}) is None  # unset: no authentication, as documented


def test_secret_file_dev_zero_is_refused_without_reading_it_whole() -> None:
    with pytest.raises(ValueError, match=f"holds more than {MAX_SECRET_FILE_NBYTES} bytes"):
        read_secret("/dev/zero", {})


def test_learner_without_or_with_another_secret_gets_one_line_naming_the_cause() -> None:
    right, other = MessageAuth(b"0123456789abcdef0123"), MessageAuth(b"another secret, long enough")
    none = MessageAuth(None)
    assert right.mismatch(right.proof()) is None and none.mismatch(none.proof()) is None
    assert "this learner has none" in none.mismatch(right.proof())
    assert "differs from the controller's" in other.mismatch(right.proof())
    assert "runs without a secret but this learner has one" in right.mismatch(none.proof())
    assert b"0123456789" not in right.proof()  # the proof is an HMAC, never the secret


def test_learners_without_and_with_a_wrong_secret_over_gloo_stop_with_one_line(tmp_path: Path) -> None:
    """Real processes: rank 2 has no secret, rank 3 another one. Before, rank 2 died in gloo with SIGABRT and no
    hint. Now each exits 1 with one line naming the cause; the controller finishes with the honest learner."""
    from sb3_lapg.torchrun.launch import spawn_local

    secret, wrong = tmp_path / "secret", tmp_path / "wrong"
    secret.write_bytes(b"0123456789abcdef0123456789abcdef")
    wrong.write_bytes(b"a different secret of 32 bytes!!")
    argv = ["--algo", "distpg", "--env", ENTRY, "-n", str(3 * 64 * 2), "-f", str(tmp_path / "run"), "--hp",
            "n_steps=64", "--learner-timeout-s", "20"]
    base = [sys.executable, "-m", "sb3_lapg.torchrun"]
    job = spawn_local([*argv, "--secret-file", str(secret)], 4, tmp_path / "out",
                      commands={2: [*base, *argv], 3: [*base, *argv, "--secret-file", str(wrong)]})
    try:
        codes = job.wait(240)
    finally:
        job.kill()
    assert codes[0] == 0 and codes[1] == 0 and codes[2] == 1 and codes[3] == 1, (codes, job.output(0)[-2000:])
    assert "learner 1 (rank 2): error: the controller authenticates messages with a secret but this learner has " \
           "none" in job.output(2)
    assert "learner 2 (rank 3): error: this learner's secret differs from the controller's" in job.output(3)
    for rank in (2, 3):
        assert "Traceback" not in job.output(rank) and "SIGABRT" not in job.output(rank)


def test_two_simulate_runs_into_one_folder_are_refused_and_overwrite_spares_the_live_run(tmp_path: Path,
                                                                                        capsys) -> None:
    """The probe: two runs into one -f folder spliced traffic.csv, and --overwrite deleted a live run. The run
    lock of train now guards torchrun and --simulate: a held lock refuses the second run, --overwrite included."""
    run = tmp_path / "run"
    assert torchrun_main([*TORCHRUN, "-f", str(run)]) == 0
    capsys.readouterr()
    before = (run / "traffic.csv").read_bytes()
    fd = os.open(run / ".lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a live run holds it
    try:
        for extra in ([], ["--overwrite"], ["--resume"]):
            assert torchrun_main([*TORCHRUN, "-f", str(run), *extra]) == 2
            assert "is in use by another sb3-lapg run" in one_line(capsys, "sb3_lapg.torchrun")
    finally:
        os.close(fd)
    assert (run / "traffic.csv").read_bytes() == before and (run / "checkpoint.zip").exists()


def test_partial_files_of_a_killed_run_are_removed_at_the_next_start(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    stale = run / ".checkpoint.zip.abc123.partial"
    stale.write_bytes(b"half a checkpoint")
    assert torchrun_main([*TORCHRUN, "-f", str(run)]) == 0
    assert not stale.exists()
    assert not [p for p in run.iterdir() if p.name.endswith(".partial")]


def test_reordering_params_keeps_the_resume_fingerprint(tmp_path: Path, capsys) -> None:
    run = str(tmp_path / "run")
    first = [*TORCHRUN, "-f", run, "-params", "n_steps:32", "learning_rate:0.01"]
    assert torchrun_main(first) == 0
    again = [*TORCHRUN, "-f", run, "-params", "learning_rate:0.01", "n_steps:32", "--resume"]
    assert torchrun_main(again) == 0, capsys.readouterr().err
    changed = [*TORCHRUN, "-f", run, "-params", "learning_rate:0.02", "n_steps:32", "--resume"]
    assert torchrun_main(changed) == 2
    assert "hyperparams" in one_line(capsys, "sb3_lapg.torchrun")


class NanReward(gym.Wrapper):
    """CartPole whose fifth reward is NaN."""

    # a plain dict: gymnasium 1.0's make() reads the entry point's class attribute, where Wrapper's is not a dict
    metadata = {"render_modes": []}

    def __init__(self, **kwargs) -> None:
        super().__init__(gym.make(ENTRY))
        self.steps = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, float("nan") if self.steps == 5 else reward, terminated, truncated, info


def test_a_nan_reward_in_a_torchrun_learner_is_one_line(tmp_path: Path, capsys) -> None:
    """The learner's NonFiniteError is one line naming the learner and the reward in --simulate (in a real run the
    learner stops with one line and the controller goes on: sb3_lapg.torchrun.cli._run_learner)."""
    if "NanRewardCartPole-v0" not in gym.registry:
        gym.register("NanRewardCartPole-v0", entry_point=NanReward)
    argv = [*TORCHRUN, "-f", str(tmp_path / "run")]
    argv[argv.index(ENTRY)] = "NanRewardCartPole-v0"
    assert torchrun_main(argv) == 2
    line = one_line(capsys, "sb3_lapg.torchrun")
    # every learner's env returns NaN; the learners run in threads, so which one fails first is a race
    assert "non-finite reward" in line and re.search(r"learner \d+ at iteration 1", line), line


# ------------------------------------------------------------------------------------- item 6: messages
def test_wrapper_kwargs_of_the_wrong_type_are_one_line(tmp_path: Path, capsys) -> None:
    extra = "  vec_env_wrapper: {stable_baselines3.common.vec_env.VecMonitor: {filename: 5}}\n"
    assert train(tmp_path, extra) == 2
    assert "vec_env_wrapper" in one_line(capsys)


@pytest.mark.parametrize("extra", [
    '  callback: {stable_baselines3.common.callbacks.CheckpointCallback: {save_freq: "x", save_path: cb}}\n',
    '  callback: {stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes: {max_episodes: "x"}}\n',
])
def test_callback_kwargs_of_the_wrong_type_are_one_line(extra: str, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the callback's save_path is relative: it must not land in the checkout
    assert train(tmp_path, extra) == 2
    line = one_line(capsys)
    assert "callback" in line and "failed in on_step: TypeError" in line


def test_broken_process_pool_under_jobs_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    from concurrent.futures.process import BrokenProcessPool

    import sb3_lapg.cli as cli

    class Dying:
        def __init__(self, *args, **kwargs) -> None:
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            return None

        def map(self, fn, specs):
            raise BrokenProcessPool("A process in the process pool was terminated abruptly")

    monkeypatch.setattr(cli, "ProcessPoolExecutor", Dying)
    code = train(tmp_path, "", "--seed", "0", "1", "--jobs", "2")
    assert code == 1
    assert "a training process of --jobs 2 died" in one_line(capsys)


def test_nested_1e_3_is_read_as_a_number(tmp_path: Path) -> None:
    experiment = load_experiment(conf(tmp_path, "  critic_kwargs: {learning_rate: 1e-3, net_arch: [8]}\n"), ENTRY,
                                 "lapg")
    assert experiment.hyperparams["critic_kwargs"]["learning_rate"] == pytest.approx(1e-3)


def test_stats_window_size_minus_1_is_refused_by_name(tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="stats_window_size=-1 is invalid"):
        LAPG("MlpPolicy", ENTRY, n_envs=2, stats_window_size=-1)
    assert train(tmp_path, "  stats_window_size: -1\n") == 2
    assert "stats_window_size=-1" in one_line(capsys)


@pytest.mark.parametrize("extra", ["  policy_kwargs: {net_arch: lin_0}\n", '  policy_kwargs: "dict(net_arch=lin_0)"\n',
                                   "  learning_rate: lin_0\n", "  learning_rate: lin_-1\n"])
def test_net_arch_given_as_lin_0_is_refused(extra: str, tmp_path: Path, capsys) -> None:
    """``lin_0`` (RL Zoo's linear schedule from 0) is refused as a net_arch and as a learning rate, which would be 0
    throughout: a run that learns nothing and exits 0."""
    path = tmp_path / "c.yml"
    key = extra.split(":")[0].strip()
    path.write_text("".join(line + "\n" for line in BASE.splitlines() if not line.strip().startswith(key)) + extra)
    assert train_main(["train", "--algo", "lapg", "--env", ENTRY, "-conf", str(path), "-f", str(tmp_path / "l"),
                       "--log-every", "0"]) == 2
    assert "lin_" in one_line(capsys)


def test_overriding_env_id_would_train_into_the_wrong_folder_and_is_refused(tmp_path: Path, capsys) -> None:
    assert train(tmp_path, "", "-params", "env_id:Acrobot-v1") == 2
    assert "-params env_id:'Acrobot-v1' is refused" in one_line(capsys)
    assert not (tmp_path / "logs").exists()


def test_huge_numbers_from_files_never_reach_the_ledger(tmp_path: Path) -> None:
    """A ledger rebuilt from a file is the file's: its counters are checked (tests/corrupt_files.py covers the
    kinds); the ledger of a run with huge rewards records finite returns' statistics or NaN, never inf uploads."""
    env = make_vec_env(ENTRY, n_envs=2, seed=0, wrapper_class=gym.wrappers.TransformReward,
                       wrapper_kwargs={"func": lambda r: r * 1e30})
    model = LAPG("MlpPolicy", env, n_steps=32, seed=0, baseline=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(2 * 32 * 2)
    assert np.asarray(model.communication.uploads).dtype == bool
    assert np.isfinite(model.communication.uploads_per_learner).all()

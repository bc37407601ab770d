"""Distributed LAPG/DistPG: equivalence with the simulation and with LAPG.train(), measured traffic, the CLI.

The runs are small (M = 2 CartPole learners, 64 steps each, 6 iterations) and use loopback only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_lapg import LAPG
from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.torchrun import build_config, simulate
from sb3_lapg.torchrun.cli import main
from sb3_lapg.torchrun.controller import CHECKPOINT, Controller
from sb3_lapg.torchrun.factory import SpacesVecEnv, build_model, probe_spaces
from sb3_lapg.torchrun.launch import free_port
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.protocol import REPORT_NBYTES, header_nbytes, vector_nbytes
from sb3_lapg.torchrun.runlog import read_rows

M = 2
N_STEPS = 64
ITERATIONS = 6
# xi = 1 makes the trigger bite within a few iterations (uploads and skips both occur): see test assertions
# the paper's heavy-ball SGD and no baseline, the package defaults until 0.2 (the critics: tests below, and
# tests/test_distributed_critics.py)
PAPER = ["baseline=false", 'policy_kwargs={"optimizer_class": "SGD", "optimizer_kwargs": {"momentum": 0.6}}']
# the paper's rule (the package defaults are the same-sample test and the window-mean upload)
PAPER_RULE = ["innovation=stale", "upload=fresh"]
LAPG_HP = [f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=1", *PAPER, *PAPER_RULE]
# the same-sample innovation is smaller (the batch's noise cancels): xi = 0.1 makes it both upload and skip, with the
# fixed n_steps sampling it was chosen with (n_episodes=null; LAPG_HP runs the default whole episodes)
SAME_SAMPLE_BASE = [f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=0.1", "innovation=same_sample", "is_clip=5",
                    *PAPER, "n_episodes=null"]
SAME_SAMPLE_HP = [*SAME_SAMPLE_BASE, "upload=fresh"]
RUN_TIMEOUT_S = 90


def run_args(algo: str, logdir: Path, *extra: str, hp: list[str] | None = None) -> list[str]:
    return ["--algo", algo, "--env", "CartPole-v1", "--n-timesteps", str(M * N_STEPS * ITERATIONS), "--seed", "3",
            "-f", str(logdir), "--hp", *(LAPG_HP if hp is None else hp), *extra]


def config_for(algo: str, logdir: Path, hp: list[str] | None = None, **options):
    return build_config(algo=algo, env_id="CartPole-v1", n_learners=M, n_timesteps=M * N_STEPS * ITERATIONS, seed=3,
                        conf_file=None, config_name=None, hp=LAPG_HP if hp is None else hp, logdir=str(logdir),
                        **options)


def torchrun(args: list[str], cwd: Path, *launcher: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    """``torchrun --nproc-per-node M+1 -m sb3_lapg.torchrun <args>`` on loopback, a free port; always reaped."""
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(M + 1), "--master-addr",
               "127.0.0.1", "--master-port", str(free_port()), *launcher, "-m", "sb3_lapg.torchrun", *args]
    proc = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"torchrun did not finish in {timeout} s:\n{err[-3000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


def load(logdir: Path, hp: list[str] | None = None) -> AggregatedPolicyGradient:
    config = config_for("lapg", logdir, hp=hp)
    return Controller(config, str(logdir / CHECKPOINT)).model


def masks(rows: list[dict[str, str]], column: str = "upload_mask") -> list[str]:
    return [row[column] for row in rows]


# ------------------------------------------------------------------------------------------ fixtures: runs
def _distributed_and_simulated(tmp_path_factory: pytest.TempPathFactory, name: str,
                               hp: list[str] | None = None) -> dict:
    """One LAPG config, distributed (torchrun, 3 processes) and simulated (one process)."""
    root = tmp_path_factory.mktemp(name)
    done = torchrun(run_args("lapg", root / "dist", hp=hp), root)
    assert done.returncode == 0, done.stderr[-3000:]
    simulate(config_for("lapg", root / "sim", hp=hp))
    return {"dist": root / "dist", "sim": root / "sim", "stdout": done.stdout}


@pytest.fixture(scope="module")
def lapg_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The paper's rule."""
    return _distributed_and_simulated(tmp_path_factory, "lapg")


@pytest.fixture(scope="module")
def same_sample_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """LAPG with innovation=same_sample."""
    return _distributed_and_simulated(tmp_path_factory, "same_sample", SAME_SAMPLE_HP)


WINDOW_HP = [*SAME_SAMPLE_BASE, "upload=window_mean"]


@pytest.fixture(scope="module")
def window_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """LAPG with upload=window_mean (and the same-sample test)."""
    return _distributed_and_simulated(tmp_path_factory, "window", WINDOW_HP)


@pytest.fixture(scope="module")
def distpg_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("distpg")
    done = torchrun(run_args("distpg", root / "dist", hp=[f"n_steps={N_STEPS}", "learning_rate=0.002"]), root)
    assert done.returncode == 0, done.stderr[-3000:]
    return root / "dist"


# ------------------------------------------------------------------------------------------- equivalence
def test_distributed_run_equals_simulation(lapg_runs: dict[str, Path]) -> None:
    """Same seeds: the same upload decisions, bit-identical θ, lagged gradients, momentum and rule history."""
    dist_rows, sim_rows = read_rows(lapg_runs["dist"] / "traffic.csv"), read_rows(lapg_runs["sim"] / "traffic.csv")
    assert [int(r["iteration"]) for r in dist_rows] == list(range(1, ITERATIONS + 1))
    assert masks(dist_rows) == masks(sim_rows)
    pattern = masks(dist_rows)
    assert pattern[0] == "1" * M, "every learner uploads at k = 1"
    assert any(p != "1" * M for p in pattern[1:]) and any(p != "0" * M for p in pattern[1:]), (
        f"the config must make LAPG both skip and upload after k = 1 to test anything; got {pattern}")
    assert masks(dist_rows, "missed_mask") == ["0" * M] * ITERATIONS
    dist_model, sim_model = load(lapg_runs["dist"]), load(lapg_runs["sim"])
    assert th.equal(dist_model.parameter_vector(), sim_model.parameter_vector())
    assert th.equal(dist_model.lagged_gradients, sim_model.lagged_gradients)
    assert np.array_equal(dist_model.communication.uploads, sim_model.communication.uploads)
    assert np.array_equal(dist_model.rule.step_history, sim_model.rule.step_history)
    dist_momentum = dist_model.policy.optimizer.state_dict()["state"]
    sim_momentum = sim_model.policy.optimizer.state_dict()["state"]
    assert all(th.equal(dist_momentum[i]["momentum_buffer"], sim_momentum[i]["momentum_buffer"]) for i in sim_momentum)
    assert dist_model.num_timesteps == sim_model.num_timesteps == M * N_STEPS * ITERATIONS
    # θ moved: the comparison is not between two untouched initialisations
    config = config_for("lapg", lapg_runs["sim"])
    fresh = build_model(config, SpacesVecEnv(M, *probe_spaces(config)))
    assert not th.equal(fresh.parameter_vector(), dist_model.parameter_vector())


def test_same_sample_distributed_run_equals_simulation(same_sample_runs: dict[str, Path]) -> None:
    """innovation=same_sample over torch.distributed: the same decisions, bit-identical θ, lagged gradients and
    θ̂_m as the simulation; the traffic is that of the stale rule (no extra communication)."""
    dist_rows, sim_rows = (read_rows(same_sample_runs[key] / "traffic.csv") for key in ("dist", "sim"))
    pattern = masks(dist_rows)
    assert pattern == masks(sim_rows) and pattern[0] == "1" * M
    assert any(p != "1" * M for p in pattern[1:]) and any(p != "0" * M for p in pattern[1:]), pattern
    dist_model, sim_model = (load(same_sample_runs[key], SAME_SAMPLE_HP) for key in ("dist", "sim"))
    assert dist_model.innovation == "same_sample" and dist_model.is_clip == 5.0
    assert th.equal(dist_model.parameter_vector(), sim_model.parameter_vector())
    assert th.equal(dist_model.lagged_gradients, sim_model.lagged_gradients)
    assert th.equal(dist_model.anchor_parameters, sim_model.anchor_parameters)
    np.testing.assert_array_equal(dist_model.communication.uploads, sim_model.communication.uploads)
    p = dist_model.n_params
    down, up = _expected_bytes(dist_rows, p, rule_size=dist_model.D)
    assert [int(r["bytes_down"]) for r in dist_rows] == down and [int(r["bytes_up"]) for r in dist_rows] == up


def test_window_mean_distributed_run_equals_simulation(window_runs: dict[str, Path]) -> None:
    """upload=window_mean over torch.distributed: the same decisions and bit-identical θ and lagged gradients as the
    simulation; each learner's window reaches the checkpoint as its local state (sum, then count), the same in
    both; the gradient traffic is that of the plain upload (a window is never sent on its own)."""
    dist_rows, sim_rows = (read_rows(window_runs[key] / "traffic.csv") for key in ("dist", "sim"))
    pattern = masks(dist_rows)
    assert pattern == masks(sim_rows) and any(p != "1" * M for p in pattern[1:]), pattern
    dist_model, sim_model = (load(window_runs[key], WINDOW_HP) for key in ("dist", "sim"))
    assert dist_model.upload == "window_mean"
    assert th.equal(dist_model.parameter_vector(), sim_model.parameter_vector())
    assert th.equal(dist_model.lagged_gradients, sim_model.lagged_gradients)
    states = dist_model.learner_local_states
    assert states.shape == (M, dist_model.n_params + 1) and th.equal(states, sim_model.learner_local_states)
    counts = states[:, -1]
    assert bool(((counts >= 0) & (counts == counts.round())).all())
    down, up = _expected_bytes(dist_rows, dist_model.n_params, rule_size=dist_model.D)
    assert [int(r["bytes_down"]) for r in dist_rows] == down and [int(r["bytes_up"]) for r in dist_rows] == up


def test_only_the_controller_writes_the_run_directory(lapg_runs: dict[str, Path]) -> None:
    """Learners write nothing into -f: the run directory holds the controller's files only."""
    logdir = lapg_runs["dist"]
    top = sorted(path.name for path in logdir.iterdir())
    assert top == [".lock", "checkpoint.zip", "pids", "sb3", "traffic.csv"], top  # .lock: the run lock
    assert sorted(path.name for path in (logdir / "pids").iterdir()) == ["rank0"]


def _replay(config, rollouts: list[list], initial_theta: th.Tensor, states: list[th.Tensor] | None = None) -> LAPG:
    """Drive the single-process algorithm's train() with the learners' recorded rollouts (and, where the learners
    keep local state, their initial states, e.g. critics as the members of train()'s stacked one)."""
    model = build_model(config, SpacesVecEnv(config.n_learners, *probe_spaces(config)))
    model.set_parameter_vector(initial_theta.clone())
    for m, state in enumerate(states or []):
        model.load_local_state(state, member=m)
    model.set_logger(Logger(folder=None, output_formats=[]))
    buffer = model.rollout_buffer
    for k in range(len(rollouts[0])):
        buffer.reset()
        for m in range(config.n_learners):
            r = rollouts[m][k]
            buffer.observations[:, m] = r.observations[:, 0]
            buffer.actions[:, m] = r.actions[:, 0]
            buffer.rewards[:, m] = r.rewards[:, 0]
            buffer.episode_starts[:, m] = r.episode_starts[:, 0]
        model._last_episode_starts = np.concatenate([rollouts[m][k].last_dones for m in range(config.n_learners)])
        model.num_timesteps += config.n_learners * config.n_steps
        model._update_current_progress_remaining(model.num_timesteps, config.n_timesteps)
        model.train()
    return model


@pytest.mark.parametrize(("algo", "hp"), [
    ("lapg", LAPG_HP),
    ("lapg", [*LAPG_HP, "max_staleness=2", "movement=gradient"]),
    ("lapg", [f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=0", "sigma2=batch", "sigma2_coef=1", *PAPER]),
    ("distpg", [f"n_steps={N_STEPS}", "learning_rate=0.002", *PAPER]),
    ("lapg", [f"n_steps={N_STEPS}", "xi=1"]),  # the defaults: Adam, the local critics, movement='gradient'
    ("distpg", [f"n_steps={N_STEPS}"]),
    ("lapg", [*LAPG_HP, "baseline=true"]),
    ("lapg", SAME_SAMPLE_HP),
    ("lapg", [*SAME_SAMPLE_HP, "baseline=true", "estimator=reinforce", "max_staleness=3"]),
    ("lapg", [f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=1", *PAPER, "innovation=stale", "upload=window_mean"]),
    ("lapg", WINDOW_HP),
    ("lapg", [f"n_steps={N_STEPS}", "xi=0.1"]),  # the defaults: critics, the same-sample test, window-mean uploads
])
def test_controller_equals_single_process_train(tmp_path: Path, algo: str, hp: list[str]) -> None:
    """Given the learners' rollouts, the distributed code's decisions and θ are those of LAPG/DistPG.train()."""
    # the replay puts every learner's rollout in one (n_steps, M) buffer, so the rollouts must have one length: a
    # fixed n_steps (whole episodes give every learner its own length)
    config = config_for(algo, tmp_path, hp=[*hp, "n_episodes=null"])
    initial = Controller(config).model.parameter_vector()
    learners = [Learner(config, m) for m in range(M)]
    states = [learner.local_state() for learner in learners] if learners[0].local_state_size else None
    sim = simulate(config, record=True)
    single = _replay(config, [learner.rollouts for learner in sim.learners], initial, states)
    ours = sim.controller.model
    assert np.array_equal(single.communication.uploads, ours.communication.uploads)
    if algo == "lapg":
        assert 0 < ours.communication.uploads[1:].sum() < M * (ITERATIONS - 1), ours.communication.uploads
    th.testing.assert_close(ours.parameter_vector(), single.parameter_vector(), rtol=1e-5, atol=1e-7)
    # δ∇_m travels, and lagged + δ∇_m equals the fresh gradient up to one rounding at the lagged one's scale
    scale = float(single.lagged_gradients.abs().max())
    th.testing.assert_close(ours.lagged_gradients, single.lagged_gradients, rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(ours.rule.step_history if algo == "lapg" else 0,
                               single.rule.step_history if algo == "lapg" else 0, rtol=1e-5)
    assert not th.equal(ours.parameter_vector(), initial)
    # θ̂_m: the controller's record, the learners' own copies and train()'s agree
    th.testing.assert_close(ours.anchor_parameters, single.anchor_parameters, rtol=1e-5, atol=1e-6)
    for m, learner in enumerate(sim.learners):
        assert th.equal(learner.anchor, ours.anchor_parameters[m])
    if ours.rule.keeps_window:  # each learner's window: its own, in train() the model's row m
        u = ours.communication.uploads  # a window of several gradients was uploaded, or one is still open
        assert (any(not u[k, m] and u[k + 1:, m].any() for k in range(1, len(u))
                                                     for m in range(M)) or bool((single._window_count > 0).any()))
        for m, learner in enumerate(sim.learners):
            assert th.equal(learner.model._window_count[0], single._window_count[m])
            # a sum of s float32 gradients, each equal up to one rounding at the lagged gradients' scale
            count = float(single._window_count[m])
            th.testing.assert_close(learner.model._window_sum[0], single._window_sum[m], rtol=1e-5,
                                    atol=1e-6 * scale * max(1.0, count))


@pytest.mark.parametrize("hp", [LAPG_HP, SAME_SAMPLE_HP, WINDOW_HP],
                         ids=["stale", "same_sample", "window_mean"])
def test_simulated_resume_equals_uninterrupted_run(tmp_path: Path, hp: list[str]) -> None:
    """A checkpoint holds everything: stop after 3 iterations, resume, and end exactly where a straight run ends."""
    straight = simulate(config_for("lapg", tmp_path / "straight", hp=hp))
    simulate(config_for("lapg", tmp_path / "resumed", hp=hp), stop_after=3)
    assert len(read_rows(tmp_path / "resumed" / "traffic.csv")) == 3
    resumed = simulate(config_for("lapg", tmp_path / "resumed", hp=hp, resume=True))
    assert len(resumed.results) == ITERATIONS - 3
    assert th.equal(resumed.controller.model.parameter_vector(), straight.controller.model.parameter_vector())
    rows = read_rows(tmp_path / "resumed" / "traffic.csv")
    assert masks(rows) == masks(read_rows(tmp_path / "straight" / "traffic.csv"))
    # the resumed learners start with the controller's lagged gradients: one LAGGED message each, at iteration 4
    # (and, with the same-sample innovation, one ANCHOR with θ̂_m)
    p = resumed.controller.n_params
    vectors = 2 if "innovation=same_sample" in hp else 1
    assert int(rows[3]["bytes_down"]) - int(rows[4]["bytes_down"]) == M * vectors * vector_nbytes(p)
    for m, learner in enumerate(resumed.learners):
        assert th.equal(learner.anchor, straight.learners[m].anchor)
        # the learners' windows came back with the checkpoint's local states (RESTORE)
        assert th.equal(learner.model._window_sum, straight.learners[m].model._window_sum)
        assert th.equal(learner.model._window_count, straight.learners[m].model._window_count)


# --------------------------------------------------------------------------------------------- traffic
def _expected_bytes(rows: list[dict[str, str]], n_params: int, rule_size: int) -> tuple[list[int], list[int]]:
    down = [M * header_nbytes(n_params, rule_size)] * len(rows)
    up = [M * REPORT_NBYTES + int(r["uploads"]) * vector_nbytes(n_params) for r in rows]
    return down, up


def test_traffic_counted_at_transport(lapg_runs: dict[str, Path], distpg_run: Path) -> None:
    """Bytes and messages per iteration, as counted by the transport, are the protocol's: a skipped upload sends a
    48-byte report and no gradient bytes; DistPG uploads every gradient; LAPG saves the difference."""
    model = load(lapg_runs["dist"])
    p = model.lagged_gradients.shape[1]
    lapg_rows, distpg_rows = read_rows(lapg_runs["dist"] / "traffic.csv"), read_rows(distpg_run / "traffic.csv")
    down, up = _expected_bytes(lapg_rows, p, rule_size=model.D)
    assert [int(r["bytes_down"]) for r in lapg_rows] == down
    assert [int(r["bytes_up"]) for r in lapg_rows] == up
    assert [int(r["messages_up"]) for r in lapg_rows] == [M + int(r["uploads"]) for r in lapg_rows]
    assert [int(r["messages_down"]) for r in lapg_rows] == [M] * ITERATIONS
    # simulation predicts the same columns from the message sizes
    sim_rows = read_rows(lapg_runs["sim"] / "traffic.csv")
    for column in ("bytes_down", "bytes_up", "messages_down", "messages_up"):
        assert [r[column] for r in lapg_rows] == [r[column] for r in sim_rows]
    _, distpg_up = _expected_bytes(distpg_rows, p, rule_size=0)
    assert [int(r["bytes_up"]) for r in distpg_rows] == distpg_up == [M * (REPORT_NBYTES + 4 * p)] * ITERATIONS
    assert masks(distpg_rows) == ["1" * M] * ITERATIONS
    lapg_up = int(lapg_rows[-1]["cumulative_bytes_up"])
    assert lapg_up < int(distpg_rows[-1]["cumulative_bytes_up"]) - 4 * p
    # SB3 logger scalars: progress.csv and TensorBoard
    progress = read_rows(lapg_runs["dist"] / "sb3" / "progress.csv")
    assert [int(float(r["dist/bytes_up"])) for r in progress] == up
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(lapg_runs["dist"] / "sb3")).Reload()
    assert [int(e.value) for e in events.Scalars("dist/bytes_up")] == up
    assert "dist/messages_up" in events.Tags()["scalars"] and "dist/bytes_down" in events.Tags()["scalars"]


def test_link_model_turns_bytes_into_time(tmp_path: Path) -> None:
    """The injected link delay per iteration is Σ (latency + 8·bytes/bandwidth) over the messages it carried, the
    checkpoint's critic states included (they cross the same link)."""
    sim = simulate(config_for("lapg", tmp_path, hp=[f"n_steps={N_STEPS}", "xi=1"], link_latency_ms=2.0,
                              link_bandwidth_mbps=8.0))
    assert any(t.checkpoint_bytes_up for t in sim.traffic)  # the default critics travel at the checkpoints
    for traffic in sim.traffic:
        messages = (traffic.messages_down + traffic.messages_up + traffic.checkpoint_messages_down
                    + traffic.checkpoint_messages_up)
        nbytes = traffic.bytes_down + traffic.bytes_up + traffic.checkpoint_bytes_down + traffic.checkpoint_bytes_up
        expected = messages * 2e-3 + 8 * nbytes / 8e6
        assert traffic.link_delay_s == pytest.approx(expected, rel=1e-9)


# -------------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize(("argv", "expected"), [
    (["--algo", "foo"], "--algo 'foo' is invalid"),
    (["--hp", "learning_rate"], "--hp 'learning_rate' is invalid"),
    (["--hp", "learning_rate=__import__('os').system('touch PWNED')"], "learning_rate="),
    (["--hp", "alpha=0.1"], "hyper-parameter 'alpha' is unknown"),
    (["--hp", "gamma=2"], "gamma=2 is invalid"),
    (["--learner-timeout-s", "-1"], "--learner-timeout-s -1.0 is invalid"),
    (["--n-learners", "0"], "--n-learners 0 is invalid"),
    (["--env", "NoSuchEnv-v0"], "NoSuchEnv"),
    (["--resume"], "--resume: there is no"),
])
def test_cli_user_errors_are_one_line(argv: list[str], expected: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    base = {"--algo": "lapg", "--env": "CartPole-v1", "--n-timesteps": "256", "--n-learners": "2",
            "-f": str(tmp_path / "run")}
    args = ["--simulate", "--hp", f"n_steps={N_STEPS}"]
    for key, value in base.items():
        if key not in argv:
            args += [key, value]
    code = main([*args, *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and expected in err and "Traceback" not in err, err
    assert not (tmp_path / "PWNED").exists()


def test_cli_needs_launcher_or_simulate(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--algo", "lapg", "--env", "CartPole-v1", "--n-timesteps", "10"]) == 2
    assert "not launched by torchrun" in capsys.readouterr().err


def test_cli_subprocess_user_error_has_no_traceback(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "sb3_lapg.torchrun", "--simulate", "--algo", "lapg", "--env",
                           "CartPole-v1", "--n-learners", "2", "--n-timesteps", "256", "--hp", "D=0"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("sb3_lapg.torchrun: error: D=0 is invalid")
    assert "Traceback" not in done.stderr


def test_yaml_config(tmp_path: Path) -> None:
    """RL-Zoo-style entries: n_envs must match M, policy_kwargs is a mapping (never evaluated), numbers like 2e-3."""
    conf = tmp_path / "lapg.yml"
    conf.write_text(
        "CartPole-v1:\n  n_envs: 2\n  n_timesteps: 256\n  policy: MlpPolicy\n"
        "  policy_kwargs: {net_arch: [16], activation_fn: ReLU}\n  learning_rate: 2e-3\n  n_steps: 64\n  xi: 1\n"
        "short:\n  env_id: CartPole-v1\n  n_envs: 2\n  n_timesteps: 256\n  n_steps: 64\n"
        "  learning_rate: lin_0.002\n  reward_scales: [1.0, 0.5]\n"
        "  env_wrapper:\n    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 8}\n"
        "evil:\n  env_id: CartPole-v1\n  policy_kwargs: \"dict(net_arch=[__import__('os').getpid()])\"\n"
    )
    config = build_config(algo="lapg", env_id="CartPole-v1", n_learners=None, n_timesteps=None, seed=0,
                          conf_file=str(conf), config_name=None, hp=["xi=0.5"])
    assert config.n_learners == 2 and config.n_timesteps == 256 and config.hyperparams["learning_rate"] == 0.002
    assert config.hyperparams["xi"] == 0.5  # --hp overrides the file
    assert config.policy_kwargs == {"net_arch": [16], "activation_fn": th.nn.ReLU}
    assert config.n_iterations == 2
    with pytest.raises(ValueError, match="n_envs=2 in the config but the run has M=3"):
        build_config(algo="lapg", env_id="CartPole-v1", n_learners=3, n_timesteps=None, seed=0, conf_file=str(conf),
                     config_name=None, hp=[])
    with pytest.raises(ValueError, match="policy_kwargs .*: unsupported expression"):
        build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=10, seed=0, conf_file=str(conf),
                     config_name="evil", hp=[])
    with pytest.raises(ValueError, match="--config-name 'nope' is not in"):
        build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=10, seed=0, conf_file=str(conf),
                     config_name="nope", hp=[])
    assert main(["--simulate", "--algo", "lapg", "--env", "CartPole-v1", "-conf", str(conf), "-f",
                 str(tmp_path / "run")]) == 0
    assert len(read_rows(tmp_path / "run" / "traffic.csv")) == 2
    # an experiment-named entry: the env wrapper reaches every learner (episodes end at 8 steps) and the lin_
    # schedule drives α (DistPG: LAPG's trigger divides by α², which a lin_ schedule makes 0 at the last iteration)
    short = build_config(algo="distpg", env_id="CartPole-v1", n_learners=2, n_timesteps=None, seed=0,
                         conf_file=str(conf), config_name="short", hp=[], logdir=str(tmp_path / "short"))
    assert short.reward_scales == [1.0, 0.5] and repr(short.hyperparams["learning_rate"]) == "lin_0.002"
    sim = simulate(short)
    assert all(r.mean_return <= 8 for r in sim.results)
    assert list(sim.learners[1].env.reward_scales) == [0.5] and list(sim.learners[0].env.reward_scales) == [1.0]
    rates = [float(r["train/learning_rate"]) for r in read_rows(tmp_path / "short" / "sb3" / "progress.csv")]
    assert rates == pytest.approx([0.002 * 0.5, 0.0])

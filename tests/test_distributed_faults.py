"""Faults, for real: a killed learner, a stalled learner that comes back, a dead controller, a torchrun restart,
a learner still stalled when a torchrun job ends.

Ranks are started directly (``env://`` on 127.0.0.1, a free port) except in the restart test, which needs
torchrun's agent. An injected link latency slows the iterations down enough to hit them mid-run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.torchrun import build_config, simulate
from sb3_lapg.torchrun.controller import CHECKPOINT
from sb3_lapg.torchrun.launch import LocalJob, free_port, spawn_local
from sb3_lapg.torchrun.protocol import header_nbytes, vector_nbytes
from sb3_lapg.torchrun.runlog import read_rows
from tests.test_distributed import PAPER, PAPER_RULE

M = 2
N_STEPS = 64
HP = [*PAPER, *PAPER_RULE, f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=1"]
WAIT_S = 90


def args(logdir: Path, iterations: int, *extra: str) -> list[str]:
    return ["--algo", "lapg", "--env", "CartPole-v1", "--n-timesteps", str(M * N_STEPS * iterations), "--seed", "5",
            "-f", str(logdir), "--hp", *HP, *extra]


def rows_of(logdir: Path) -> list[dict[str, str]]:
    path = logdir / "traffic.csv"
    try:
        return read_rows(path) if path.exists() else []
    except (OSError, ValueError, KeyError):
        return []


def wait_for_rows(logdir: Path, n: int, procs: list[subprocess.Popen], timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while len(rows_of(logdir)) < n:
        if time.monotonic() > deadline or any(p.poll() not in (None, 0) for p in procs):
            pytest.fail(f"the run did not reach iteration {n}: {[p.poll() for p in procs]}")
        time.sleep(0.02)


def worker(agent_pid: int, rank: int) -> tuple[int, int] | None:
    """(pid, torchrun restart count) of the worker of ``rank`` started by the torchrun agent, read from /proc
    (learners write nothing into the run directory)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if parent != agent_pid:
                continue
            env = dict(item.split(b"=", 1) for item in (entry / "environ").read_bytes().split(b"\0") if b"=" in item)
        except (OSError, ValueError, IndexError):
            continue
        if env.get(b"RANK") == str(rank).encode():
            return int(entry.name), int(env.get(b"TORCHELASTIC_RESTART_COUNT", b"0"))
    return None


def torchrun_agent(logdir: Path, cwd: Path, iterations: int, *extra: str, launcher: tuple[str, ...] = ()
                   ) -> subprocess.Popen:
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(M + 1), *launcher,
               "--master-addr", "127.0.0.1", "--master-port", str(free_port()), "-m", "sb3_lapg.torchrun",
               *args(logdir, iterations, *extra)]
    return subprocess.Popen(command, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "OMP_NUM_THREADS": "1"})


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.fixture
def jobs() -> Iterator[list[LocalJob]]:
    """Every job started by a test is killed and reaped at the end, whatever happened."""
    started: list[LocalJob] = []
    yield started
    for job in started:
        job.kill()


def test_killed_learner_does_not_stop_training(tmp_path: Path, jobs: list[LocalJob]) -> None:
    iterations = 10
    logdir = tmp_path / "run"
    job = spawn_local(args(logdir, iterations, "--link-latency-ms", "40", "--checkpoint-every", "2"), M + 1,
                      tmp_path / "out")
    jobs.append(job)
    wait_for_rows(logdir, 3, job.procs)
    job.signal(2, signal.SIGKILL)  # learner 1
    codes = job.wait(WAIT_S)
    assert codes == [0, 0, -signal.SIGKILL], (codes, job.output(0))
    rows = rows_of(logdir)
    assert [int(r["iteration"]) for r in rows] == list(range(1, iterations + 1))  # nothing lost
    dead_from = next(i for i, r in enumerate(rows) if r["missed_mask"] == "01")
    assert dead_from >= 3 and all(r["missed_mask"] == "01" for r in rows[dead_from:])
    assert all(r["upload_mask"][1] == "0" for r in rows[dead_from:])
    assert "learner 1 (rank 2) is gone" in job.output(0)
    # the checkpoint is an ordinary LAPG model; the dead learner's last upload is still in the aggregate
    model = LAPG.load(str(logdir / CHECKPOINT), env=make_vec_env("CartPole-v1", n_envs=M))
    assert model.communication.n_iterations == iterations
    assert not model.communication.uploads[dead_from:, 1].any()
    assert float(model.lagged_gradients[1].abs().sum()) > 0
    assert int(rows[-1]["timesteps"]) == model.num_timesteps < M * N_STEPS * iterations


def test_stalled_learner_times_out_and_rejoins(tmp_path: Path, jobs: list[LocalJob]) -> None:
    # an iteration takes at least 3 messages x 40 ms of injected latency, so the 2 s stall spans < 17 of them
    iterations = 36
    logdir = tmp_path / "run"
    job = spawn_local(args(logdir, iterations, "--link-latency-ms", "40", "--learner-timeout-s", "0.5"), M + 1,
                      tmp_path / "out")
    jobs.append(job)
    wait_for_rows(logdir, 2, job.procs)
    job.signal(2, signal.SIGSTOP)
    time.sleep(2.0)
    job.signal(2, signal.SIGCONT)
    codes = job.wait(WAIT_S)
    assert codes == [0, 0, 0], (codes, job.output(0), job.output(2))
    rows = rows_of(logdir)
    missed = [r["missed_mask"] for r in rows]
    assert [int(r["iteration"]) for r in rows] == list(range(1, iterations + 1))
    first_miss = missed.index("01")
    back = next(i for i in range(first_miss, iterations) if missed[i] == "00")
    assert all(m == "00" for m in missed[back:]), missed
    # the first HEADER after the return carries the controller's ∇̂_1(θ̂_1): one LAGGED message more
    model = LAPG.load(str(logdir / CHECKPOINT), env=make_vec_env("CartPole-v1", n_envs=M))
    p, d = model.lagged_gradients.shape[1], model.D
    assert int(rows[back]["bytes_down"]) == M * header_nbytes(p, d) + vector_nbytes(p)
    assert int(rows[back]["messages_down"]) == M + 1
    log = job.output(0)
    assert "did not answer iteration" in log and "answered again" in log


def test_learners_exit_when_the_controller_dies(tmp_path: Path, jobs: list[LocalJob]) -> None:
    logdir = tmp_path / "run"
    job = spawn_local(args(logdir, 40, "--link-latency-ms", "40"), M + 1, tmp_path / "out")
    jobs.append(job)
    wait_for_rows(logdir, 2, job.procs)
    job.signal(0, signal.SIGKILL)
    killed = time.monotonic()
    codes = job.wait(30)
    assert codes == [-signal.SIGKILL, 1, 1]
    assert time.monotonic() - killed < 20
    for rank in (1, 2):
        assert "lost the controller (rank 0)" in job.output(rank), job.output(rank)


@pytest.mark.parametrize("critics", [False, True], ids=["actor_only", "critics"])
def test_torchrun_restart_resumes_from_checkpoint(tmp_path: Path, critics: bool) -> None:
    """torchrun stops all workers when a learner dies; with --max-restarts it restarts them, the controller resumes
    from its checkpoint and the learners resync: the run ends exactly where an uninterrupted one ends. With local
    critics, every restarted learner gets back its critic of the last checkpoint (RESTORE), so the critics end
    bit-identical too."""
    iterations = 8
    logdir = tmp_path / "run"
    critic_hp = ["baseline=critic", 'critic_kwargs={"net_arch": [16], "n_epochs": 3}'] if critics else []
    params = ["-params", *(item.replace("=", ":", 1) for item in critic_hp)] if critics else []
    agent = torchrun_agent(logdir, tmp_path, iterations, "--link-latency-ms", "40", "--checkpoint-every", "2",
                           *params, launcher=("--max-restarts", "1"))
    try:
        wait_for_rows(logdir, 3, [agent])
        found = worker(agent.pid, 2)
        assert found is not None and found[1] == 0, found
        os.kill(found[0], signal.SIGKILL)
        _, err = agent.communicate(timeout=WAIT_S)
    finally:
        if agent.poll() is None:
            os.killpg(agent.pid, signal.SIGKILL)
            agent.wait(10)
    assert agent.returncode == 0, err[-3000:]
    assert (logdir / "pids" / "rank0").read_text().split()[1] == "1"  # the workers were restarted once
    assert any(path.name.startswith("sb3_resumed_at_") for path in logdir.iterdir())
    rows = rows_of(logdir)
    assert [int(r["iteration"]) for r in rows] == list(range(1, iterations + 1))
    straight = simulate(build_config(algo="lapg", env_id="CartPole-v1", n_learners=M,
                                     n_timesteps=M * N_STEPS * iterations, seed=5, conf_file=None, config_name=None,
                                     hp=[*HP, *critic_hp], logdir=str(tmp_path / "sim")))
    expected = ["".join(str(int(x)) for x in u) for u in straight.controller.ledger.uploads]
    assert [r["upload_mask"] for r in rows] == expected
    model = LAPG.load(str(logdir / CHECKPOINT), env=make_vec_env("CartPole-v1", n_envs=M))
    assert th.equal(model.parameter_vector(), straight.controller.model.parameter_vector())
    assert np.array_equal(model.communication.uploads, straight.controller.ledger.uploads)
    if critics:
        assert th.equal(model.learner_local_states, straight.controller.model.learner_local_states)
        resumed = next(p.name for p in logdir.iterdir() if p.name.startswith("sb3_resumed_at_"))
        resumed_at = int(resumed.rsplit("_", 1)[1])
        # the first iteration after the resume carried one RESTORE per learner
        assert int(rows[resumed_at]["checkpoint_bytes_down"]) > 0
        assert all(int(r["checkpoint_bytes_down"]) == 0 for i, r in enumerate(rows) if i != resumed_at)


def test_learner_stalled_at_the_end_does_not_fail_the_torchrun_job(tmp_path: Path) -> None:
    """A learner stopped (SIGSTOP) near the end is left out; the controller finishes and exits. When the learner
    resumes it finds the controller gone, learns from torchrun's store that the run finished, and exits 0: the
    job's exit status is 0, not a ChildFailedError."""
    iterations = 8
    logdir = tmp_path / "run"
    agent = torchrun_agent(logdir, tmp_path, iterations, "--link-latency-ms", "40", "--learner-timeout-s", "0.5")
    try:
        wait_for_rows(logdir, iterations - 3, [agent])
        learner, controller = worker(agent.pid, 2), worker(agent.pid, 0)
        assert learner is not None and controller is not None
        os.kill(learner[0], signal.SIGSTOP)
        deadline = time.monotonic() + WAIT_S
        while running(controller[0]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not running(controller[0]), "the controller did not finish while the learner was stalled"
        os.kill(learner[0], signal.SIGCONT)
        _, err = agent.communicate(timeout=WAIT_S)
    finally:
        if agent.poll() is None:
            os.killpg(agent.pid, signal.SIGKILL)
            agent.wait(10)
    assert agent.returncode == 0, err[-3000:]
    assert "did not answer iteration" in err
    assert "learner 1: the controller has finished the run; exiting" in err, err[-3000:]
    rows = rows_of(logdir)
    assert [int(r["iteration"]) for r in rows] == list(range(1, iterations + 1))
    assert rows[-1]["missed_mask"] == "01"

"""Local critics (``baseline="critic"``) in the distributed runner: each learner fits its own V_m; the critic
states travel only at checkpoints (LOCAL_STATE) and on resume (RESTORE), counted as checkpoint traffic, never as
gradient traffic; a resumed run is bit-identical to an uninterrupted one, critics included; invalid critic states are
refused.

The runs are small (M = 2 CartPole learners, 64 steps each, 6 iterations, a checkpoint every 2).
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_lapg import LAPG
from sb3_lapg.torchrun import build_config, simulate
from sb3_lapg.torchrun.auth import MessageAuth
from sb3_lapg.torchrun.config import ConfigError
from sb3_lapg.torchrun.controller import CHECKPOINT, Controller
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.loopback import LoopbackNetwork, SerialLearner
from sb3_lapg.torchrun.protocol import (
    FLAG_CHECKPOINT,
    REPORT_NBYTES,
    TAG_LOCAL_STATE,
    TAG_RESTORE,
    MessageError,
    Wire,
    critic_nbytes,
    header_nbytes,
    receive_buffer,
    vector_nbytes,
)
from sb3_lapg.torchrun.runlog import RunLog, read_rows
from sb3_lapg.torchrun.runner import ControllerLoop, LearnerExit, LearnerLoop, open_controller
from sb3_lapg.torchrun.transport import Pending
from tests.model_files import rewrite_torch_variables
from tests.test_distributed import PAPER, PAPER_RULE, masks, torchrun

M = 2
N_STEPS = 64
ITERATIONS = 6
EVERY = 2
# n_episodes=null: the critic's state alone (with "auto" a learner's local state also holds its mean episode length)
BASE_HP = [*PAPER, *PAPER_RULE, f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=1", "n_episodes=null"]
CRITIC_HP = [*BASE_HP, "baseline=critic", 'critic_kwargs={"net_arch": [16], "n_epochs": 3}']
# a critic of [16] on CartPole's 4 inputs, the time feature and the loss feature with its flag: 7·16 + 16 + 16 + 1 =
# 145 parameters, 2 tensors per layer, and the target scale: S = 3 · 145 + 4 + 1
CRITIC_SIZE = 3 * 145 + 4 + 1


def config_for(logdir: Path, hp: list[str] | None = None, **options: Any):
    return build_config(algo="lapg", env_id="CartPole-v1", n_learners=M, n_timesteps=M * N_STEPS * ITERATIONS,
                        seed=3, conf_file=None, config_name=None, hp=CRITIC_HP if hp is None else hp,
                        logdir=str(logdir), checkpoint_every=EVERY, **options)


def checkpoint_of(logdir: Path, hp: list[str] | None = None) -> Any:
    return Controller(config_for(logdir, hp), str(logdir / CHECKPOINT)).model


def checkpointed(iteration: int) -> bool:
    return iteration % EVERY == 0 or iteration == ITERATIONS


# ------------------------------------------------------------------------------- state vector, checks
def test_critic_state_size_and_round_trip(tmp_path: Path) -> None:
    """A learner's state vector has the controller's S; loading it into another learner makes them bit-equal."""
    config = config_for(tmp_path)
    ctrl = Controller(config)
    a, b = Learner(config, 0), Learner(config, 1)
    assert ctrl.local_state_size == a.local_state_size == CRITIC_SIZE
    assert th.isnan(ctrl.model.learner_local_states).all() and ctrl.local_state(0) is None
    state = a.local_state()
    assert state.dtype == th.float64 and state.shape == (CRITIC_SIZE,)
    assert th.equal(state[-4:], th.zeros(4, dtype=th.float64))  # no fit yet: Adam's step counts are 0
    b.restore_local_state(state)
    assert th.equal(b.local_state(), state)
    assert all(th.equal(p, q) for p, q in zip(a.model.critics.parameters(), b.model.critics.parameters(), strict=True))
    # a run without critics has none to send or restore
    plain = Controller(config_for(tmp_path / "plain", hp=BASE_HP))
    assert plain.local_state_size == 0 and plain.local_state(0) is None
    assert plain.header(checkpoint=True).flags & FLAG_CHECKPOINT == 0


def test_fingerprint_refuses_a_resume_with_another_baseline(tmp_path: Path) -> None:
    simulate(config_for(tmp_path, hp=BASE_HP), stop_after=2)
    with pytest.raises(ConfigError, match="hyperparams=.*differs from the checkpoint"):
        open_controller(config_for(tmp_path, resume=True))
    other = config_for(tmp_path / "other")
    simulate(other, stop_after=2)
    changed = [*BASE_HP, "baseline=critic", 'critic_kwargs={"net_arch": [8], "n_epochs": 3}']
    with pytest.raises(ConfigError, match="hyperparams=.*differs from the checkpoint"):
        open_controller(config_for(tmp_path / "other", hp=changed, resume=True))


# ------------------------------------------------------------------------------ simulated resume
def test_simulated_resume_with_critics_equals_uninterrupted_run(tmp_path: Path) -> None:
    """Stopped after 3 iterations (an extra checkpoint) and resumed: bit-identical θ, lagged gradients, critics
    and their Adam states. The critics matter: the same resume with the checkpoint's critics dropped differs."""
    straight = simulate(config_for(tmp_path / "straight"))
    simulate(config_for(tmp_path / "resumed"), stop_after=3)
    shutil.copytree(tmp_path / "resumed", tmp_path / "amnesic")
    resumed = simulate(config_for(tmp_path / "resumed", resume=True))
    assert len(resumed.results) == ITERATIONS - 3
    ours, theirs = resumed.controller.model, straight.controller.model
    assert th.equal(ours.parameter_vector(), theirs.parameter_vector())
    assert th.equal(ours.lagged_gradients, theirs.lagged_gradients)
    assert np.array_equal(ours.communication.uploads, theirs.communication.uploads)
    for m in range(M):
        state = straight.learners[m].local_state()
        assert th.equal(resumed.learners[m].local_state(), state)
        # the final checkpoint holds the learners' final critics, exactly
        assert th.equal(ours.learner_local_states[m], state) and th.equal(theirs.learner_local_states[m], state)
        assert state[-2] == 3 * ITERATIONS  # n_epochs Adam steps per iteration: every fit happened once
    assert th.equal(checkpoint_of(tmp_path / "resumed").learner_local_states, theirs.learner_local_states)
    # the critics moved: the comparison is not between untouched initialisations
    fresh = Learner(config_for(tmp_path / "fresh"), 0).local_state()
    assert not th.equal(fresh[:97], straight.learners[0].local_state()[:97])
    # control: resuming without the checkpoint's critics (learners keep fresh ones) changes the run
    ctrl = Controller(config_for(tmp_path / "amnesic"), str(tmp_path / "amnesic" / CHECKPOINT))
    ctrl.model.learner_local_states.fill_(float("nan"))
    ctrl.save(str(tmp_path / "amnesic"))
    amnesic = simulate(config_for(tmp_path / "amnesic", resume=True))
    assert not th.equal(amnesic.controller.model.parameter_vector(), theirs.parameter_vector())
    # traffic: the resumed first iteration carries one RESTORE per learner, as checkpoint traffic
    rows = read_rows(tmp_path / "resumed" / "traffic.csv")
    assert masks(rows) == masks(read_rows(tmp_path / "straight" / "traffic.csv"))
    assert [int(r["checkpoint_bytes_down"]) for r in rows] == [0, 0, 0, M * critic_nbytes(CRITIC_SIZE), 0, 0]
    assert [int(r["checkpoint_bytes_up"]) for r in rows] == [
        M * critic_nbytes(CRITIC_SIZE) if checkpointed(k) or k == 3 else 0 for k in range(1, ITERATIONS + 1)]


# ------------------------------------------------------------------------------------------ traffic
def test_critic_state_is_never_gradient_traffic(tmp_path: Path) -> None:
    """bytes_up/bytes_down are the protocol's (HEADERs, REPORTs, δ∇ of the uploads) with or without critics; the
    critic states are the checkpoint columns only, M · 8 · S at each checkpointed iteration; the ledger counts
    uploads of δ∇ only."""
    lazier = ["xi=30" if h == "xi=1" else h for h in CRITIC_HP]  # a threshold some innovations stay under
    runs = {"critic": simulate(config_for(tmp_path / "critic", hp=lazier)),
            "plain": simulate(config_for(tmp_path / "plain", hp=[*lazier[:len(BASE_HP)], "baseline=true"]))}
    for name, sim in runs.items():
        ctrl = sim.controller
        p, rows = ctrl.n_params, read_rows(tmp_path / name / "traffic.csv")
        uploads = [int(r["uploads"]) for r in rows]
        assert 0 < sum(uploads[1:]) < M * (ITERATIONS - 1), uploads  # LAPG both skips and uploads
        assert [int(r["bytes_down"]) for r in rows] == [M * header_nbytes(p, ctrl.rule_size)] * ITERATIONS
        assert [int(r["bytes_up"]) for r in rows] == [M * REPORT_NBYTES + u * vector_nbytes(p) for u in uploads]
        assert [int(r["messages_up"]) for r in rows] == [M + u for u in uploads]
        assert list(ctrl.ledger.uploads.sum(axis=1)) == uploads
        critic_up = M * critic_nbytes(CRITIC_SIZE) if name == "critic" else 0
        assert [int(r["checkpoint_bytes_up"]) for r in rows] == [
            critic_up if checkpointed(k) else 0 for k in range(1, ITERATIONS + 1)]
        assert [t.checkpoint_messages_up for t in sim.traffic] == [
            (M if name == "critic" and checkpointed(k) else 0) for k in range(1, ITERATIONS + 1)]
        assert all(int(r["checkpoint_bytes_down"]) == 0 for r in rows)


# ------------------------------------------------------------------------------------ malformed
def test_malformed_critic_messages_are_refused(tmp_path: Path) -> None:
    wire = Wire(MessageAuth(None), n_params=10, rule_size=0, dtype=th.float32, n_steps=N_STEPS, local_state_size=5)
    state = th.tensor([0.1, -0.2, 0.3, 0.4, 1.0], dtype=th.float64)
    sealed = wire.seal_local_state(state, TAG_LOCAL_STATE, 1, 0, 2)
    assert th.equal(wire.open_local_state(sealed, TAG_LOCAL_STATE, 1, 0, 2), state)
    short = receive_buffer(wire.critic_nbytes)
    short[:32] = state[:4].view(th.uint8)  # 4 of 5 values arrived
    with pytest.raises(MessageError, match="LOCAL_STATE has 1 non-finite value"):
        wire.open_local_state(short, TAG_LOCAL_STATE, 1, 0, 2)
    with pytest.raises(MessageError, match=r"RESTORE has shape \(5,\) and dtype torch.float64, expected \(40,\) uint8"):
        wire.open_local_state(state, TAG_RESTORE, 0, 1, 2)
    with pytest.raises(ValueError, match="float64 of shape"):
        wire.seal_local_state(state.float(), TAG_LOCAL_STATE, 1, 0, 2)
    # a run without critics refuses critic messages and a HEADER that asks for one
    plain = Wire(MessageAuth(None), n_params=10, rule_size=0, dtype=th.float32, n_steps=N_STEPS)
    with pytest.raises(MessageError, match="keep no local state"):
        plain.open_local_state(th.zeros(40, dtype=th.uint8), TAG_LOCAL_STATE, 1, 0, 2)
    config = config_for(tmp_path, hp=BASE_HP)
    header = Controller(config).header().with_flags(FLAG_CHECKPOINT)
    plain = Wire(MessageAuth(None), header.theta.numel(), header.rule_state.size, th.float32, N_STEPS)
    with pytest.raises(MessageError, match="the learners of this run keep none"):
        plain.open_header(plain.seal_header(header, 1), 1)
    # a finite vector of the right size can still be no critic state: the controller checks its layout
    ctrl = Controller(config_for(tmp_path / "critic"))
    good = Learner(config_for(tmp_path / "critic"), 0).local_state()
    ctrl.check_local_state(good)
    negative = good.clone()
    negative[2 * 145] = -1.0  # a second moment (the first of the 145 second moments)
    with pytest.raises(MessageError, match="invalid local state: .*negative second moments"):
        ctrl.check_local_state(negative)
    fractional = good.clone()
    fractional[-2] = 0.5  # the last step count (the target scale comes after it)
    with pytest.raises(MessageError, match="invalid local state: .*step counts"):
        ctrl.store_local_state(0, fractional)
    negative_scale = good.clone()
    negative_scale[-1] = -2.0
    with pytest.raises(MessageError, match="invalid local state: .*target scale"):
        ctrl.store_local_state(0, negative_scale)
    assert ctrl.local_state(0) is None  # nothing was stored


class NaNCritic:
    """A learner's transport whose LOCAL_STATE messages (from ``iteration`` on) hold NaN values."""

    def __init__(self, inner: Any, rank: int, from_iteration: int) -> None:
        self.inner, self.rank, self.from_iteration, self.sent = inner, rank, from_iteration, 0
        self.traffic = inner.traffic

    def recv(self, *args: Any, **kwargs: Any) -> Pending:
        return self.inner.recv(*args, **kwargs)

    def complete(self, pending: Pending) -> th.Tensor:
        return self.inner.complete(pending)

    def send(self, tensor: th.Tensor, dst: int, tag: int, checkpoint: bool = False) -> Pending:
        if tag == TAG_LOCAL_STATE:
            self.sent += 1
            if self.sent * EVERY >= self.from_iteration:
                tensor = tensor.clone()
                tensor.view(th.float64)[3] = float("nan")
        return self.inner.send(tensor, dst, tag, checkpoint=checkpoint)


def run_loops(config: Any, rogue: int | None = None) -> tuple[Controller, list[Any], list[Learner]]:
    """The real controller loop and learner loops (threads) over a :class:`LoopbackNetwork`, resumed from the
    checkpoint when ``config.resume``; learner ``rogue`` sends a NaN LOCAL_STATE from iteration 4 on."""
    threads_before = th.get_num_threads()
    th.set_num_threads(config.torch_threads)
    network, ctrl = LoopbackNetwork(), open_controller(config)
    exits: list[Any] = [None] * M
    steps = [SerialLearner(config, m) for m in range(M)]

    def play(m: int) -> None:
        transport: Any = network.transport(m + 1)
        if m == rogue:
            transport = NaNCritic(transport, m + 1, 4)
        try:
            exits[m] = LearnerLoop(config, steps[m], transport, steps[m].rule_size).run()
        except LearnerExit as stop:
            exits[m] = stop

    threads = [threading.Thread(target=play, args=(m,), daemon=True) for m in range(M)]
    for thread in threads:
        thread.start()
    log = RunLog(config.logdir, ctrl.iterations_done, ["csv"])
    ctrl.model.set_logger(log.logger)
    try:
        ControllerLoop(config, ctrl, network.transport(0), log).run()
    finally:
        log.close()
        for thread in threads:
            thread.join(timeout=60)
        th.set_num_threads(threads_before)
    return ctrl, exits, steps


def test_controller_refuses_a_non_finite_critic(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """Learner 1's LOCAL_STATE of iteration 4 holds a NaN: it is refused with one line naming it, the iteration and the
    fault, and treated from then on as a learner that stopped answering; the checkpoint keeps its last valid
    critic (iteration 2's) and nothing non-finite."""
    ctrl, exits, steps = run_loops(config_for(tmp_path / "run"), rogue=1)
    err = capfd.readouterr().err
    complaints = [line for line in err.splitlines() if "sent an invalid" in line]
    assert len(complaints) == 1, err
    assert "learner 1 (rank 2) sent an invalid LOCAL_STATE at iteration 4: LOCAL_STATE has 1 non-finite value(s)" in \
        complaints[0], complaints[0]
    assert exits == [0, 0], exits
    # refused when its LOCAL_STATE arrives: its answer to iteration 4 is not used, as if it had missed 4 and after
    reference = simulate(config_for(tmp_path / "reference"), lose={1: 4})
    assert th.equal(ctrl.model.parameter_vector(), reference.controller.model.parameter_vector())
    assert th.equal(ctrl.model.lagged_gradients, reference.controller.model.lagged_gradients)
    saved = checkpoint_of(tmp_path / "run")
    assert th.equal(saved.learner_local_states, reference.controller.model.learner_local_states)
    assert bool(th.isfinite(saved.learner_local_states).all())
    assert th.equal(saved.learner_local_states[0], steps[0].local_state())
    assert saved.learner_local_states[1][-2] == 3 * 2  # the state it sent at iteration 2


def test_loops_with_critics_resume_exactly(tmp_path: Path) -> None:
    """The real loops (in memory): LOCAL_STATE at every checkpoint, RESTORE at the resume, and the run ends where the
    simulation ends, critics included."""
    straight = simulate(config_for(tmp_path / "straight"))
    simulate(config_for(tmp_path / "run"), stop_after=3)
    ctrl, exits, steps = run_loops(config_for(tmp_path / "run", resume=True))
    assert exits == [0, 0], exits
    assert th.equal(ctrl.model.parameter_vector(), straight.controller.model.parameter_vector())
    assert th.equal(ctrl.model.lagged_gradients, straight.controller.model.lagged_gradients)
    for m in range(M):
        assert th.equal(steps[m].local_state(), straight.learners[m].local_state())
    assert th.equal(checkpoint_of(tmp_path / "run").learner_local_states,
                    straight.controller.model.learner_local_states)
    rows = read_rows(tmp_path / "run" / "traffic.csv")
    assert int(rows[3]["checkpoint_bytes_down"]) == M * critic_nbytes(CRITIC_SIZE)


# ------------------------------------------------------------------------------ multi-process run
# the package's default rule on top of the critics: each learner's local state is its critic, then its window
WINDOW_CRITIC_HP = [*(h for h in CRITIC_HP if h not in PAPER_RULE and h != "xi=1"), "xi=0.1",
                    "innovation=same_sample", "upload=window_mean"]


@pytest.mark.parametrize("rule_hp", [CRITIC_HP, WINDOW_CRITIC_HP], ids=["paper_rule", "window_mean"])
def test_torchrun_with_critics_equals_simulation(tmp_path: Path, rule_hp: list[str]) -> None:
    """3 processes over gloo with baseline=critic (and with the default rule, the window too): the same uploads,
    bit-identical θ and lagged gradients, the same local states in the checkpoint, and the same traffic columns,
    checkpoint traffic included."""
    hp = [item.replace("=", ":", 1) for item in rule_hp]
    args = ["--algo", "lapg", "--env", "CartPole-v1", "--n-timesteps", str(M * N_STEPS * ITERATIONS), "--seed", "3",
            "-f", str(tmp_path / "dist"), "--checkpoint-freq", str(EVERY), "-params", *hp]
    done = torchrun(args, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    sim = simulate(config_for(tmp_path / "sim", hp=rule_hp))
    dist_rows, sim_rows = read_rows(tmp_path / "dist" / "traffic.csv"), read_rows(tmp_path / "sim" / "traffic.csv")
    assert masks(dist_rows) == masks(sim_rows) and masks(dist_rows, "missed_mask") == ["0" * M] * ITERATIONS
    for column in ("bytes_down", "bytes_up", "messages_down", "messages_up", "checkpoint_bytes_down",
                   "checkpoint_bytes_up"):
        assert [r[column] for r in dist_rows] == [r[column] for r in sim_rows], column
    dist = checkpoint_of(tmp_path / "dist", rule_hp)
    ours = sim.controller.model
    assert th.equal(dist.parameter_vector(), ours.parameter_vector())
    assert th.equal(dist.lagged_gradients, ours.lagged_gradients)
    assert th.equal(dist.learner_local_states, ours.learner_local_states)
    assert bool(th.isfinite(dist.learner_local_states).all())
    size = CRITIC_SIZE + (dist.n_params + 1 if rule_hp is WINDOW_CRITIC_HP else 0)
    assert dist.local_state_size == size and dist.learner_local_states.shape == (M, size)
    assert int(dist_rows[-1]["checkpoint_bytes_up"]) == M * critic_nbytes(size)
    if rule_hp is WINDOW_CRITIC_HP:  # the checkpoint's windows are the learners' own: a count ≥ 0, finite sums
        assert dist.upload == "window_mean" and bool((dist.learner_local_states[:, -1] >= 0).all())
        assert any(p != "1" * M for p in masks(dist_rows)[1:]), masks(dist_rows)  # some learner stayed silent


def test_checkpoints_with_the_old_critic_states_name_still_load(tmp_path: Path) -> None:
    """Checkpoints written before the windows kept the learners' states as ``learner_critic_states``: they load
    into ``learner_local_states``."""
    model = LAPG("MlpPolicy", "CartPole-v1", n_envs=M, n_steps=N_STEPS, seed=0)
    model.learner_local_states = th.arange(2.0 * model.local_state_size, dtype=th.float64).reshape(M, -1)
    model.save(tmp_path / "new.zip")

    def rename(variables: dict) -> None:
        variables["learner_critic_states"] = variables.pop("learner_local_states")

    rewrite_torch_variables(tmp_path / "new.zip", tmp_path / "old.zip", rename)
    loaded = LAPG.load(tmp_path / "old.zip")
    assert th.equal(loaded.learner_local_states, model.learner_local_states)
    assert "learner_critic_states" not in loaded.__dict__

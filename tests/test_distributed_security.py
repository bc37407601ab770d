"""The distributed runner does not trust the network: rogue learner messages are refused and never applied, an
optional shared secret authenticates every message, and a single-host launch listens on loopback only.

Rogue learners are the package's own :class:`LearnerLoop` behind a :class:`~tests.rogue_rank.RogueTransport` that
tampers with what it sends. In-process runs connect the real controller and learner loops through
:class:`LoopbackNetwork`; real runs start one rank as ``tests/rogue_rank.py`` next to the package's ranks. The
independent reference of a run with a refused learner is :func:`simulate` with that learner's link cut from the
same iteration on: θ, the lagged gradients and the ledger must be bit-identical.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_lapg.torchrun import build_config, simulate
from sb3_lapg.torchrun.auth import SECRET_ENV, TAG_NBYTES, AuthError, MessageAuth, read_secret
from sb3_lapg.torchrun.cli import main
from sb3_lapg.torchrun.controller import CHECKPOINT, Controller
from sb3_lapg.torchrun.launch import LocalJob, spawn_local
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.loopback import LoopbackNetwork, SerialLearner
from sb3_lapg.torchrun.protocol import (
    REPORT_NBYTES,
    TAG_HEADER,
    TAG_PAYLOAD,
    TAG_REPORT,
    MessageError,
    Wire,
    header_nbytes,
    receive_buffer,
    vector_nbytes,
)
from sb3_lapg.torchrun.runlog import RunLog, read_rows
from sb3_lapg.torchrun.runner import ControllerLoop, LearnerExit, LearnerLoop, open_controller
from tests.rogue_rank import MODES, RogueTransport
from tests.test_distributed import PAPER

N_STEPS = 64
ITERATIONS = 6
ROGUE_FROM = 3
SECRET = b"0123456789abcdef0123456789abcdef"
DISTPG_HP = [*PAPER, f"n_steps={N_STEPS}", "learning_rate=0.002"]
ROGUE_SCRIPT = str(Path(__file__).with_name("rogue_rank.py"))
WAIT_S = 120


def config_for(logdir: Path, n_learners: int = 2, hp: list[str] | None = None, algo: str = "distpg", **options: Any):
    return build_config(algo=algo, env_id="CartPole-v1", n_learners=n_learners,
                        n_timesteps=n_learners * N_STEPS * ITERATIONS, seed=7, conf_file=None, config_name=None,
                        hp=DISTPG_HP if hp is None else hp, logdir=str(logdir), **options)


def run_in_memory(config, rogue: dict[int, str], auth: MessageAuth | None = None,
                  learner_auth: dict[int, MessageAuth] | None = None,
                  exits: list[Any] | None = None) -> tuple[Controller, list[Any]]:
    """The real controller loop (this thread) and learner loops (threads) over a :class:`LoopbackNetwork`;
    ``rogue[m]`` tampers learner m's messages from :data:`ROGUE_FROM` on. Returns the controller and each learner's
    exit status (or its :class:`LearnerExit`), also written into ``exits`` when given (for runs that raise)."""
    threads_before = th.get_num_threads()
    th.set_num_threads(config.torch_threads)  # as simulate() and every rank (θ^1's init too): bit-identical floats
    try:
        return _run_in_memory(config, rogue, auth, learner_auth, [] if exits is None else exits)
    finally:
        th.set_num_threads(threads_before)


def _run_in_memory(config, rogue: dict[int, str], auth: MessageAuth | None,
                   learner_auth: dict[int, MessageAuth] | None, exits: list[Any]) -> tuple[Controller, list[Any]]:
    network = LoopbackNetwork()
    ctrl = open_controller(config)  # a fresh controller, or the checkpoint's with config.resume
    exits[:] = [None] * config.n_learners
    threads = []
    for m in range(config.n_learners):
        step = SerialLearner(config, m)
        mine = (learner_auth or {}).get(m, auth) or MessageAuth(None)
        transport: Any = network.transport(m + 1)
        if m in rogue:
            transport = RogueTransport(transport, rogue[m], ROGUE_FROM, mine, m + 1)

        def play(m: int = m, step: Learner = step, transport: Any = transport, mine: MessageAuth = mine) -> None:
            try:
                exits[m] = LearnerLoop(config, step, transport, step.rule_size, mine).run()
            except LearnerExit as stop:
                exits[m] = stop

        threads.append(threading.Thread(target=play, daemon=True))
    for thread in threads:
        thread.start()
    log = RunLog(config.logdir, ctrl.iterations_done, ["csv"])
    ctrl.model.set_logger(log.logger)
    try:
        ControllerLoop(config, ctrl, network.transport(0), log, auth).run()
    finally:
        log.close()
        for thread in threads:
            thread.join(timeout=60)
    return ctrl, exits


def assert_same_state(model: Any, reference: Any) -> None:
    assert th.equal(model.parameter_vector(), reference.parameter_vector())
    assert th.equal(model.lagged_gradients, reference.lagged_gradients)
    assert np.array_equal(model.communication.uploads, reference.communication.uploads)
    assert model.num_timesteps == reference.num_timesteps


EXPECTED_COMPLAINT = {
    "nan_innovation": "sent an invalid PAYLOAD at iteration 3: PAYLOAD has 1 non-finite value(s)",
    "timesteps": "sent an invalid REPORT at iteration 3: REPORT: timesteps 1000000000000.0 differ from the 64 steps",
    "iteration": "sent an invalid REPORT at iteration 3: REPORT of iteration 4, but it was asked iteration 3",
    "short_payload": "sent an invalid PAYLOAD at iteration 3: PAYLOAD has 1 non-finite value(s)",
    "forged": "sent an invalid REPORT at iteration 3: its HMAC tag does not verify",
    "upload_flag": "sent an invalid REPORT at iteration 3: REPORT's upload flag 0 contradicts its innovation_sq",
}


@pytest.mark.parametrize("mode", sorted(set(MODES) - {"huge_innovation", "huge_1e20"}))
def test_rogue_learner_is_refused_and_never_applied(mode: str, tmp_path: Path,
                                                    capfd: pytest.CaptureFixture[str]) -> None:
    """From iteration 3 learner 1 sends garbage: it is refused with one line naming it, the iteration and the
    fault; nothing it sent from then on is applied (θ, lagged gradients and ledger equal a run in which it simply
    stops answering at iteration 3), θ and the checkpoint are finite, and every learner exits 0 at the STOP."""
    auth = MessageAuth(SECRET) if mode == "forged" else None
    config = config_for(tmp_path / "run")
    ctrl, exits = run_in_memory(config, {1: mode}, auth)
    err = capfd.readouterr().err
    complaints = [line for line in err.splitlines() if "sent an invalid" in line]
    assert len(complaints) == 1 and "learner 1 (rank 2)" in complaints[0], err
    assert EXPECTED_COMPLAINT[mode] in complaints[0], complaints[0]
    assert exits == [0, 0], exits
    reference = simulate(config_for(tmp_path / "reference"), lose={1: ROGUE_FROM})
    model = ctrl.model
    assert_same_state(model, reference.controller.model)
    assert bool(th.isfinite(model.parameter_vector()).all())
    rows = read_rows(tmp_path / "run" / "traffic.csv")
    assert [r["missed_mask"] for r in rows] == ["00"] * (ROGUE_FROM - 1) + ["01"] * (ITERATIONS - ROGUE_FROM + 1)
    assert [r["upload_mask"] for r in rows] == ["11"] * (ROGUE_FROM - 1) + ["10"] * (ITERATIONS - ROGUE_FROM + 1)
    # the rogue's last valid upload (iteration 2) stays in the aggregate, as a dead learner's would
    assert float(model.lagged_gradients[1].abs().sum()) > 0
    saved = Controller(config_for(tmp_path / "run"), str(tmp_path / "run" / CHECKPOINT)).model
    assert_same_state(saved, model)
    assert bool(th.isfinite(saved.parameter_vector()).all()) and bool(th.isfinite(saved.lagged_gradients).all())


@pytest.mark.parametrize("mode", ["huge_1e20", "huge_innovation"])
@pytest.mark.parametrize("algo", ["distpg", "lapg"])
def test_rogue_learner_with_the_secret_sending_1e20_does_not_stop_the_others(mode: str, algo: str, tmp_path: Path,
                                                                            capfd: pytest.CaptureFixture[str]) -> None:
    """Issue 22 item 3: from iteration 3 learner 2 holds the secret and sends finite but huge gradients (1e20, 3e38
    per entry). Each such upload is refused as an outlier (norm > MAX_UPLOAD_NORM_RATIO x the others' median),
    named on stderr and in the ledger; the learner resyncs; θ, the optimizer state and the checkpoint stay finite;
    and θ equals a run in which that learner stopped answering at iteration 3: the others learn exactly as
    without it."""
    auth = MessageAuth(SECRET)
    # a fixed n_steps (not whole episodes): with it, learner 2 uploads at every iteration from 3 on, as counted below
    hp = [*DISTPG_HP, "n_episodes=null"]
    config = config_for(tmp_path / "run", n_learners=3, hp=hp, algo=algo, checkpoint_every=1)
    ctrl, exits = run_in_memory(config, {2: mode}, auth)
    err = capfd.readouterr().err
    complaints = [line for line in err.splitlines() if "learner 2 (rank 3) uploaded at iteration" in line]
    assert len(complaints) == ITERATIONS - ROGUE_FROM + 1 and "refused" in complaints[0], err
    assert exits == [0, 0, 0], exits
    model = ctrl.model
    assert [r[:2] for r in model.communication.refused_uploads] == [(k, 2) for k in range(ROGUE_FROM,
                                                                                          ITERATIONS + 1)]
    assert not model.communication.uploads[ROGUE_FROM - 1:, 2].any()
    reference = simulate(config_for(tmp_path / "reference", n_learners=3, hp=hp, algo=algo),
                         lose={2: ROGUE_FROM})
    assert th.equal(model.parameter_vector(), reference.controller.model.parameter_vector())
    assert th.equal(model.lagged_gradients, reference.controller.model.lagged_gradients)
    state = [v for s in model.policy.optimizer.state.values() for v in s.values() if th.is_tensor(v)]
    assert all(bool(th.isfinite(v).all()) for v in state)
    saved = Controller(config_for(tmp_path / "run", n_learners=3, hp=hp, algo=algo, resume=True),
                       str(tmp_path / "run" / CHECKPOINT)).model
    assert th.equal(saved.parameter_vector(), model.parameter_vector())
    assert len(saved.communication.refused_uploads) == ITERATIONS - ROGUE_FROM + 1


# ------------------------------------------------------------------------------------------------ secret
def test_tag_binds_message_to_type_ranks_iteration_and_attempt() -> None:
    auth = MessageAuth(SECRET, attempt=0)
    body = th.arange(40, dtype=th.uint8)
    sealed = auth.seal(body, TAG_REPORT, 2, 0, 5)
    assert sealed.numel() == body.numel() + TAG_NBYTES
    assert th.equal(auth.open(sealed, TAG_REPORT, 2, 0, 5), body)
    for kind, sender, receiver, iteration in [(TAG_PAYLOAD, 2, 0, 5), (TAG_REPORT, 1, 0, 5), (TAG_REPORT, 2, 1, 5),
                                              (TAG_REPORT, 2, 0, 6)]:
        with pytest.raises(AuthError, match="does not verify"):
            auth.open(sealed, kind, sender, receiver, iteration)
    with pytest.raises(AuthError):
        MessageAuth(SECRET, attempt=1).open(sealed, TAG_REPORT, 2, 0, 5)
    with pytest.raises(AuthError):
        MessageAuth(SECRET[::-1]).open(sealed, TAG_REPORT, 2, 0, 5)
    flipped = sealed.clone()
    flipped[3] ^= 1
    with pytest.raises(AuthError):
        auth.open(flipped, TAG_REPORT, 2, 0, 5)
    # an independent HMAC-SHA256 over the documented context
    import hashlib
    import hmac
    import struct

    context = b"sb3_lapg.torchrun/v1" + struct.pack(">qqqqq", 0, TAG_REPORT, 2, 0, 5)
    expected = hmac.new(SECRET, context + body.numpy().tobytes(), hashlib.sha256).digest()
    assert sealed[-TAG_NBYTES:].numpy().tobytes() == expected
    # without a secret, messages are untouched: the byte counts of today's wire format
    plain = MessageAuth(None)
    assert plain.seal(body, TAG_REPORT, 2, 0, 5) is body and plain.overhead == 0


def test_read_secret(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "secret"
    path.write_bytes(SECRET + b"\n")
    assert read_secret(str(path), environ={}) == SECRET
    assert read_secret(None, environ={SECRET_ENV: "x" * 20}) == b"x" * 20
    assert read_secret(None, environ={}) is None
    assert read_secret(str(path), environ={SECRET_ENV: "y" * 20}) == SECRET  # the file takes precedence
    with pytest.raises(ValueError, match=r"\$SB3_LAPG_SECRET is invalid: the secret has 5 bytes, it needs at least 16"):
        read_secret(None, environ={SECRET_ENV: "short"})
    monkeypatch.chdir(tmp_path)
    code = main(["--simulate", "--algo", "distpg", "--env", "CartPole-v1", "--n-learners", "2", "--n-timesteps",
                 "128", "--secret-file", str(tmp_path / "missing"), "-f", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--secret-file" in err and "cannot be read" in err, err


def test_learner_refuses_a_header_with_a_wrong_tag(tmp_path: Path) -> None:
    """A learner whose secret differs from the controller's exits with status 1 and says why."""
    config = config_for(tmp_path)
    network = LoopbackNetwork()
    ctrl = Controller(config)
    controller_wire = Wire(MessageAuth(SECRET), ctrl.n_params, ctrl.rule_size, ctrl.theta_dtype, N_STEPS)
    network.transport(0).send(controller_wire.seal_header(ctrl.header(), 1), 1, TAG_HEADER)
    step = Learner(config, 0)
    with pytest.raises(LearnerExit) as stop:
        LearnerLoop(config, step, network.transport(1), step.rule_size, MessageAuth(SECRET[::-1])).run()
    assert stop.value.code == 1
    assert "learner 0: the controller's HEADER failed authentication" in stop.value.message
    assert SECRET_ENV in stop.value.message


def test_short_messages_read_as_invalid() -> None:
    """gloo leaves the end of a receive buffer as it was when a message is short: 0xFF bytes make that end NaN."""
    wire = Wire(MessageAuth(None), n_params=10, rule_size=0, dtype=th.float32, n_steps=N_STEPS)
    buffer = receive_buffer(wire.vector_nbytes)
    buffer[: 4 * 9] = th.ones(9, dtype=th.float32).view(th.uint8)  # 9 of 10 values arrived
    with pytest.raises(MessageError, match="1 non-finite value"):
        wire.open_vector(buffer, TAG_PAYLOAD, 1, 0, 1)
    with pytest.raises(MessageError, match="expected \\(40,\\) uint8"):
        wire.open_vector(th.zeros(10, dtype=th.float32), TAG_PAYLOAD, 1, 0, 1)
    report = receive_buffer(REPORT_NBYTES)
    report[:40] = th.tensor([1, 0, N_STEPS, 1.0, 0.5], dtype=th.float64).view(th.uint8)
    with pytest.raises(MessageError, match="threshold is NaN"):
        wire.open_report(report, 1)


def test_simulated_secret_adds_a_tag_per_message_and_changes_nothing_else(tmp_path: Path) -> None:
    plain = simulate(config_for(tmp_path / "plain", hp=[*DISTPG_HP]))
    sealed = simulate(config_for(tmp_path / "sealed"), auth=MessageAuth(SECRET))
    assert th.equal(plain.controller.model.parameter_vector(), sealed.controller.model.parameter_vector())
    p = plain.controller.n_params
    for a, b in zip(plain.traffic, sealed.traffic, strict=True):
        assert (a.messages_down, a.messages_up) == (b.messages_down, b.messages_up)
        assert b.bytes_down - a.bytes_down == TAG_NBYTES * b.messages_down
        assert b.bytes_up - a.bytes_up == TAG_NBYTES * b.messages_up
    assert plain.traffic[1].bytes_up == 2 * (REPORT_NBYTES + vector_nbytes(p))


# -------------------------------------------------------------------------------------- real processes
def listening_addresses(pids: list[int]) -> list[str]:
    """Local addresses of the TCP sockets in LISTEN state that belong to the given processes (from /proc)."""
    inodes: set[str] = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        for fd in fd_dir.iterdir() if fd_dir.exists() else []:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    addresses = []
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                address = fields[1].split(":")[0]
                addresses.append(_address_text(address, width))
    return addresses


def _address_text(hex_address: str, width: int) -> str:
    import ipaddress

    raw = bytes.fromhex(hex_address)
    if width == 8:
        return str(ipaddress.IPv4Address(raw[::-1]))
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
    address = ipaddress.IPv6Address(words)
    return str(address.ipv4_mapped or address)


def rogue_command(mode: str, from_iteration: int, argv: list[str]) -> list[str]:
    return [sys.executable, ROGUE_SCRIPT, mode, str(from_iteration), "--", *argv]


def job_args(logdir: Path, n_learners: int, *extra: str) -> list[str]:
    return ["--algo", "distpg", "--env", "CartPole-v1", "--n-timesteps", str(n_learners * N_STEPS * ITERATIONS),
            "--seed", "7", "-f", str(logdir), "--hp", *DISTPG_HP, *extra]


@pytest.fixture
def jobs() -> Any:
    started: list[LocalJob] = []
    yield started
    for job in started:
        job.kill()


def test_rogue_ranks_over_gloo_on_loopback(tmp_path: Path, jobs: list[LocalJob]) -> None:
    """Real processes over gloo, no secret: rank 2 sends PAYLOADs 4 bytes short (gloo accepts them into the larger
    buffer) and rank 3 claims 10^12 timesteps, both from iteration 2. Both are refused, the run ends with every
    process exiting 0, and its state equals a simulation in which they stop answering at iteration 2. While it
    runs, every listening socket of the job is on 127.0.0.1."""
    logdir = tmp_path / "run"
    argv = job_args(logdir, 3, "--link-latency-ms", "30")
    job = spawn_local(argv, 4, tmp_path / "out", commands={2: rogue_command("short_payload", 2, argv),
                                                           3: rogue_command("timesteps", 2, argv)})
    jobs.append(job)
    addresses: list[str] = []
    while job.procs[0].poll() is None and not addresses:
        if (logdir / "traffic.csv").exists() and len(read_rows(logdir / "traffic.csv")) >= 1:
            addresses = listening_addresses([p.pid for p in job.procs])
        time.sleep(0.05)
    codes = job.wait(WAIT_S)
    assert codes == [0, 0, 0, 0], (codes, job.output(0)[-3000:], job.output(2)[-2000:], job.output(3)[-2000:])
    assert addresses and set(addresses) == {"127.0.0.1"}, addresses
    err = job.output(0)
    assert "learner 1 (rank 2) sent an invalid PAYLOAD at iteration 2: PAYLOAD has 1 non-finite value(s)" in err, err
    assert "learner 2 (rank 3) sent an invalid REPORT at iteration 2: REPORT: timesteps 1000000000000.0" in err, err
    reference = simulate(config_for(tmp_path / "reference", n_learners=3),
                         lose={1: 2, 2: 2})
    saved = Controller(config_for(logdir, n_learners=3), str(logdir / CHECKPOINT)).model
    assert_same_state(saved, reference.controller.model)
    assert bool(th.isfinite(saved.parameter_vector()).all())
    assert sorted(p.name for p in (logdir / "pids").iterdir()) == ["rank0"]  # learners write nothing into -f


def test_forged_tags_over_gloo_are_refused(tmp_path: Path, jobs: list[LocalJob]) -> None:
    """With --secret-file, a rank whose tags are made with another key is refused at its first REPORT; every
    message of the others carries 32 bytes more, and the run still equals the simulation."""
    secret = tmp_path / "secret"
    secret.write_bytes(SECRET)
    logdir = tmp_path / "run"
    argv = job_args(logdir, 2, "--secret-file", str(secret))
    job = spawn_local(argv, 3, tmp_path / "out", commands={2: rogue_command("forged", 2, argv)})
    jobs.append(job)
    codes = job.wait(WAIT_S)
    assert codes == [0, 0, 0], (codes, job.output(0)[-3000:], job.output(2)[-2000:])
    assert "learner 1 (rank 2) sent an invalid REPORT at iteration 2: its HMAC tag does not verify" in job.output(0)
    reference = simulate(config_for(tmp_path / "reference"), lose={1: 2},
                         auth=MessageAuth(SECRET))
    saved = Controller(config_for(logdir), str(logdir / CHECKPOINT)).model
    assert_same_state(saved, reference.controller.model)
    rows = read_rows(logdir / "traffic.csv")
    p = saved.n_params
    assert int(rows[0]["bytes_down"]) == 2 * (header_nbytes(p, 0) + TAG_NBYTES)
    assert int(rows[0]["bytes_up"]) == 2 * (REPORT_NBYTES + vector_nbytes(p) + 2 * TAG_NBYTES)
    # after the refusal (whose REPORT was consumed and counted), only learner 0 is asked, as in the reference
    assert [(int(r["bytes_down"]), int(r["bytes_up"])) for r in rows[2:]] == [
        (t.bytes_down, t.bytes_up) for t in reference.traffic[2:]]


def test_uploads_forced_by_the_staleness_bound_pass_the_controllers_checks(tmp_path: Path,
                                                                           capfd: pytest.CaptureFixture[str]) -> None:
    """With max_staleness (D̄) a learner uploads after D̄ silent iterations although its innovation is below the
    threshold: the controller, which broadcast the staleness, accepts that REPORT, and the honest in-memory run over
    the real loops equals the simulation."""
    hp = [*PAPER, f"n_steps={N_STEPS}", "learning_rate=0.002", "sigma2=1e12", "max_staleness=2"]
    config = config_for(tmp_path / "run", hp=hp, algo="lapg")
    ctrl, exits = run_in_memory(config, {})
    assert "sent an invalid" not in capfd.readouterr().err and exits == [0, 0]
    reference = simulate(config_for(tmp_path / "reference", hp=hp, algo="lapg"))
    assert_same_state(ctrl.model, reference.controller.model)
    uploads = ctrl.model.communication.uploads
    assert uploads[0].all() and uploads[3].all() and not uploads[[1, 2, 4]].any(), uploads  # forced at k = 4


def test_same_sample_resume_over_the_real_loops_resends_the_anchors(tmp_path: Path,
                                                                    capfd: pytest.CaptureFixture[str]) -> None:
    """innovation=same_sample, resumed from a checkpoint over the real controller and learner loops (with a secret):
    every learner resyncs with a LAGGED and an ANCHOR message (θ̂_m), and the run ends exactly where an
    uninterrupted simulation ends."""
    hp = [*PAPER, f"n_steps={N_STEPS}", "learning_rate=0.002", "xi=0.1", "innovation=same_sample"]
    straight = simulate(config_for(tmp_path / "straight", hp=hp, algo="lapg"))
    simulate(config_for(tmp_path / "run", hp=hp, algo="lapg"), stop_after=3)
    auth = MessageAuth(SECRET)
    ctrl, exits = run_in_memory(config_for(tmp_path / "run", hp=hp, algo="lapg", resume=True), {}, auth)
    assert "sent an invalid" not in capfd.readouterr().err and exits == [0, 0]
    assert_same_state(ctrl.model, straight.controller.model)
    assert th.equal(ctrl.model.anchor_parameters, straight.controller.model.anchor_parameters)
    uploads = ctrl.model.communication.uploads
    assert uploads[3:].any() and not uploads[3:].all(), uploads
    rows = read_rows(tmp_path / "run" / "traffic.csv")
    p = ctrl.n_params
    # iteration 4 carries, per learner, a LAGGED and an ANCHOR more than iteration 5
    assert int(rows[3]["bytes_down"]) - int(rows[4]["bytes_down"]) == 2 * 2 * (vector_nbytes(p) + TAG_NBYTES)
    # the learners tested against ∇̂_m^IS at the right θ̂_m: their reported ‖·‖² are those of the straight run
    resumed = read_rows(tmp_path / "run" / "sb3_resumed_at_3" / "progress.csv")
    reference = read_rows(tmp_path / "straight" / "sb3" / "progress.csv")[3:]
    for m in range(2):
        key = f"train/learner_{m}/innovation_sq"
        assert [r[key] for r in resumed] == [r[key] for r in reference]


def test_learner_resync_checks_what_it_receives(tmp_path: Path) -> None:
    """A resync's vectors must be finite of shape (P,), and the same-sample innovation needs θ̂_m with it."""
    hp = [f"n_steps={N_STEPS}", "innovation=same_sample"]
    step = Learner(config_for(tmp_path, hp=hp, algo="lapg"), 0)
    p = step.n_params
    with pytest.raises(ValueError, match="needs θ̂_m"):
        step.resync(th.zeros(p))
    with pytest.raises(ValueError, match="θ̂_m must be a finite vector of shape"):
        step.resync(th.zeros(p), th.full((p,), float("nan")))
    with pytest.raises(ValueError, match="lagged gradient must be a finite vector of shape"):
        step.resync(th.zeros(p + 1), th.zeros(p))
    anchor = th.arange(p, dtype=th.float32)
    step.resync(th.ones(p), anchor)
    assert th.equal(step.anchor, anchor) and th.equal(step.lagged, th.ones(p))

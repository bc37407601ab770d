"""Command line: ``torchrun --nproc-per-node <M+1> -m sb3_lapg.torchrun --algo lapg --env CartPole-v1 ...``.

Every rank parses the same arguments; rank 0 becomes the controller, ranks 1..M the learners. ``--simulate``
runs the controller and M learners in this one process, without torch.distributed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from typing import NoReturn

import gymnasium as gym
import torch as th

from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.ledger import CommunicationLedger
from sb3_lapg.frontend import EXIT_USAGE, OneLineParser
from sb3_lapg.torchrun import progress
from sb3_lapg.torchrun.auth import SECRET_ENV, MessageAuth, read_secret
from sb3_lapg.torchrun.config import ConfigError, RunConfig, build_config
from sb3_lapg.torchrun.controller import CHECKPOINT, Controller
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.rendezvous import join_process_group
from sb3_lapg.torchrun.runlog import TRAFFIC_CSV, RunLog
from sb3_lapg.torchrun.runner import (
    ControllerLoop,
    LearnerExit,
    LearnerLoop,
    logger_formats,
    open_controller,
)
from sb3_lapg.torchrun.simulation import simulate
from sb3_lapg.torchrun.transport import CountingTransport, LinkModel
from sb3_lapg.validation import short

PROG = "sb3_lapg.torchrun"


def make_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description="Distributed LAPG / DistPG over torch.distributed (gloo): rank 0 is "
                     "the controller, ranks 1..M the learners. Launch with torchrun --nproc-per-node M+1.")
    parser.add_argument("--algo", required=True, help="lapg (Algorithm 2) or distpg (Algorithm 1)")
    parser.add_argument("--env", required=True, help="Gymnasium env id of every learner's environment")
    parser.add_argument("-n", "--n-timesteps", type=int, default=None, help="training budget (default: the config's)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("-f", "--log-folder", default="logs/distributed", help="run directory (CSV, TB, checkpoint)")
    parser.add_argument("-params", "--hyperparams", dest="params", nargs="+", default=[], metavar="KEY:VALUE",
                        help="override entry keys, values read as YAML, never evaluated (e.g. learning_rate:0.01)")
    parser.add_argument("--hp", nargs="+", default=[], metavar="KEY:VALUE",
                        help="alias of -params (key=value is also understood)")
    parser.add_argument("-conf", "--conf-file", default=None, help="RL-Zoo-style YAML file")
    parser.add_argument("--config-name", default=None, help="entry of the YAML file (default: the env id)")
    parser.add_argument("--learner-timeout-s", type=float, default=60.0,
                        help="seconds the controller waits for a learner per iteration (default 60)")
    parser.add_argument("--controller-timeout-s", type=float, default=600.0,
                        help="seconds a learner waits for the controller before exiting (default 600)")
    parser.add_argument("--link-latency-ms", type=float, default=0.0, help="injected latency per message")
    parser.add_argument("--link-bandwidth-mbps", type=float, default=0.0,
                        help="injected bandwidth of the controller's link in Mbit/s (0: unlimited)")
    parser.add_argument("--checkpoint-freq", "--checkpoint-every", dest="checkpoint_every", type=int, default=10,
                        help="iterations between checkpoints (default 10; --checkpoint-every is an alias)")
    parser.add_argument("--resume", action="store_true", help="continue from <log folder>/checkpoint.zip")
    parser.add_argument("--overwrite", action="store_true",
                        help="discard an existing run's checkpoint.zip and traffic.csv in the log folder")
    parser.add_argument("--trust-file", action="store_true",
                        help="resume by unpickling checkpoint.zip as SB3 does; only for files from a trusted source")
    parser.add_argument("--simulate", action="store_true", help="run controller and learners in this process")
    parser.add_argument("--n-learners", type=int, default=None, help="M for --simulate (default: n_envs)")
    parser.add_argument("--device", default="cpu", help="torch device of the policies (default cpu)")
    parser.add_argument("--torch-threads", type=int, default=1, help="intra-op threads per process (default 1)")
    parser.add_argument("--secret-file", default=None,
                        help=f"file holding the run's shared secret: every message is authenticated with HMAC-SHA256 "
                        f"(default: ${SECRET_ENV} if set, else no authentication)")
    parser.add_argument("--progress", "--progress-bar", dest="progress", action="store_true",
                        help="a progress bar of the run's iterations on the controller, as train's --progress (needs "
                        "tqdm and rich; --progress-bar is an alias)")
    parser.add_argument("-v", "--verbose", type=int, default=0, help="1: SB3's table per iteration on rank 0")
    return parser


def config_from_args(args: argparse.Namespace, n_learners: int | None) -> RunConfig:
    """The run configuration; ``n_learners`` is M when the launcher fixes it (``WORLD_SIZE - 1``)."""
    if args.n_learners is not None:
        if n_learners is not None and args.n_learners != n_learners:
            raise ConfigError(f"--n-learners {args.n_learners} disagrees with the launch: WORLD_SIZE - 1 = "
                              f"{n_learners} learners")
        if args.n_learners < 1:
            raise ConfigError(f"--n-learners {args.n_learners} is invalid: it must be an integer >= 1")
        n_learners = args.n_learners
    if args.device != "auto":
        try:
            th.device(args.device)
        except (RuntimeError, ValueError):
            raise ConfigError(f"--device {short(args.device)} is invalid: use auto, cpu, cuda, cuda:<index> or "
                              "another torch device") from None
    config = build_config(
        algo=args.algo, env_id=args.env, n_learners=n_learners, n_timesteps=args.n_timesteps, seed=args.seed,
        conf_file=args.conf_file, config_name=args.config_name, hp=args.hp, params=args.params,
        logdir=args.log_folder,
        learner_timeout_s=args.learner_timeout_s, controller_timeout_s=args.controller_timeout_s,
        link_latency_ms=args.link_latency_ms, link_bandwidth_mbps=args.link_bandwidth_mbps,
        checkpoint_every=args.checkpoint_every, resume=args.resume, device=args.device,
        torch_threads=args.torch_threads, verbose=args.verbose, trust_file=args.trust_file,
        progress=args.progress,
    )
    return config


def _check_run_dir(config: RunConfig, overwrite: bool) -> None:
    """On the controller only (the run directory lives on rank 0's host): ``--resume`` needs a checkpoint, and a
    fresh run refuses to replace an existing run's checkpoint and traffic log unless ``--overwrite`` says so (then
    they are removed first, so that a torchrun restart cannot resume from the old run's checkpoint)."""
    checkpoint = os.path.join(config.logdir, CHECKPOINT)
    if config.resume:
        if not os.path.exists(checkpoint) and not _restarted():
            raise ConfigError(f"--resume: there is no '{checkpoint}' to resume from")
        return
    existing = [path for path in (checkpoint, os.path.join(config.logdir, TRAFFIC_CSV)) if os.path.exists(path)]
    if existing and not overwrite:
        raise ConfigError(f"'{config.logdir}' already holds a run ({', '.join(map(os.path.basename, existing))}); "
                          "pass --resume to continue it or --overwrite to start again")
    for path in existing:
        os.remove(path)


#: the run lock of this process's controller, released when the process exits
_LOCKS = contextlib.ExitStack()


def _locked(config: RunConfig) -> contextlib.AbstractContextManager[None]:
    """``train``'s run lock (:func:`sb3_lapg.cli.run_lock`) on the log folder: two controllers or ``--simulate``
    runs into one ``-f`` folder would splice traffic.csv, and ``--overwrite`` would delete a live run's files."""
    from sb3_lapg.cli import run_lock

    os.makedirs(config.logdir, exist_ok=True)
    return run_lock(config.logdir)


def _restarted() -> bool:
    """Whether torchrun restarted the workers after a failure (then the controller resumes on its own)."""
    return int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")) > 0


def _user_error(message: str, loud: bool) -> int:
    if loud:
        print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return EXIT_USAGE


def _summary(config: RunConfig, ledger: CommunicationLedger, wall: float) -> str:
    return (f"{config.algo} on {config.env_id}: {ledger.n_iterations} iterations, {ledger.total_uploads} uploads "
            f"of {ledger.n_iterations * config.n_learners} possible, {wall:.1f} s; logs in {config.logdir}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of every rank (and of ``--simulate``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    launched = "RANK" in os.environ and "WORLD_SIZE" in os.environ
    rank = int(os.environ.get("RANK", "0"))
    loud = rank == 0 or os.environ.get("LOCAL_RANK", "0") == "0"
    try:
        args = make_parser().parse_args(argv)
        if args.progress and rank == 0:  # only the controller draws it: a missing tqdm/rich is said before the run
            progress.rich_tqdm()
        secret = read_secret(args.secret_file)
        if args.simulate:
            if launched:
                raise ConfigError("--simulate runs everything in one process: do not launch it with torchrun")
            config = config_from_args(args, None)
            with _locked(config):  # a second run into this folder is refused, and --overwrite spares a live one
                _check_run_dir(config, args.overwrite)
                return _simulate(config, MessageAuth(secret))
        if not launched:
            raise ConfigError("not launched by torchrun (RANK/WORLD_SIZE unset): use torchrun --nproc-per-node "
                              "M+1 -m sb3_lapg.torchrun ..., or add --simulate")
        world = int(os.environ["WORLD_SIZE"])
        if world < 2:
            raise ConfigError(f"WORLD_SIZE={world}: a distributed run needs a controller and at least one learner "
                              "(torchrun --nproc-per-node 2 or more)")
        config = config_from_args(args, world - 1)
        if _restarted():
            config.resume = True
        th.set_num_threads(config.torch_threads)
        # built before the rendezvous, so a user mistake surfaces on every rank at once
        if rank == 0:
            _LOCKS.enter_context(_locked(config))  # held until the controller exits (os._exit releases it)
            _check_run_dir(config, args.overwrite)
        role = open_controller(config) if rank == 0 else Learner(config, rank - 1)
    except (ConfigError, gym.error.Error, ValueError, ImportError) as error:
        # ValueError: the algorithm's own argument validation, whose messages name the argument; ImportError: an
        # optional dependency (--progress needs tqdm and rich)
        return _user_error(_first_line(error), loud)
    except OSError as error:  # a missing, read-only or full log folder: name the path
        where = f"'{error.filename}': " if error.filename else ""
        return _user_error(f"{where}{error.strerror or _first_line(error)}", loud)
    auth = MessageAuth(secret, int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")))
    if isinstance(role, Controller):
        _write_pid(config, rank)  # only rank 0 writes into the run directory
        return _run_controller(config, role, auth)
    return _run_learner(config, role, rank, auth)


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def _simulate(config: RunConfig, auth: MessageAuth) -> int:
    th.set_num_threads(config.torch_threads)
    start = time.monotonic()
    result = simulate(config, auth=auth)
    print(f"{PROG} (simulated): {_summary(config, result.controller.ledger, time.monotonic() - start)}", flush=True)
    return 0


def _write_pid(config: RunConfig, rank: int) -> None:
    """``<log folder>/pids/rank0``: the controller's pid and torchrun restart count, for supervisors and tests."""
    folder = os.path.join(config.logdir, "pids")
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, f"rank{rank}"), "w") as file:
        file.write(f"{os.getpid()} {os.environ.get('TORCHELASTIC_RESTART_COUNT', '0')}\n")


def _group_timeout_s(config: RunConfig) -> float:
    # gloo closes a pair when one operation outlives this timeout; our own timeouts are shorter and harmless
    return max(1800.0, 2 * config.controller_timeout_s)


#: the rendezvous store key where the controller publishes :meth:`MessageAuth.proof`
SECRET_CHECK_KEY = "sb3_lapg/secret_check"


def _run_controller(config: RunConfig, controller: Controller, auth: MessageAuth) -> int:
    store = join_process_group(0, _group_timeout_s(config))
    store.set(SECRET_CHECK_KEY, auth.proof())  # before any message: a learner with another secret stops at once
    link = LinkModel.from_flags(config.link_latency_ms, config.link_bandwidth_mbps)
    log = RunLog(config.logdir, controller.iterations_done, logger_formats(config))
    controller.model.set_logger(log.logger)
    start = time.monotonic()
    try:
        ControllerLoop(config, controller, CountingTransport(0, link), log, auth, store).run()
    except NonFiniteError as error:  # nothing was applied; the last checkpoint is the last good state
        log.close()
        print(f"{PROG}: error: {error}", file=sys.stderr, flush=True)
        _exit_now(1)
    finally:
        log.close()
    print(f"{PROG}: {_summary(config, controller.ledger, time.monotonic() - start)}", flush=True)
    _exit_now(0)


def _run_learner(config: RunConfig, step: Learner, rank: int, auth: MessageAuth) -> int:
    store = join_process_group(rank, _group_timeout_s(config))
    mismatch = auth.mismatch(store.get(SECRET_CHECK_KEY))  # waits for the controller to publish it
    if mismatch is not None:  # else its first message would be refused, or gloo would abort on a size mismatch
        print(f"{PROG}: learner {rank - 1} (rank {rank}): error: {mismatch}", file=sys.stderr, flush=True)
        _exit_now(1)
    try:
        code = LearnerLoop(config, step, CountingTransport(rank), step.rule_size, auth, store).run()
    except LearnerExit as stop:
        print(f"{PROG}: {stop.message}", file=sys.stderr, flush=True)
        code = stop.code
    except NonFiniteError as error:  # e.g. a NaN reward of its env: nothing was sent; the controller goes on without it
        print(f"{PROG}: learner {rank - 1} (rank {rank}): error: {_first_line(error)}; this learner stops, the "
              "controller goes on with its last uploaded gradient", file=sys.stderr, flush=True)
        code = 1
    _exit_now(code)


def _exit_now(code: int) -> NoReturn:
    """Exit without tearing gloo down: receives posted to dead or stalled peers are still being waited on by
    daemon threads, and destroying the process group under them aborts the process (std::terminate). Everything
    worth keeping (CSV, logger, checkpoint) is closed and flushed by now."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

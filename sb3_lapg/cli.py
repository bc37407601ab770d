"""``sb3-lapg``: train, compare, plot and report LAPG / DistPG runs from RL-Zoo-style YAML files.

Subcommands (flags follow RL Baselines3 Zoo's names where they overlap)::

    sb3-lapg train   --algo lapg --env coopnav-parallel-M2 -conf zoo_configs/lapg.yml --seed 0 1 2 -f logs
    sb3-lapg compare --env coopnav-parallel-M2 --estimators gpomdp reinforce --seed 0 1 2 3 4 -f logs
    sb3-lapg plot    -f logs -o docs/results --format png svg
    sb3-lapg report  -f logs -o docs/results/table.md

Every run writes ``<log folder>/<entry>/<algo>-<estimator>/seed<k>/``: ``config.yml`` (what was run),
``communication.csv`` (one row per iteration), ``checkpoint.zip`` (every ``--checkpoint-freq`` iterations) and
``model.zip`` (at the end), all written atomically. A run locks its directory (a second run into it is refused),
``--resume`` continues from the checkpoint, skips finished runs and refuses changed hyper-parameters, and
``--overwrite`` starts again. Mistakes in flags, configs or paths, and OS errors such as a full disk, end the
program with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fcntl
import functools
import io
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_lapg.callbacks import CommunicationCallback, GuardedCallback, IterationCheckpoint, ProgressLine
from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.common.ledger import CSV_FIELDS
from sb3_lapg.config import (
    ALGOS,
    MAX_N_TIMESTEPS,
    ConfigError,
    ExperimentConfig,
    effective_entry,
    load_experiment,
    parse_override,
    safe_load,
)
from sb3_lapg.fileio import atomic_save, atomic_write, remove_stale_partials
from sb3_lapg.frontend import EXIT_INTERRUPTED, EXIT_USAGE, OneLineParser
from sb3_lapg.report import CSV_NAME, TRIGGER_NAME, read_scaled
from sb3_lapg.resources import packaged_config
from sb3_lapg.validation import check_int, short

PROG = "sb3-lapg"
ESTIMATORS = ("gpomdp", "reinforce")
CHECKPOINT = "checkpoint.zip"
MODEL = "model.zip"
DEFAULT_CONF = "zoo_configs/{algo}.yml"  # shipped in the package: sb3_lapg.resources.packaged_config
RUN_CONFIG = "config.yml"
LOCK = ".lock"
#: largest --seed (numpy's seeds are 32-bit)
MAX_SEED = 2**32 - 1
#: most --jobs and --torch-threads
MAX_WORKERS = 1024
_UNSET = object()


# ------------------------------------------------------------------------------------------------ one run
@dataclass
class RunSpec:
    """Everything one training run needs (picklable, for ``--jobs``).

    :param conf_file: the YAML file.
    :param entry: its entry (env id or experiment name).
    :param algo: ``"lapg"`` or ``"distpg"``.
    :param seed: the seed.
    :param log_folder: root of the run directories.
    :param estimator: overrides the entry's estimator (None: keep it).
    :param n_timesteps: overrides the entry's budget (None: keep it).
    :param overrides: ``-params`` pairs.
    :param tensorboard_log: TensorBoard root (None: off).
    :param checkpoint_freq: iterations between checkpoints.
    :param resume: continue from a checkpoint; skip finished runs.
    :param overwrite: delete an existing run directory's results first.
    :param progress: SB3's progress bar.
    :param log_every: iterations between progress lines (0: none).
    :param verbose: SB3 verbosity.
    :param device: torch device.
    :param torch_threads: ``torch.set_num_threads``.
    :param trust_file: ``--resume`` unpickles the checkpoint as SB3 does (``trusted=True``), for a file that needs
        it and comes from a source you trust (see docs/security.md).
    """

    conf_file: str
    entry: str
    algo: str
    seed: int
    log_folder: str
    estimator: str | None = None
    n_timesteps: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    tensorboard_log: str | None = None
    checkpoint_freq: int = 10
    resume: bool = False
    overwrite: bool = False
    progress: bool = False
    log_every: int = 0
    verbose: int = 0
    device: str = "cpu"
    torch_threads: int = 1
    trust_file: bool = False

    def experiment(self) -> ExperimentConfig:
        overrides = dict(self.overrides)
        if self.estimator is not None:
            overrides["estimator"] = self.estimator
        return load_experiment(self.conf_file, self.entry, self.algo, overrides)

    def run_dir(self, experiment: ExperimentConfig) -> str:
        estimator = experiment.hyperparams.get("estimator", "gpomdp")
        return run_directory(self.log_folder, self.entry, self.algo, estimator, self.seed)


def entry_folder(entry: str) -> str:
    """Folder name of an entry (``/`` of namespaced env ids becomes ``_``)."""
    return entry.replace("/", "_")


def run_directory(log_folder: str, entry: str, algo: str, estimator: str, seed: int) -> str:
    return os.path.join(log_folder, entry_folder(entry), f"{algo}-{estimator}", f"seed{seed}")


def rewrite_csv(path: str, model: AggregatedPolicyGradient) -> None:
    """Rewrite ``communication.csv`` (atomically) from the model's ledger; a resumed run then appends to it."""
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(CSV_FIELDS)
    writer.writerows(model.communication.csv_rows())
    atomic_write(path, lambda file: file.write(text.getvalue().encode()))


@contextlib.contextmanager
def run_lock(run_dir: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``<run_dir>/.lock`` (created if need be) for the ``with`` block, or raise
    :class:`ConfigError` if another process holds it. The kernel drops the lock when its holder exits, killed or
    not, so a crash leaves no stale lock; the file itself stays (removing it would race with a new holder)."""
    path = os.path.join(run_dir, LOCK)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            pid = f" (pid {short(holder)})" if holder else ""
            raise ConfigError(f"run directory '{run_dir}' is in use by another sb3-lapg run{pid}; wait for it to "
                              "end, or use another -f/--seed") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        remove_stale_partials(run_dir)  # half-written files of a run that was killed: nobody else writes here now
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def read_run_config(path: str) -> dict[str, Any]:
    """A run directory's ``config.yml`` (read as YAML without aliases)."""
    try:
        with open(path, encoding="utf-8") as file:
            data, _ = safe_load(file.read(), path)
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"'{path}' cannot be read: {_reason(error)}") from None
    if not isinstance(data, dict) or not isinstance(data.get("entry_as_read", {}), dict):
        raise ConfigError(f"'{path}' is not a run record written by sb3-lapg train")
    return data


def changed_hyperparams(saved: dict[str, Any], experiment: ExperimentConfig, overrides: dict[str, Any]
                        ) -> list[str]:
    """``key (was -> now)`` for every entry key (``-params`` applied) that differs from the run's ``config.yml``;
    ``n_timesteps`` is left out (``--resume -n`` with a larger budget continues a run)."""
    before = effective_entry(saved.get("entry_as_read") or {}, saved.get("overrides") or {})
    now = effective_entry(experiment.raw, overrides)
    keys = sorted(k for k in {*before, *now} - {"n_timesteps"} if before.get(k, _UNSET) != now.get(k, _UNSET))

    def show(entry: dict[str, Any], key: str) -> str:
        return short(entry[key]) if key in entry else "unset"

    return [f"{k} ({show(before, k)} -> {show(now, k)})" for k in keys]


def train_run(spec: RunSpec) -> dict[str, Any]:
    """Train (or resume, or skip) one run; return its summary (run dir, iterations, return, uploads, seconds).

    The run directory is locked (:func:`run_lock`) for the whole run, so a second run into it is refused.
    """
    th.set_num_threads(spec.torch_threads)
    # torch.distributions re-checks every sampled action against its support: pure overhead here (about 20 % of a
    # Cooperative Navigation iteration) that changes no number
    th.distributions.Distribution.set_default_validate_args(False)
    experiment = spec.experiment()
    run_dir = spec.run_dir(experiment)
    os.makedirs(run_dir, exist_ok=True)
    with run_lock(run_dir):
        return _train_locked(spec, experiment, run_dir)


def _train_locked(spec: RunSpec, experiment: ExperimentConfig, run_dir: str) -> dict[str, Any]:
    csv_path, ckpt_path, model_path, config_path = (os.path.join(run_dir, name)
                                                    for name in (CSV_NAME, CHECKPOINT, MODEL, RUN_CONFIG))
    estimator = experiment.hyperparams.get("estimator", "gpomdp")
    label = f"{spec.entry} {spec.algo}-{estimator} seed {spec.seed}"
    n_timesteps = spec.n_timesteps or experiment.n_timesteps
    existing = [p for p in (csv_path, ckpt_path, model_path) if os.path.exists(p)]
    if existing and not (spec.resume or spec.overwrite):
        raise ConfigError(f"run directory '{run_dir}' already holds results; pass --resume to continue it or "
                          "--overwrite to start again")
    if spec.overwrite and not spec.resume:
        for path in existing:
            os.remove(path)
    saved = [p for p in (ckpt_path, model_path) if os.path.exists(p)]
    resumed = spec.resume and bool(saved)
    if resumed:
        if not os.path.exists(config_path):
            raise ConfigError(f"--resume: '{run_dir}' has a model but no {RUN_CONFIG}, so its hyper-parameters "
                              "cannot be checked; use --overwrite to start again")
        changed = changed_hyperparams(read_run_config(config_path), experiment, spec.overrides)
        if changed:
            raise ConfigError(f"--resume: the hyper-parameters differ from the run's {RUN_CONFIG}: "
                              f"{', '.join(changed)}; resume without the changes, or start a new run (--overwrite, "
                              "or another -f)")
        if os.path.exists(model_path) and os.path.exists(csv_path):
            summary = _csv_summary(csv_path)
            if summary.get("timesteps", 0) >= n_timesteps:
                return {"run_dir": run_dir, "label": label, "status": "done before", **summary}
    else:  # rows of a run that never reached a checkpoint: it starts over
        for path in (csv_path, os.path.join(run_dir, TRIGGER_NAME)):
            if os.path.exists(path):
                os.remove(path)
    env = experiment.make_env(spec.seed)
    try:
        return _train(spec, experiment, env, label, resumed, (csv_path, ckpt_path, model_path, config_path),
                      n_timesteps)
    finally:
        env.close()


def _train(spec: RunSpec, experiment: ExperimentConfig, env: Any, label: str, resumed: bool,
           paths: tuple[str, str, str, str], n_timesteps: int) -> dict[str, Any]:
    csv_path, ckpt_path, model_path, config_path = paths
    estimator = experiment.hyperparams.get("estimator", "gpomdp")
    tb_name = f"{entry_folder(spec.entry)}_{spec.algo}-{estimator}_seed{spec.seed}"
    if resumed:
        saved = [p for p in (ckpt_path, model_path) if os.path.exists(p)]
        latest = max(saved, key=os.path.getmtime)  # a finished run given a larger budget continues its model
        model = experiment.algo_class.load(latest, env=env, device=spec.device, tensorboard_log=spec.tensorboard_log,
                                           trusted=spec.trust_file)
        model.set_random_seed(spec.seed + 1 + model.communication.n_iterations)
        rewrite_csv(csv_path, model)
    else:
        model = experiment.make_model(env, seed=spec.seed, tensorboard_log=spec.tensorboard_log,
                                      verbose=spec.verbose, device=spec.device)
        _write_run_config(config_path, spec, experiment, n_timesteps)
    total = experiment.n_iterations(env, n_timesteps)
    trigger_path = os.path.join(os.path.dirname(csv_path), TRIGGER_NAME)
    callbacks: list[BaseCallback] = [CommunicationCallback(csv_path=csv_path, trigger_csv_path=trigger_path),
                                     IterationCheckpoint(ckpt_path, spec.checkpoint_freq)]
    if spec.log_every:
        scaled = read_scaled(config_path)
        callbacks.append(ProgressLine(label, total, spec.log_every, "scaled return" if scaled else "return"))
    # a config's callback that fails (wrong keyword types surface only once it runs) is one line naming it
    callbacks += [GuardedCallback(cb, f"{experiment.source}: callback {type(cb).__qualname__}")
                  for cb in experiment.make_callbacks()]
    remaining = n_timesteps - model.num_timesteps
    start = time.time()
    if remaining > 0:
        model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=not resumed,
                    progress_bar=spec.progress, tb_log_name=tb_name)
    atomic_save(model, model_path)
    return {"run_dir": os.path.dirname(model_path), "label": label, "status": "resumed" if resumed else "trained",
            "seconds": time.time() - start, **_csv_summary(csv_path)}


def _write_run_config(path: str, spec: RunSpec, experiment: ExperimentConfig, n_timesteps: int) -> None:
    record = {"algo": spec.algo, "entry": spec.entry, "conf_file": spec.conf_file, "source": experiment.source,
              "seed": spec.seed, "n_timesteps": n_timesteps, "overrides": dict(spec.overrides),
              "estimator": experiment.hyperparams.get("estimator", "gpomdp"), "entry_as_read": experiment.raw}
    text = yaml.safe_dump(record, sort_keys=False)
    atomic_write(path, lambda file: file.write(text.encode()))


def _csv_summary(path: str) -> dict[str, Any]:
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        return {"iterations": 0}
    try:
        return {"iterations": int(rows[-1]["iteration"]), "final_return": float(rows[-1]["mean_return"]),
                "total_uploads": int(rows[-1]["cumulative_uploads"]), "timesteps": int(rows[-1]["timesteps"])}
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"'{path}' is not a communication.csv written by sb3-lapg (columns {list(CSV_FIELDS)})"
                          ) from None


def run_all(specs: list[RunSpec], jobs: int) -> list[dict[str, Any]]:
    """Run the specs (``jobs`` processes at once), printing one line per finished run."""
    results = []

    def report(i: int, result: dict[str, Any]) -> None:
        seconds = f", {result['seconds']:.0f} s" if "seconds" in result else ""
        n = result.get("iterations", 0)
        print(f"[{i}/{len(specs)}] {result['label']}: {result['status']}, {n} iteration{'' if n == 1 else 's'}, "
              f"last return {result.get('final_return', float('nan')):.2f}, uploads "
              f"{result.get('total_uploads', 0)}{seconds}", flush=True)
        results.append(result)

    if jobs <= 1 or len(specs) <= 1:
        for i, spec in enumerate(specs, 1):
            report(i, train_run(spec))
        return results
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, len(specs))) as pool:
            for i, result in enumerate(pool.map(train_run, specs), 1):
                report(i, result)
    except BrokenProcessPool:
        raise RunCrashed(f"a training process of --jobs {jobs} died (killed by a signal, or out of memory) after "
                         f"{len(results)} of {len(specs)} runs finished; their results and the others' last "
                         "checkpoints are kept: continue with --resume (fewer --jobs if memory ran out)") from None
    return results


class RunCrashed(RuntimeError):
    """A worker process of ``--jobs`` died: one line, exit status 1."""


# ------------------------------------------------------------------------------------------------ parser
def _add_run_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True, help="config entry: a Gymnasium id or an experiment name")
    parser.add_argument("--seed", type=int, nargs="+", default=[0], help="one or more seeds (default 0)")
    parser.add_argument("-n", "--n-timesteps", type=int, default=None, help="overrides the entry's n_timesteps")
    parser.add_argument("-f", "--log-folder", default="logs", help="root of the run directories (default logs)")
    parser.add_argument("-tb", "--tensorboard-log", default=None, help="TensorBoard log directory")
    parser.add_argument("-params", "--hyperparams", "--hp", nargs="+", default=[], metavar="KEY:VALUE",
                        help="override entry keys (values read as YAML, never evaluated); --hp is an alias")
    parser.add_argument("--progress", action="store_true", help="show SB3's progress bar (needs tqdm and rich)")
    parser.add_argument("--log-every", type=int, default=10, help="iterations between progress lines (0: none)")
    parser.add_argument("--checkpoint-freq", type=int, default=10, help="iterations between checkpoints")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint; skip finished runs")
    parser.add_argument("--overwrite", action="store_true", help="discard existing results of these runs")
    parser.add_argument("--trust-file", action="store_true",
                        help="--resume: unpickle the checkpoint as SB3 does; only for files from a trusted source")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained in parallel processes (default 1)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch threads per run (default 1)")
    parser.add_argument("--verbose", type=int, default=0, choices=[0, 1, 2],
                        help="SB3 verbosity: 0 quiet, 1 SB3's table of the logged values every iteration, 2 debug "
                             "(default 0)")


def make_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, prog_in_message=True,
                           description="LAPG / DistPG experiments from RL-Zoo-style YAML configs.")
    sub = parser.add_subparsers(dest="command", required=True,
                                parser_class=functools.partial(OneLineParser, prog_in_message=True))

    train = sub.add_parser("train", help="train one algorithm on one config entry for one or more seeds")
    train.add_argument("--algo", required=True, choices=sorted(ALGOS), help="lapg or distpg")
    train.add_argument("-conf", "--conf-file", default=None,
                       help="YAML file (default: the packaged zoo_configs/<algo>.yml)")
    train.add_argument("--estimator", choices=ESTIMATORS, default=None, help="override the entry's estimator")
    _add_run_flags(train)

    compare = sub.add_parser("compare", help="LAPG vs DistPG on the same entry and seeds")
    compare.add_argument("--algos", nargs="+", choices=sorted(ALGOS), default=["distpg", "lapg"])
    compare.add_argument("-conf", "--conf-file", nargs="+", default=None,
                         help="one YAML file per --algos entry, in order (default: the packaged "
                              "zoo_configs/<algo>.yml)")
    compare.add_argument("--estimators", nargs="+", choices=ESTIMATORS, default=None,
                         help="estimators to run (default: each entry's own)")
    _add_run_flags(compare)

    for name, text in (("plot", "figures: return vs iterations, steps, uploads, bytes and wall-clock; upload rasters; "
                                "the trigger"), ("report", "Markdown table")):
        cmd = sub.add_parser(name, help=text)
        cmd.add_argument("-f", "--log-folder", default="logs",
                         help="a folder of sb3-lapg runs, RL Zoo runs or torchrun runs, or one CommunicationCallback "
                              "CSV / traffic.csv (default logs)")
        cmd.add_argument("--env", nargs="+", default=None, help="entries to include (default: all found)")
        cmd.add_argument("--last", type=int, default=10, help="final return = mean of the last N iterations")
        cmd.add_argument("--window", type=int, default=10, help="moving-average window of the curves")
        cmd.add_argument("--csv", default=None, help="also write the mean and std curves (vs iterations and uploads)")
    plot = sub.choices["plot"]
    plot.add_argument("-o", "--output", default=None, help="output folder (default: <log folder>/figures)")
    plot.add_argument("--format", nargs="+", default=["png"], choices=["png", "svg", "pdf"])
    report = sub.choices["report"]
    report.add_argument("-o", "--output", default=None, help="write the table to this file (default: stdout)")
    report.add_argument("--target", type=float, default=0.9,
                        help="fraction of DistPG's improvement for the 'iterations to' columns (default 0.9)")
    return parser


def _check_device(device: str) -> str:
    """``auto`` or a device string torch understands (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    if device != "auto":
        try:
            th.device(device)
        except (RuntimeError, ValueError):
            raise ConfigError(f"--device {short(device)} is invalid: use auto, cpu, cuda, cuda:<index> or another "
                              "torch device") from None
    return device


def _check_flag(flag: str, value: int, minimum: int, maximum: int | None = None) -> None:
    try:
        check_int(flag, value, minimum, maximum)
    except ValueError as error:
        raise ConfigError(str(error).replace(f"{flag}=", f"{flag} ", 1)) from None


def _unique_seeds(seeds: Sequence[int]) -> list[int]:
    """``--seed`` values in order, each once; a repeated one would train into the same run directory twice."""
    unique = list(dict.fromkeys(seeds))
    if len(unique) < len(seeds):
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        print(f"{PROG}: note: --seed {' '.join(map(str, repeated))} given more than once; each seed runs once",
              file=sys.stderr)
    return unique


def _specs(args: argparse.Namespace, algos: Sequence[str], conf_files: Sequence[str],
           estimators: Sequence[str | None]) -> list[RunSpec]:
    overrides = dict(parse_override(item) for item in args.hyperparams)
    if "env_id" in overrides:  # the run folder is named after the entry: another env would train into its folder
        raise ConfigError(f"-params env_id:{short(overrides['env_id'])} is refused: the run directory is named after "
                          "the entry (--env); select another env with --env, or add an entry with env_id to the "
                          "config")
    for flag, value, maximum in (("--checkpoint-freq", args.checkpoint_freq, None), ("--jobs", args.jobs, MAX_WORKERS),
                                 ("--torch-threads", args.torch_threads, MAX_WORKERS)):
        _check_flag(flag, value, 1, maximum)
    if args.n_timesteps is not None:
        _check_flag("--n-timesteps", args.n_timesteps, 1, MAX_N_TIMESTEPS)
    for seed in args.seed:
        _check_flag("--seed", seed, 0, MAX_SEED)
    _check_device(args.device)
    seeds = _unique_seeds(args.seed)
    specs: dict[str, RunSpec] = {}
    for estimator in dict.fromkeys(estimators):
        for algo, conf in zip(algos, conf_files, strict=True):
            for seed in seeds:
                spec = RunSpec(conf_file=conf, entry=args.env, algo=algo, seed=seed, log_folder=args.log_folder,
                               estimator=estimator, n_timesteps=args.n_timesteps, overrides=overrides,
                               tensorboard_log=args.tensorboard_log, checkpoint_freq=args.checkpoint_freq,
                               resume=args.resume, overwrite=args.overwrite, progress=args.progress,
                               log_every=max(0, args.log_every), verbose=args.verbose, device=args.device,
                               torch_threads=args.torch_threads, trust_file=args.trust_file)
                run_dir = spec.run_dir(spec.experiment())  # validates every config before the first run starts
                if run_dir in specs:
                    print(f"{PROG}: note: {algo} {estimator or 'default estimator'} seed {seed} is already "
                          f"listed ({run_dir}); it runs once", file=sys.stderr)
                    continue
                specs[run_dir] = spec
    return list(specs.values())


def cmd_train(args: argparse.Namespace) -> int:
    conf = args.conf_file or packaged_config(args.algo)
    run_all(_specs(args, [args.algo], [conf], [args.estimator]), args.jobs)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    confs = args.conf_file or [packaged_config(a) for a in args.algos]
    if len(confs) != len(args.algos):
        raise ConfigError(f"-conf got {len(confs)} files for {len(args.algos)} algorithms {args.algos}; give one "
                          "per algorithm, in the same order")
    run_all(_specs(args, args.algos, confs, args.estimators or [None]), args.jobs)
    from sb3_lapg.report import markdown_table, summarize
    from sb3_lapg.results import read_results

    print(markdown_table(summarize(read_results(args.log_folder, [entry_folder(args.env)]))), end="")
    return 0


def _check_summary_flags(args: argparse.Namespace) -> None:
    _check_flag("--last", args.last, 1)
    _check_flag("--window", args.window, 1)


def _read_runs(args: argparse.Namespace) -> list[Any]:
    from sb3_lapg.results import read_results

    runs = read_results(args.log_folder, args.env and [entry_folder(e) for e in args.env])
    if not runs:
        raise ConfigError(f"no runs found under '{args.log_folder}' (read: sb3-lapg runs */*/seed*/{CSV_NAME}, "
                          "CommunicationCallback CSVs, RL Zoo folders <algo>/<env>_<id>/ with evaluations.npz or "
                          "*.monitor.csv, torchrun's traffic.csv)")
    return runs


def cmd_report(args: argparse.Namespace) -> int:
    from sb3_lapg.report import markdown_table, summarize, write_curves_csv

    _check_summary_flags(args)

    runs = _read_runs(args)
    if not 0 < args.target <= 1:
        raise ConfigError(f"--target {short(args.target)} is invalid: it must lie in (0, 1]")
    table = markdown_table(summarize(runs, last=args.last, window=args.window, target_fraction=args.target),
                           target=args.target)
    if args.csv:
        print(f"wrote {write_curves_csv(args.csv, runs, args.window)}", file=sys.stderr)
    if args.output:
        with open(args.output, "w") as file:
            file.write(table)
        print(f"wrote {args.output}")
    else:
        print(table, end="")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from sb3_lapg.plotting import PlottingUnavailable, file_stem, plot_details, plot_entry
    from sb3_lapg.report import RANDOM_RETURNS, read_random_returns, write_curves_csv

    _check_summary_flags(args)

    runs = _read_runs(args)
    out = args.output or os.path.join(args.log_folder if os.path.isdir(args.log_folder)
                                      else os.path.dirname(args.log_folder) or ".", "figures")
    folder = args.log_folder if os.path.isdir(args.log_folder) else os.path.dirname(args.log_folder)
    baselines = read_random_returns(os.path.join(folder, RANDOM_RETURNS))
    for entry in sorted({r.entry for r in runs}):
        paths = [os.path.join(out, f"{file_stem(entry)}.{fmt}") for fmt in args.format]
        members = [r for r in runs if r.entry == entry]
        try:
            written = plot_entry(members, paths, window=args.window, random_return=baselines.get(entry))
            written += plot_details(members, out, args.format)  # upload rasters and the trigger, where recorded
        except PlottingUnavailable as error:
            raise ConfigError(str(error)) from None
        print("wrote " + ", ".join(written))
    if args.csv:
        print(f"wrote {write_curves_csv(args.csv, runs, args.window)}")
    return 0


COMMANDS = {"train": cmd_train, "compare": cmd_compare, "plot": cmd_plot, "report": cmd_report}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sb3-lapg`` console script; returns the exit status."""
    try:
        args = make_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except (ConfigError, ValueError) as error:  # ValueError: the algorithm's or the env's own argument checks
        return _fail(_one_line(error))
    except OSError as error:  # a missing, read-only or full folder, a file in the way: name the path
        return _fail(_os_error(error))
    except ImportError as error:  # an optional dependency (--progress needs tqdm and rich)
        return _fail(_one_line(error))
    except RunCrashed as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; continue with --resume", file=sys.stderr)
        return EXIT_INTERRUPTED


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _reason(error: BaseException) -> str:
    return (error.strerror if isinstance(error, OSError) else None) or _one_line(error)


def _os_error(error: OSError) -> str:
    if error.filename is None:
        return _one_line(error)
    return f"'{error.filename}': {error.strerror or _one_line(error)}"


def _one_line(error: BaseException) -> str:
    text = " ".join((str(error).strip() or type(error).__name__).split())
    return text if len(text) <= 500 else text[:497] + "..."


if __name__ == "__main__":
    sys.exit(main())

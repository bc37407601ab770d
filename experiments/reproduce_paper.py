"""Reproduce the LAPG paper's Figs. 3–6: four set-ups x {G(PO)MDP, REINFORCE} x {DistPG, LAPG} x 5 seeds.

Usage (from the repository root; resumable: finished runs are skipped, interrupted ones continue from their last
checkpoint)::

    python experiments/reproduce_paper.py                   # everything, 2 runs at a time
    python experiments/reproduce_paper.py --jobs 1 --seeds 0 1 --setups coopnav-multiagent-M2
    python experiments/reproduce_paper.py --smoke           # 2 iterations per run, to a temporary folder
    python experiments/reproduce_paper.py --critic --out docs/results/critic   # the paper's set-ups, local critics
    python experiments/reproduce_paper.py --out docs/results --paper-settings   # regenerate the committed results
    python experiments/reproduce_paper.py --out docs/results/reinforce-lr0.001 --estimators reinforce \
        --setups coopnav-parallel-M2 coopnav-parallel-M5 --learning-rate 0.001   # the REINFORCE side experiment

It trains into ``<out>/runs/<set-up>/<algo>-<estimator>/seed<k>/`` (models, checkpoints), copies each run's
``communication.csv`` and ``config.yml`` to ``<out>/csv/``, and writes ``<out>/random_returns.csv`` (the
uniform-random policy's return per set-up, in the same metric), ``<out>/table.md``, ``<out>/curves.csv`` (mean and
std curves vs iterations and uploads), ``<out>/per_learner_uploads.md`` and ``<out>/figures/<set-up>.{png,svg}``.
Default ``<out>`` is ``runs/reproduction`` (git-ignored), so that a run never overwrites the results committed
under ``docs/results``; pass ``--out docs/results`` to regenerate those on purpose.
"""

from __future__ import annotations

import argparse
import csv
import glob
import os
import shutil
import sys
import tempfile
import time

import numpy as np

from sb3_lapg.cli import RunSpec, entry_folder, run_all
from sb3_lapg.config import load_experiment
from sb3_lapg.plotting import plot_entry
from sb3_lapg.report import (
    RANDOM_RETURNS,
    find_runs,
    markdown_table,
    read_random_returns,
    summarize,
    write_curves_csv,
)
from sb3_lapg.resources import packaged_config

SETUPS = ("coopnav-parallel-M2", "coopnav-parallel-M5", "coopnav-multiagent-M2", "coopnav-multiagent-M5")
PAPER_SETUPS = ("coopnav-parallel-M2-paper", "coopnav-multiagent-M2-paper")
#: the paper's four set-ups as it states them, with local critics (issue 12): ``--critic``
CRITIC_SETUPS = ("coopnav-parallel-M2-critic", "coopnav-parallel-M5-critic", "coopnav-multiagent-M2-critic",
                 "coopnav-multiagent-M5-critic")
ESTIMATORS = ("gpomdp", "reinforce")
ALGOS = ("distpg", "lapg")
DEFAULT_OUT = os.path.join("runs", "reproduction")
TITLES = {
    "coopnav-parallel-M2": "Parallel RL, M = 2 (cf. Fig. 3)",
    "coopnav-parallel-M5": "Parallel RL, M = 5 (cf. Fig. 4)",
    "coopnav-multiagent-M2": "Multi-agent RL, M = 2 (cf. Fig. 5)",
    "coopnav-multiagent-M5": "Multi-agent RL, M = 5 (cf. Fig. 6)",
    "coopnav-parallel-M2-critic": "Parallel RL, M = 2, local critics (cf. Fig. 3)",
    "coopnav-parallel-M5-critic": "Parallel RL, M = 5, 5-agent worlds, local critics (cf. Fig. 4)",
    "coopnav-multiagent-M2-critic": "Multi-agent RL, M = 2, local critics (cf. Fig. 5)",
    "coopnav-multiagent-M5-critic": "Multi-agent RL, M = 5, N = 10, local critics (cf. Fig. 6)",
    "coopnav-parallel-M2-paper": "Parallel RL, M = 2, the paper's stepsize 0.01 without baseline",
    "coopnav-multiagent-M2-paper": "Multi-agent RL, M = 2, the paper's stepsize 0.01 without baseline",
}


def random_policy_return(entry: str, episodes_per_learner: int = 200, seed: int = 12345) -> float:
    """Mean over learners of the mean episode return of uniformly random actions, in the runs' metric (the
    learners' scaled rewards, undiscounted)."""
    experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
    env = experiment.make_env(seed)
    env.action_space.seed(seed)
    env.reset()
    totals = np.zeros(env.num_envs)
    returns: list[list[float]] = [[] for _ in range(env.num_envs)]
    while min(len(r) for r in returns) < episodes_per_learner:
        actions = np.stack([env.action_space.sample() for _ in range(env.num_envs)])
        _, rewards, dones, _ = env.step(actions)
        totals += rewards
        for i in np.flatnonzero(dones):
            returns[i].append(totals[i])
            totals[i] = 0.0
    env.close()
    return float(np.mean([np.mean(r) for r in returns]))


def write_random_returns(out: str, entries: list[str]) -> dict[str, float]:
    path = os.path.join(out, RANDOM_RETURNS)
    known = read_random_returns(path)
    for entry in entries:
        if entry not in known:
            known[entry] = random_policy_return(entry)
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(("entry", "random_return"))
        for entry in sorted(known):
            writer.writerow((entry, f"{known[entry]:.4f}"))
    return known


def per_learner_uploads(runs: str) -> str:
    """Markdown table: LAPG's uploads per learner (mean over seeds, as a fraction of the iterations)."""
    from sb3_lapg import LAPG

    lines = ["| set-up | estimator | seeds | upload fraction per learner m = 1..M (c_m decreasing) |",
             "|---|---|---:|---|"]
    for entry in sorted(os.listdir(runs)):
        for estimator in ESTIMATORS:
            paths = sorted(glob.glob(os.path.join(runs, entry, f"lapg-{estimator}", "seed*", "model.zip")))
            if not paths:
                continue
            fractions = []
            for path in paths:
                ledger = LAPG.load(path, device="cpu").communication
                fractions.append(ledger.uploads_per_learner / max(1, ledger.n_iterations))
            mean = np.mean(fractions, axis=0)
            lines.append(f"| {entry} | {estimator} | {len(paths)} | " + ", ".join(f"{f:.2f}" for f in mean) + " |")
    return "\n".join(lines) + "\n"


def export_csvs(runs: str, dest: str) -> str:
    """Copy every run's ``communication.csv`` and ``config.yml`` to ``dest`` (same layout, no models): the small,
    committed record of the runs (``runs/`` itself is git-ignored)."""
    for path in glob.glob(os.path.join(runs, "*", "*", "seed*", "communication.csv")):
        relative = os.path.relpath(os.path.dirname(path), runs)
        os.makedirs(os.path.join(dest, relative), exist_ok=True)
        for name in ("communication.csv", "config.yml"):
            source = os.path.join(os.path.dirname(path), name)
            if os.path.exists(source):
                shutil.copyfile(source, os.path.join(dest, relative, name))
    return dest


def make_specs(setups: list[str], seeds: list[int], runs: str, n_timesteps: int | None,
               estimators: list[str], overrides: dict | None = None) -> list[RunSpec]:
    """Seeds outermost, so that a run cut short still has every (set-up, estimator, algorithm) for the first seeds."""
    return [
        RunSpec(conf_file=packaged_config(algo), entry=entry, algo=algo, seed=seed, log_folder=runs,
                estimator=estimator, n_timesteps=n_timesteps, resume=True, checkpoint_freq=20,
                overrides=dict(overrides or {}))
        for seed in seeds for entry in setups for estimator in estimators for algo in ALGOS
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder (default {DEFAULT_OUT}; --out docs/results regenerates the committed one)")
    parser.add_argument("--setups", nargs="+", default=None, help="config entries to run (default: the four set-ups)")
    parser.add_argument("--critic", action="store_true",
                        help="the four set-ups as the paper states them, with local critics (the *-critic entries)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--estimators", nargs="+", default=list(ESTIMATORS), choices=ESTIMATORS)
    parser.add_argument("--paper-settings", action="store_true",
                        help="also run the paper's literal settings (*-paper entries, G(PO)MDP, seeds 0 and 1)")
    parser.add_argument("--learning-rate", type=float, default=None,
                        help="override every entry's stepsize (e.g. the REINFORCE side experiment, with --out)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    parser.add_argument("--smoke", action="store_true", help="2 iterations per run into a temporary folder")
    parser.add_argument("--no-train", action="store_true", help="only redo the table and figures")
    args = parser.parse_args(argv)
    if args.setups is None:
        args.setups = list(CRITIC_SETUPS if args.critic else SETUPS)

    out = tempfile.mkdtemp(prefix="lapg-smoke-") if args.smoke else args.out
    runs = os.path.join(out, "runs")
    os.makedirs(runs, exist_ok=True)
    start = time.time()
    entries = list(args.setups) + (list(PAPER_SETUPS) if args.paper_settings else [])
    baselines = write_random_returns(out, entries)
    print("uniform-random policy return: " + ", ".join(f"{k} {v:.2f}" for k, v in baselines.items()), flush=True)
    if not args.no_train:
        specs = []
        for entry in args.setups:
            experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
            n_timesteps = None
            if args.smoke:
                n_timesteps = 2 * experiment.n_steps * experiment.make_env(0).num_envs
            overrides = {} if args.learning_rate is None else {"learning_rate": args.learning_rate}
            specs += make_specs([entry], args.seeds, runs, n_timesteps, args.estimators, overrides)
        specs.sort(key=lambda s: args.seeds.index(s.seed))
        if args.paper_settings:
            specs += make_specs(list(PAPER_SETUPS), args.seeds[:2], runs, None, ["gpomdp"])
        run_all(specs, args.jobs)
    csv_dir = export_csvs(runs, os.path.join(out, "csv"))
    found = find_runs(csv_dir)
    table = markdown_table(summarize(found))
    with open(os.path.join(out, "table.md"), "w") as file:
        file.write(table)
    write_curves_csv(os.path.join(out, "curves.csv"), found)
    print(table)
    learners = per_learner_uploads(runs)
    with open(os.path.join(out, "per_learner_uploads.md"), "w") as file:
        file.write(learners)
    print(learners)
    for entry in sorted({r.entry for r in found}):
        paths = [os.path.join(out, "figures", f"{entry_folder(entry)}.{fmt}") for fmt in ("png", "svg")]
        title = TITLES.get(entry, entry) + (f", stepsize {args.learning_rate:g}" if args.learning_rate else "")
        plot_entry([r for r in found if r.entry == entry], paths, title=title, random_return=baselines.get(entry))
    print(f"done in {time.time() - start:.0f} s; results under {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

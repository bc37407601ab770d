"""Benchmark (issue 12): the package's defaults against A2C's, on standard tasks, in one run.

Each algorithm is built with NOTHING set but the env id and the seed —

    A2C("MlpPolicy", env_id, seed=s)     LAPG("MlpPolicy", env_id, seed=s)     DistPG("MlpPolicy", env_id, seed=s)

— trained for the same number of env steps, then evaluated by SB3's ``evaluate_policy`` (deterministic actions,
``--eval-episodes`` episodes on a fresh env). A task's score range is [random policy, best score]
(:data:`SCORE_RANGES`); the check asks LAPG's mean to be at least A2C's minus 10 % of that range.

    python benchmarks/bench_defaults.py [--seeds 0 1 2] [--jobs 2] [--tasks CartPole-v1 ...] [--out results.csv]

``--algos lapg --lapg innovation:same_sample ...`` re-runs LAPG alone with some arguments set (a candidate default,
read like ``-params``, never evaluated); the other rows are then kept from ``--out``. ``--critic KEY:VALUE ...``
sets ``critic_kwargs`` of both LAPG and DistPG (a candidate critic default, e.g. ``--critic n_epochs:3``).
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import time
import warnings

import numpy as np

#: steps per run, and [uniform-random policy, best attainable] scores (random: mean of 100 episodes, measured)
BUDGETS = {"CartPole-v1": 100_000, "Acrobot-v1": 100_000, "Pendulum-v1": 200_000}
SCORE_RANGES = {"CartPole-v1": (22.0, 500.0), "Acrobot-v1": (-500.0, -60.0), "Pendulum-v1": (-1230.0, -150.0)}
ALGOS = ("a2c", "lapg", "distpg")


def one_run(args: tuple[str, str, int, int, dict]) -> dict:
    task, algo, seed, eval_episodes, lapg_kwargs = args
    import gymnasium as gym
    import torch as th
    from stable_baselines3 import A2C
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_lapg import LAPG, DistPG

    th.set_num_threads(1)
    warnings.filterwarnings("ignore")
    cls = {"a2c": A2C, "lapg": LAPG, "distpg": DistPG}[algo]
    start = time.perf_counter()
    kwargs = {k: v for k, v in lapg_kwargs.items() if algo == "lapg" or k == "critic_kwargs"}
    model = cls("MlpPolicy", task, seed=seed, **(kwargs if algo != "a2c" else {})).learn(BUDGETS[task])
    seconds = time.perf_counter() - start
    eval_env = Monitor(gym.make(task))
    eval_env.reset(seed=10_000 + seed)
    score, _ = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
    train = float(np.mean([e["r"] for e in model.ep_info_buffer])) if model.ep_info_buffer else float("nan")
    comm = getattr(model, "communication", None)
    return {"task": task, "algo": algo, "seed": seed, "eval": float(score), "train_last100": train,
            "seconds": seconds, "uploads": comm.total_uploads if comm is not None else "",
            "upload_fraction": comm.upload_fraction if comm is not None else ""}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(BUDGETS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=None, help="also write every run's row to this CSV")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS),
                        help="run only these; the rows of the others are kept from --out")
    parser.add_argument("--lapg", nargs="*", default=[], metavar="KEY:VALUE",
                        help="LAPG arguments for a candidate default, e.g. innovation:same_sample")
    parser.add_argument("--critic", nargs="*", default=[], metavar="KEY:VALUE",
                        help="critic_kwargs of LAPG and DistPG for a candidate default, e.g. n_epochs:3")
    args = parser.parse_args()
    from sb3_lapg.config import check_hyperparam, parse_override

    lapg_kwargs = dict(parse_override(item, "--lapg") for item in args.lapg)
    if args.critic:
        lapg_kwargs["critic_kwargs"] = dict(parse_override(item, "--critic") for item in args.critic)
    for key, value in lapg_kwargs.items():
        check_hyperparam(key, value)
    jobs = [(t, a, s, args.eval_episodes, lapg_kwargs) for s in args.seeds for t in args.tasks for a in args.algos]
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        rows = []
        for row in pool.imap_unordered(one_run, jobs):  # each row as it ends, so a cut run keeps what it made
            print(row, flush=True)
            rows.append(row)
    if args.out and os.path.exists(args.out):  # every row not re-run now is kept (other algos, tasks or seeds)
        with open(args.out, newline="") as file:
            for r in csv.DictReader(file):
                if not (r["algo"] in args.algos and r["task"] in args.tasks and int(r["seed"]) in args.seeds):
                    rows.append({**r, "seed": int(r["seed"]), "eval": float(r["eval"]),
                                 "seconds": float(r["seconds"]),
                                 "upload_fraction": float(r["upload_fraction"]) if r["upload_fraction"] else ""})
    if args.out:
        with open(args.out, "w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(sorted(rows, key=lambda r: (r["task"], r["algo"], r["seed"])))
    print(f"seeds {args.seeds}; evaluation: {args.eval_episodes} deterministic episodes; mean ± std over seeds")
    print("| task | steps | A2C | LAPG | DistPG | LAPG − A2C | 10 % of range | LAPG ≥ A2C − 10 % | LAPG uploads / PG's "
          "| s per run A2C / LAPG / DistPG |")
    print("|---|---:|---:|---:|---:|---:|---:|---|---:|---:|")
    for task in args.tasks:
        by = {a: [r for r in rows if r["task"] == task and r["algo"] == a and r["seed"] in args.seeds] for a in ALGOS}
        score = {a: np.array([r["eval"] for r in by[a]]) for a in ALGOS}
        low, high = SCORE_RANGES[task]
        tenth = 0.1 * (high - low)
        gap = score["lapg"].mean() - score["a2c"].mean()
        ratio = np.mean([r["upload_fraction"] for r in by["lapg"]])
        secs = " / ".join(f"{np.mean([r['seconds'] for r in by[a]]):.0f}" for a in ALGOS)
        cells = " | ".join(f"{score[a].mean():.1f} ± {score[a].std():.1f}" for a in ALGOS)
        print(f"| {task} | {BUDGETS[task]:,} | {cells} | {gap:+.1f} | {tenth:.1f} | "
              f"{'yes' if gap >= -tenth else 'NO'} | {ratio:.2f} | {secs} |", flush=True)


if __name__ == "__main__":
    main()

"""Benchmark (issue 12): does PG learn at N = 10 with the best state baseline there is?

Trains DistPG on a ``coopnav-*-critic`` entry with the exact value function V^π_m(s_τ, τ) as the baseline,
estimated at every iteration by C fresh continuations of the current policy from every visited state
(:class:`bench_gradient_snr.OracleValues`; unbiased). No fitted critic can beat it, so where PG does not learn with
it, no state-baseline critic will make it learn in the same number of iterations. The continuations are extra
samples that a learner does not have: this is a bound, not an algorithm. ``--baselines critic`` runs the entry's
own fitted critic on the same seeds for comparison.

    python benchmarks/bench_oracle_training.py --entry coopnav-parallel-M5-critic --seeds 0 1 --iterations 200
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from bench_gradient_snr import OracleValues

from sb3_lapg.config import load_experiment
from sb3_lapg.resources import packaged_config


def train(entry: str, baseline: str, seed: int, iterations: int, continuations: int) -> np.ndarray:
    """The per-iteration mean (scaled) return of one DistPG run."""
    experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
    env = experiment.make_env(seed)
    model = experiment.make_model(env, seed=seed, device="cpu", baseline="critic")
    if baseline == "oracle":
        model.critics = OracleValues(model, env, continuations)
    model.learn(iterations * model.n_steps * env.num_envs)
    return np.asarray(model.communication.mean_returns[:iterations], dtype=np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--entry", default="coopnav-parallel-M5-critic")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--continuations", type=int, default=16, metavar="C")
    parser.add_argument("--baselines", nargs="+", default=["oracle"], choices=["oracle", "critic"])
    parser.add_argument("--window", type=int, default=10, help="iterations averaged at the start and the end")
    args = parser.parse_args()
    th.set_num_threads(1)
    print("| entry | baseline | seed | first iterations | last iterations | K | seconds |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for baseline in args.baselines:
        finals = []
        for seed in args.seeds:
            start = time.time()
            returns = train(args.entry, baseline, seed, args.iterations, args.continuations)
            w = args.window
            finals.append(returns[-w:].mean())
            print(f"| {args.entry} | {baseline} | {seed} | {returns[:w].mean():.2f} | {finals[-1]:.2f} "
                  f"| {len(returns)} | {time.time() - start:.0f} |", flush=True)
        print(f"<!-- {baseline}: final {np.mean(finals):.2f} +- {np.std(finals, ddof=1) if len(finals) > 1 else 0:.2f}"
              f" over seeds {args.seeds} -->", flush=True)


if __name__ == "__main__":
    main()

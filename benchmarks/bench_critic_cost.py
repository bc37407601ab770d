"""Benchmark (issue 12): per-iteration cost of the local critics, ``baseline="critic"`` vs ``baseline=False``.

The same entry, the same seed, the other baseline; iterations are timed by ``learn`` after a warm-up, alternating
the two, best of ``--repeats``. The critics' work per iteration: one forward pass of the M stacked V_m over the
rollout (before the gradient) and ``n_epochs`` full-batch Adam steps (after it).

    python benchmarks/bench_critic_cost.py [--entries ...] [--iterations 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import torch as th

from sb3_lapg.config import load_experiment
from sb3_lapg.resources import packaged_config

ENTRIES = ("coopnav-parallel-M2-critic", "coopnav-parallel-M5-critic", "coopnav-multiagent-M2-critic",
           "coopnav-multiagent-M5-critic", "CartPole-v1")


def seconds_per_iteration(entry: str, baseline: bool | str, iterations: int) -> float:
    experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
    env = experiment.make_env(0)
    model = experiment.make_model(env, seed=0, device="cpu", baseline=baseline)
    per_iteration = model.n_steps * env.num_envs
    model.learn(2 * per_iteration)  # warm-up
    start = time.perf_counter()
    model.learn(iterations * per_iteration, reset_num_timesteps=False)
    return (time.perf_counter() - start) / iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--entries", nargs="+", default=list(ENTRIES))
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"DistPG, {args.iterations} iterations per measurement, best of {args.repeats}, 1 torch thread")
    print("| entry | s/iteration, no baseline | s/iteration, critic | ratio |")
    print("|---|---:|---:|---:|")
    for entry in args.entries:
        best = {False: float("inf"), "critic": float("inf")}
        for _ in range(args.repeats):
            for baseline in best:
                best[baseline] = min(best[baseline], seconds_per_iteration(entry, baseline, args.iterations))
        print(f"| {entry} | {best[False] * 1e3:.1f} ms | {best['critic'] * 1e3:.1f} ms | "
              f"{best['critic'] / best[False]:.2f}x |", flush=True)


if __name__ == "__main__":
    main()

"""Benchmark (issue 2, item 9c): LAPG vs DistPG on CartPole-v1 with M = 5 heterogeneous learners, several seeds.

Learner m sees CartPole's reward times c_m = (1, 0.5, 0.25, 0.1, 0.05); episodes are cut at T steps and each learner
collects N episodes per iteration (n_steps = N·T). Prints, per method, the final return (mean over the last 5
iterations of the mean over learners of the UNSCALED episode return, averaged over seeds ± std), total uploads and
the upload ratio to DistPG. Writes per-iteration CSVs under ``--out``.

    python benchmarks/bench_cartpole_lapg.py [--seeds 5] [--iterations 25] [--methods ...] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch as th

from sb3_lapg import LAPG, DistPG
from sb3_lapg.callbacks import CommunicationCallback
from sb3_lapg.wrappers import make_learner_vec_env

SCALES = (1.0, 0.5, 0.25, 0.1, 0.05)
# id: (description, class, extra arguments)
METHODS = {
    "distpg": ("DistPG", DistPG, {}),
    "lapg": ("LAPG, the paper's rule (sigma2=0, xi=1/D, D=10)", LAPG, {}),
    "lapg-literal": ("LAPG paper-literal (sigma2='batch', c=6)", LAPG, dict(sigma2="batch")),
    "lapg-batch-c1": ("LAPG sigma2='batch', c=1", LAPG, dict(sigma2="batch", sigma2_coef=1.0)),
}
DEFAULT_METHODS = ("distpg", "lapg", "lapg-literal")


def run(cls, kwargs, seed: int, args, csv_path: str) -> dict:
    env = make_learner_vec_env("CartPole-v1", len(SCALES), reward_scales=SCALES, seed=seed,
                               env_kwargs=dict(max_episode_steps=args.horizon))
    # the paper's optimizer, movement term and rule, as when these figures were taken (the package defaults differ)
    paper = dict(movement="step", innovation="stale", upload="fresh") if cls is LAPG else {}
    model = cls("MlpPolicy", env, n_steps=args.episodes * args.horizon, learning_rate=args.learning_rate,
                baseline=bool(not args.no_baseline), estimator=args.estimator, seed=seed,
                policy_kwargs=dict(net_arch=[32, 32], optimizer_class=th.optim.SGD,
                                   optimizer_kwargs=dict(momentum=0.6)), **paper, **kwargs)
    model.learn(args.iterations * model.n_steps * len(SCALES), callback=CommunicationCallback(csv_path=csv_path))
    # unscaled return: each learner's mean return divided by its c_m, averaged over learners
    unscaled = [info["r"] for info in model.ep_info_buffer]
    ledger = model.communication
    return {
        "final_return": float(np.mean(unscaled[-25:])),
        "scaled_curve": ledger.mean_returns,
        "uploads": ledger.total_uploads,
        "uploads_per_learner": ledger.uploads_per_learner.tolist(),
        "uploads_per_iteration": ledger.uploads_per_iteration.tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=25)
    parser.add_argument("--horizon", type=int, default=100, help="T, the episode time limit")
    parser.add_argument("--episodes", type=int, default=10, help="N, episodes per learner per iteration")
    parser.add_argument("--learning-rate", type=float, default=2.5e-3)
    parser.add_argument("--estimator", default="gpomdp", choices=("gpomdp", "reinforce"))
    parser.add_argument("--no-baseline", action="store_true", help="the paper's estimator, no baseline")
    parser.add_argument("--methods", nargs="*", default=DEFAULT_METHODS, choices=tuple(METHODS),
                        help=f"methods to run (default: {' '.join(DEFAULT_METHODS)})")
    parser.add_argument("--out", default="runs/bench_cartpole_lapg")
    parser.add_argument("--quick", action="store_true", help="2 seeds, 8 iterations")
    parser.add_argument("--torch-threads", type=int, default=1, help="small MLPs run fastest on one thread")
    args = parser.parse_args()
    th.set_num_threads(args.torch_threads)
    if args.quick:
        args.seeds, args.iterations = 2, 8
    os.makedirs(args.out, exist_ok=True)
    results: dict[str, list[dict]] = {}
    start = time.perf_counter()
    for method in args.methods:
        name, cls, kwargs = METHODS[method]
        for seed in range(args.seeds):
            csv_path = os.path.join(args.out, f"{method}_seed{seed}.csv")
            if os.path.exists(csv_path):
                os.remove(csv_path)
            results.setdefault(name, []).append(run(cls, kwargs, seed, args, csv_path))
            print(f"  {name} seed {seed}: return {results[name][-1]['final_return']:.1f}, "
                  f"uploads {results[name][-1]['uploads']}", flush=True)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump({"args": vars(args), "results": results}, f)
    pg_uploads = np.mean([r["uploads"] for r in results.get("DistPG", [])]) if "DistPG" in results else np.nan
    print(f"\nCartPole-v1, M={len(SCALES)}, c_m={SCALES}, T={args.horizon}, N={args.episodes}, "
          f"lr={args.learning_rate}, {args.estimator}, baseline={not args.no_baseline}, {args.iterations} iterations, "
          f"{args.seeds} seeds, {time.perf_counter() - start:.0f} s")
    print("| method | final return (unscaled, mean ± std) | total uploads | upload ratio to DistPG |")
    print("|---|---|---|---|")
    for name, runs in results.items():
        ret = np.array([r["final_return"] for r in runs])
        uploads = np.array([r["uploads"] for r in runs])
        print(f"| {name} | {ret.mean():.1f} ± {ret.std():.1f} | {uploads.mean():.1f} | "
              f"{uploads.mean() / pg_uploads:.2f} |")
    # learning curves per iteration: the learners' scaled returns over mean(c_m), i.e. a c-weighted episode length
    marks = sorted({1, *range(5, args.iterations + 1, 5)})
    print("\nReturn per iteration (mean over seeds of Σ_m c_m·return_m / Σ_m c_m; max T):")
    print("| method | " + " | ".join(f"k={k}" for k in marks) + " | first k with ≥ 0.9 T | uploads until then "
          "(per seed, mean) |")
    print("|---|" + "---|" * (len(marks) + 2))
    for name, runs in results.items():
        curves = np.array([r["scaled_curve"] for r in runs]) / np.mean(SCALES)
        mean_curve = curves.mean(axis=0)
        reached = np.flatnonzero(mean_curve >= 0.9 * args.horizon)
        first = str(reached[0] + 1) if len(reached) else "never"
        per_seed = []  # each seed's uploads up to its own first iteration at ≥ 0.9 T (seeds that never get there: -)
        for run_, curve in zip(runs, curves, strict=True):
            hit = np.flatnonzero(curve >= 0.9 * args.horizon)
            per_seed.append(int(np.sum(run_["uploads_per_iteration"][: hit[0] + 1])) if len(hit) else None)
        reached_seeds = [u for u in per_seed if u is not None]
        cost = f"{np.mean(reached_seeds):.1f} ({len(reached_seeds)}/{len(runs)} seeds)" if reached_seeds else "-"
        print(f"| {name} | " + " | ".join(f"{mean_curve[k - 1]:.1f}" for k in marks) + f" | {first} | {cost} |")


if __name__ == "__main__":
    main()

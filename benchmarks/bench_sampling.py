"""Benchmark (issue 25): the cost of whole episodes (``n_episodes="auto"``, the default) against a fixed ``n_steps``
(``n_episodes=None``, the cut trailing episode dropped), measured alternately in one run.

Both variants are the package defaults otherwise (``LAPG("MlpPolicy", env_id)``: 5 learners, ``n_steps=500``, the
critic baseline), trained from the same seed for the same number of env steps. Reported per variant, median over
``--repeats`` alternated runs:

- seconds per 1,000 env steps of ``learn()`` (what the budget ``total_timesteps`` counts, as in SB3);
- the share of env steps that enter a gradient (the rest: the cut episode a fixed ``n_steps`` drops, or the steps a
  sub-env takes after its N-th episode while the others finish theirs);
- seconds per 1,000 steps that enter a gradient;

and the ratios whole episodes / fixed ``n_steps``.

    python benchmarks/bench_sampling.py [--env CartPole-v1] [--steps 20000] [--repeats 3]

``--per-iteration`` instead runs the default sampling once and prints, per iteration, each learner's N_m (fixed
before the round), the steps of its N_m episodes S_m and the share of the lockstep's steps spent waiting for the
slowest learner, 1 − Σ_m S_m / (M max_m S_m) (deterministic given the seed: no timing).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_lapg import LAPG
from sb3_lapg.common.estimators import episode_ids


class CountKept(BaseCallback):
    """Counts the env steps of each rollout that enter the gradient (steps of kept episodes)."""

    def __init__(self) -> None:
        super().__init__()
        self.kept = 0
        self.taken = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.model.rollout_last_dones)
        self.kept += int((ids >= 0).sum())
        self.taken += int(ids.size)


class CountWaiting(BaseCallback):
    """Per iteration: every sub-env's N_m, its kept steps S_m, and the lockstep's length max_m S_m (or more)."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, np.ndarray, np.ndarray]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        self.targets = self.model.episode_targets(self.model.env.num_envs)

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.model.rollout_last_dones)
        self.rows.append((ids.shape[0], (ids >= 0).sum(axis=0), np.asarray(self.targets).copy()))


def per_iteration(env_id: str, steps: int, seed: int) -> None:
    model = LAPG("MlpPolicy", env_id, seed=seed)
    counter = CountWaiting()
    model.learn(steps, callback=counter)
    print(f"LAPG defaults on {env_id}, seed {seed}, {steps:,} env steps: per iteration, N_m and S_m per learner")
    print("| iteration | lockstep steps | N_m | S_m | waiting |")
    print("|---:|---:|---|---|---:|")
    waits = []
    for k, (length, kept, targets) in enumerate(counter.rows, start=1):
        wait = 1.0 - kept.sum() / (len(kept) * length)
        waits.append(wait)
        print(f"| {k} | {length} | {' '.join(map(str, targets))} | {' '.join(map(str, kept))} | {wait:.0%} |")
    taken = sum(length * len(kept) for length, kept, _ in counter.rows)
    print(f"steps in the gradient: {sum(int(kept.sum()) for _, kept, _ in counter.rows) / taken:.1%}; waiting per "
          f"iteration: median {np.median(waits):.0%}, from {min(waits):.0%} to {max(waits):.0%}")


def one_run(env_id: str, n_episodes: str | None, steps: int, seed: int) -> dict[str, float]:
    model = LAPG("MlpPolicy", env_id, seed=seed, n_episodes=n_episodes)
    counter = CountKept()
    start = time.perf_counter()
    model.learn(steps, callback=counter)
    seconds = time.perf_counter() - start
    return {"s_per_1k": 1e3 * seconds / model.num_timesteps, "kept": counter.kept / max(counter.taken, 1),
            "s_per_1k_kept": 1e3 * seconds / max(counter.kept, 1), "iterations": model.communication.n_iterations}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--per-iteration", action="store_true",
                        help="one run of the default sampling: N_m, S_m and the waiting share per iteration")
    args = parser.parse_args()
    th.set_num_threads(1)
    warnings.filterwarnings("ignore")
    if args.per_iteration:
        per_iteration(args.env, args.steps, args.seed)
        return
    variants = {"whole episodes (auto)": "auto", "fixed n_steps (None)": None}
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
    for repeat in range(args.repeats):
        order = list(variants) if repeat % 2 == 0 else list(variants)[::-1]  # alternate which goes first
        for name in order:
            runs[name].append(one_run(args.env, variants[name], args.steps, args.seed))
    med = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()}
    print(f"LAPG defaults on {args.env}, {args.steps:,} env steps per run, median of {args.repeats} alternated runs, "
          "1 torch thread")
    print("| sampling | s / 1k env steps | share of steps in the gradient | s / 1k gradient steps | iterations |")
    print("|---|---:|---:|---:|---:|")
    for name, m in med.items():
        print(f"| {name} | {m['s_per_1k']:.3f} | {m['kept']:.1%} | {m['s_per_1k_kept']:.3f} | "
              f"{m['iterations']:.0f} |")
    whole, fixed = med["whole episodes (auto)"], med["fixed n_steps (None)"]
    ratio = [a["s_per_1k"] / b["s_per_1k"] for a, b in zip(runs["whole episodes (auto)"], runs["fixed n_steps (None)"],
                                                            strict=True)]
    print(f"ratio whole / fixed, per env step: {whole['s_per_1k'] / fixed['s_per_1k']:.3f}x (per repeat: "
          f"{', '.join(f'{r:.3f}' for r in ratio)}); per gradient step: "
          f"{whole['s_per_1k_kept'] / fixed['s_per_1k_kept']:.3f}x; spread of the per-repeat ratios "
          f"{np.std(ratio):.3f}")


if __name__ == "__main__":
    main()

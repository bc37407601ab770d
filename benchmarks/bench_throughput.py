"""Benchmark (issue 2, item 9b): training env-steps/s of DistPG and LAPG vs SB3's A2C, same run.

Same policy network (SB3's default 64-64 actor and critic), n_envs and n_steps, on CartPole-v1, each algorithm
trained for the same number of steps in this process, alternating, best of ``--repeats``.

    python benchmarks/bench_throughput.py [--quick]
"""

from __future__ import annotations

import argparse
import time

from stable_baselines3 import A2C
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG


def steps_per_second(make_model, total: int) -> float:
    model = make_model()
    model.learn(total // 10)  # warm-up: first iteration, allocation
    start = time.perf_counter()
    model.learn(total, reset_num_timesteps=False)
    return total / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--n-envs", type=int, default=5)
    parser.add_argument("--n-steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    total = 20_000 if args.quick else 100_000
    common = dict(n_steps=args.n_steps, seed=0, policy_kwargs=dict(net_arch=[64, 64]))

    def env():
        return make_vec_env("CartPole-v1", n_envs=args.n_envs, seed=0)

    makers = {
        "A2C": lambda: A2C("MlpPolicy", env(), **common),
        "DistPG": lambda: DistPG("MlpPolicy", env(), learning_rate=1e-3, **common),
        "LAPG": lambda: LAPG("MlpPolicy", env(), learning_rate=1e-3, **common),
        "LAPG sigma2=batch": lambda: LAPG("MlpPolicy", env(), learning_rate=1e-3, sigma2="batch", **common),
    }
    best = {name: 0.0 for name in makers}
    for _ in range(1 if args.quick else args.repeats):
        for name, make in makers.items():
            best[name] = max(best[name], steps_per_second(make, total))
    print(f"CartPole-v1, n_envs={args.n_envs}, n_steps={args.n_steps}, {total} steps per measurement")
    print(f"{'algorithm':<20} {'env-steps/s':>12} {'ratio to A2C':>13}")
    for name, value in best.items():
        print(f"{name:<20} {value:>12.0f} {value / best['A2C']:>12.2f}x")


if __name__ == "__main__":
    main()

"""Throughput of the vectorised Cooperative Navigation against mpe2's simple_spread_v3.

For every N in {2, 5} and B in {1, 64} copies, random actions, auto-reset at the end of each 25-step episode:

- ``mpe2 parallel_env``: B separate ``simple_spread_v3.parallel_env`` stepped in a Python loop;
- ``ours parallel_env``: B separate ``cooperative_navigation_v0.parallel_env`` in the same loop (same API);
- ``ours vec_env``: one ``cooperative_navigation_v0.vec_env(n_envs=B)`` (joint actions, one SB3 step);
- ``ours agent_vec_env``: one ``cooperative_navigation_v0.agent_vec_env(n_copies=B)`` (one sub-env per agent).

An env-step is one world advancing one step; agent-steps = env-steps x N. Ratios are against mpe2 at the same
(N, B), measured in the same run. Usage::

    python benchmarks/bench_env.py            # about 2 s per cell
    python benchmarks/bench_env.py --quick    # about 0.3 s per cell
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from collections.abc import Callable

import numpy as np

from sb3_lapg.envs import cooperative_navigation_v0

MAX_CYCLES = 25
POOL = 200  # pre-drawn random action steps, cycled through, so drawing them is not timed


def _time(step: Callable[[int], None], min_seconds: float) -> float:
    """Steps per second of ``step(t)``, after a short warm-up, timed for at least ``min_seconds``."""
    for t in range(MAX_CYCLES):
        step(t)
    n, start = 0, time.perf_counter()
    while True:
        for _ in range(MAX_CYCLES):
            step(n)
            n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return n / elapsed


def bench_parallel_loop(make: Callable[[], object], n: int, b: int, min_seconds: float, rng: np.random.Generator):
    """B separate ParallelEnvs stepped in a loop; returns env-steps per second."""
    envs = [make() for _ in range(b)]
    for c, env in enumerate(envs):
        env.reset(seed=c)
    agents = envs[0].possible_agents
    pool = [
        [{a: int(x) for a, x in zip(agents, row, strict=True)} for row in rng.integers(0, 5, (b, n))]
        for _ in range(POOL)
    ]

    def step(t: int) -> None:
        acts = pool[t % POOL]
        for c, env in enumerate(envs):
            if not env.agents:
                env.reset()
            env.step(acts[c])

    return _time(step, min_seconds) * b


def bench_vec(venv, b: int, min_seconds: float, rng: np.random.Generator) -> float:
    """One vectorised VecEnv; returns env-steps per second (``b`` worlds per VecEnv step)."""
    venv.seed(0)
    venv.reset()
    pool = rng.integers(0, 5, (POOL, venv.num_envs, *venv.action_space.shape))

    def step(t: int) -> None:
        venv.step(pool[t % POOL])

    return _time(step, min_seconds) * b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="time each cell for about 0.3 s instead of 2 s")
    parser.add_argument("--seconds", type=float, default=None, help="minimum timing per cell (overrides --quick)")
    args = parser.parse_args()
    min_seconds = args.seconds if args.seconds is not None else (0.3 if args.quick else 2.0)
    if min_seconds <= 0:
        parser.error(f"--seconds must be > 0, got {min_seconds}")

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    from mpe2 import simple_spread_v3  # test/benchmark-only dependency

    rng = np.random.default_rng(0)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()},"
        f" numpy {np.__version__}; {min_seconds:g} s per cell, random actions, max_cycles={MAX_CYCLES}"
    )
    print()
    print("| N | B | implementation | env-steps/s | agent-steps/s | vs mpe2 |")
    print("|---|---|---|---:|---:|---:|")
    for n in (2, 5):
        for b in (1, 64):
            rows = []
            ref = bench_parallel_loop(lambda n=n: simple_spread_v3.parallel_env(N=n), n, b, min_seconds, rng)
            rows.append(("mpe2 parallel_env (loop)", ref))
            rows.append(
                (
                    "ours parallel_env (loop)",
                    bench_parallel_loop(
                        lambda n=n: cooperative_navigation_v0.parallel_env(N=n, reward="simple_spread"),
                        n,
                        b,
                        min_seconds,
                        rng,
                    ),
                )
            )
            venv = cooperative_navigation_v0.vec_env(n_envs=b, N=n, reward="simple_spread")
            rows.append(("ours vec_env", bench_vec(venv, b, min_seconds, rng)))
            avenv = cooperative_navigation_v0.agent_vec_env(n_copies=b, N=n, reward="simple_spread")
            rows.append(("ours agent_vec_env", bench_vec(avenv, b, min_seconds, rng)))
            for name, rate in rows:
                print(f"| {n} | {b} | {name} | {rate:,.0f} | {rate * n:,.0f} | {rate / ref:.1f}x |", flush=True)


if __name__ == "__main__":
    main()

"""Throughput of the vectorised Cooperative Navigation against mpe2's simple_spread (v4 on mpe2 1.2, v3 on 1.1).

For every N in {2, 5} and B in {1, 64} copies, random discrete actions, a reset at the end of each 25-step episode:

- ``mpe2 parallel_env``: B separate ``simple_spread.parallel_env`` stepped in a Python loop (the reference);
- ``ours parallel_env``: B separate ``cooperative_navigation_v0.parallel_env`` in the same loop (same API);
- ``ours vec_env``: one ``cooperative_navigation_v0.vec_env(n_envs=B)`` (joint actions, one SB3 step);
- ``ours agent_vec_env``: one ``cooperative_navigation_v0.agent_vec_env(n_copies=B)`` (one sub-env per agent);
- with B = 1 also the AEC envs, ``mpe2 env`` (the reference of its row) and ``ours env``, one agent per call
  (``last()``, then ``step()``, as PettingZoo's ``performance_benchmark`` does).

An env-step is one world advancing one step; agent-steps = env-steps x N. The implementations of a cell are timed
in turn, ``--rounds`` times, and each rate is the median over the rounds, so that a change of machine load hits all
of them alike; ratios are against the reference of the same cell. Usage::

    python benchmarks/bench_env.py            # about 1 s per implementation and round
    python benchmarks/bench_env.py --quick    # about 0.3 s
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import platform
import statistics
import time
import warnings
from collections.abc import Callable

import numpy as np

from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.envs.cooperative_navigation.mpe2_reference import mpe2_simple_spread

MAX_CYCLES = 25
POOL = 200  # pre-drawn random action steps, cycled through, so drawing them is not timed


def _time(step: Callable[[int], None], min_seconds: float) -> float:
    """Calls per second of ``step(t)``, after a short warm-up, timed for at least ``min_seconds``."""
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


def parallel_loop(make: Callable[[], object], n: int, b: int, rng: np.random.Generator) -> Callable[[float], float]:
    """B separate ParallelEnvs stepped in a loop; the returned timer gives env-steps per second."""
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

    return lambda min_seconds: _time(step, min_seconds) * b


def aec_env(make: Callable[[], object], n: int, rng: np.random.Generator) -> Callable[[float], float]:
    """One AEC env, every agent in turn (``last()`` then ``step()``); the timer gives env-steps (cycles) per second."""
    env = make()
    env.reset(seed=0)
    pool = rng.integers(0, 5, (POOL, n)).tolist()

    def cycle(t: int) -> None:
        for i in range(n):
            _, _, terminated, truncated, _ = env.last()
            env.step(None if terminated or truncated else pool[t % POOL][i])
        if not env.agents:
            env.reset()

    return lambda min_seconds: _time(cycle, min_seconds)


def vec(venv, b: int, rng: np.random.Generator) -> Callable[[float], float]:
    """One vectorised VecEnv; the timer gives env-steps per second (``b`` worlds per VecEnv step)."""
    venv.seed(0)
    venv.reset()
    pool = rng.integers(0, 5, (POOL, venv.num_envs, *venv.action_space.shape))

    def step(t: int) -> None:
        venv.step(pool[t % POOL])

    return lambda min_seconds: _time(step, min_seconds) * b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="time each run for about 0.3 s instead of 1 s")
    parser.add_argument("--seconds", type=float, default=None, help="minimum time of each run (overrides --quick)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per cell; the median is reported")
    args = parser.parse_args()
    min_seconds = args.seconds if args.seconds is not None else (0.3 if args.quick else 1.0)
    if min_seconds <= 0:
        parser.error(f"--seconds must be > 0, got {min_seconds}")
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    simple_spread = mpe2_simple_spread()  # v4 (mpe2 1.2) or v3 (mpe2 1.1); a test/benchmark-only dependency

    rng = np.random.default_rng(0)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()},"
        f" numpy {np.__version__}, mpe2 {importlib.metadata.version('mpe2')} ({simple_spread.__name__});"
        f" {args.rounds} alternating rounds of {min_seconds:g} s per implementation,"
        f" random actions, max_cycles={MAX_CYCLES}"
    )
    print()
    print("| N | B | implementation | env-steps/s | agent-steps/s | vs mpe2 |")
    print("|---|---|---|---:|---:|---:|")
    for n in (2, 5):
        for b in (1, 64):
            # (name, name of its reference or None, timer)
            timers = [
                (
                    "mpe2 parallel_env (loop)",
                    None,
                    parallel_loop(lambda n=n: simple_spread.parallel_env(N=n), n, b, rng),
                ),
                (
                    "ours parallel_env (loop)",
                    "mpe2 parallel_env (loop)",
                    parallel_loop(
                        lambda n=n: cooperative_navigation_v0.parallel_env(N=n, reward="simple_spread"), n, b, rng
                    ),
                ),
                (
                    "ours vec_env",
                    "mpe2 parallel_env (loop)",
                    vec(cooperative_navigation_v0.vec_env(n_envs=b, N=n, reward="simple_spread"), b, rng),
                ),
                (
                    "ours agent_vec_env",
                    "mpe2 parallel_env (loop)",
                    vec(cooperative_navigation_v0.agent_vec_env(n_copies=b, N=n, reward="simple_spread"), b, rng),
                ),
            ]
            if b == 1:
                timers.append(("mpe2 env (AEC)", None, aec_env(lambda n=n: simple_spread.env(N=n), n, rng)))
                timers.append(
                    (
                        "ours env (AEC)",
                        "mpe2 env (AEC)",
                        aec_env(lambda n=n: cooperative_navigation_v0.env(N=n, reward="simple_spread"), n, rng),
                    )
                )
            rates: dict[str, list[float]] = {name: [] for name, _, _ in timers}
            for _ in range(args.rounds):
                for name, _, timer in timers:
                    rates[name].append(timer(min_seconds))
            median = {name: statistics.median(r) for name, r in rates.items()}
            for name, ref, _ in timers:
                rate = median[name]
                print(f"| {n} | {b} | {name} | {rate:,.0f} | {rate * n:,.0f} | {rate / median[ref or name]:.1f}x |")


if __name__ == "__main__":
    main()

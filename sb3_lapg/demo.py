"""``python -m sb3_lapg.demo``: a short LAPG vs DistPG comparison on CartPole-v1 with 5 heterogeneous learners.

Learner m sees CartPole's reward times c_m = (1, 0.5, 0.2, 0.1, 0.05) (the paper's parallel-RL setting); each
iteration every learner collects N = 10 episodes of at most T = 100 steps. Prints, per iteration, both methods'
return and uploads, then a summary; a progress line on stderr while each method trains. The settings are those of
``benchmarks/bench_cartpole_lapg.py``, with the paper's c_3 = 0.2 (the benchmark's figures were measured with 0.25).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch as th

from sb3_lapg import LAPG, DistPG
from sb3_lapg.callbacks import ProgressLine
from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.frontend import EXIT_USAGE, ConfigError, OneLineParser
from sb3_lapg.validation import check_int
from sb3_lapg.wrappers import make_learner_vec_env

PROG = "python -m sb3_lapg.demo"
SCALES = (1.0, 0.5, 0.2, 0.1, 0.05)  # the paper's, as in zoo_configs and the docs
#: most iterations the demo runs (each is 5000 env steps per method)
MAX_ITERATIONS = 10_000


def train(cls: type[AggregatedPolicyGradient], iterations: int, seed: int) -> AggregatedPolicyGradient:
    env = make_learner_vec_env("CartPole-v1", len(SCALES), reward_scales=SCALES, seed=seed,
                               env_kwargs=dict(max_episode_steps=100))
    # the paper's heavy-ball SGD, movement term and rule (docs/benchmarks.md, "LAPG vs DistPG on CartPole-v1")
    paper = dict(movement="step", innovation="stale", upload="fresh") if cls is LAPG else {}
    # N = 10 whole episodes per learner and iteration (n_steps = N·T caps them), as the paper samples
    model = cls("MlpPolicy", env, n_steps=1000, n_episodes=10, learning_rate=2.5e-3, baseline=True, seed=seed,
                policy_kwargs=dict(net_arch=[32, 32], optimizer_class=th.optim.SGD,
                                   optimizer_kwargs=dict(momentum=0.6)), **paper)
    # the budget is the most env steps `iterations` iterations can take; the callback stops at `iterations`
    progress = ProgressLine(cls.__name__, iterations, max(1, iterations // 10), "scaled return", stop=True)
    return model.learn(iterations * 1000 * len(SCALES), callback=progress)


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=25, help="iterations per method (default 25)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for flag, value, low, high in (("--iterations", args.iterations, 1, MAX_ITERATIONS),
                                   ("--seed", args.seed, 0, 2**32 - 1)):
        try:
            check_int(flag, value, low, high)
        except ValueError as error:
            parser.error(str(error).replace(f"{flag}=", f"{flag} ", 1))
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse(argv)
    except ConfigError as error:  # one line and exit status 2, no usage block
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    models = {}
    for cls in (DistPG, LAPG):
        start = time.perf_counter()
        models[cls.__name__] = train(cls, args.iterations, args.seed)
        done = models[cls.__name__].communication.n_iterations
        print(f"{cls.__name__}: {done} iterations in {time.perf_counter() - start:.0f} s", flush=True)
    dist, lapg = models["DistPG"].communication, models["LAPG"].communication
    # the budget is in env steps: whole episodes shorter than T leave room for more iterations than asked
    shown = min(args.iterations, dist.n_iterations, lapg.n_iterations)
    print("\niteration | DistPG return | DistPG uploads | LAPG return | LAPG uploads  (return: mean over learners "
          "of c_m x episode length)")
    for k in range(0, shown, max(1, shown // 10)):
        print(f"{k + 1:>9} | {dist.mean_returns[k]:>13.1f} | {dist.uploads_per_iteration[k]:>14} | "
              f"{lapg.mean_returns[k]:>11.1f} | {lapg.uploads_per_iteration[k]:>12}")
    for name, model in models.items():
        episodes = [info["l"] for info in model.ep_info_buffer]
        ledger = model.communication
        print(f"{name:>6}: final episode length {np.mean(episodes):6.1f} (max 100, random policy about 22), "
              f"total uploads {ledger.total_uploads:4d} in {ledger.n_iterations} iterations "
              f"({ledger.upload_fraction:.0%} of all learners every iteration)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

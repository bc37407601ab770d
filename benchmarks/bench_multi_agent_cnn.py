"""Benchmark (issue 23, item 8): the learners' step (rollout excluded: ``learner_step`` on one collected iteration)
of ``MultiAgentCnnPolicy`` (a CNN per agent, generic ``torch.func`` gradients) against ``MultiAgentPolicy`` (the
stacked MLP on the same images flattened, its one-pass ``score_gradients``): the reference.

The 2-agent 1x8x8 image grid of ``tests/test_multi_agent_cnn.py``, ``--copies`` worlds, ``n_steps`` = its horizon
(4), 8-unit heads, the small CNN layers ``[[4, 3, 1], [4, 3, 2]]`` as in the tests, DistPG without
baseline (only the gradients are timed), one torch thread; the two alternate, best of ``--repeats``.

    python benchmarks/bench_multi_agent_cnn.py [--copies 16] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import torch as th

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from sb3_lapg import DistPG  # noqa: E402
from sb3_lapg.wrappers import AgentVecEnv  # noqa: E402
from tests.test_multi_agent_cnn import HORIZON, ImageGrid  # noqa: E402


def model(policy: str, copies: int) -> DistPG:
    kwargs = {"net_arch": [8]}
    if policy == "MultiAgentCnnPolicy":
        kwargs["cnn_layers"] = [[4, 3, 1], [4, 3, 2]]
    env = AgentVecEnv([ImageGrid for _ in range(copies)])
    out = DistPG(policy, env, n_steps=HORIZON, baseline=False, seed=0, policy_kwargs=kwargs)
    out.collect_round()
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--copies", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)
    warnings.simplefilter("ignore")
    models = {name: model(name, args.copies) for name in ("MultiAgentPolicy", "MultiAgentCnnPolicy")}
    best = {name: float("inf") for name in models}
    for _ in range(args.repeats):
        for name, m in models.items():
            start = time.perf_counter()
            m.learner_step()
            best[name] = min(best[name], time.perf_counter() - start)
    ref = best["MultiAgentPolicy"]
    for name, seconds in best.items():
        print(f"{name:22s} learner_step {seconds * 1e3:8.2f} ms  ({seconds / ref:5.2f}x the MLP's)")


if __name__ == "__main__":
    main()

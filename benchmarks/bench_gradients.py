"""Benchmark (issue 2, item 9a): time of all M per-learner gradients, batched (torch.func) vs a Python loop.

The loop reference is :func:`sb3_lapg.common.estimators.loop_gradients`: one autograd backward per learner (and per
episode for the variance estimate). Both compute the same numbers (checked here and in tests/).

    python benchmarks/bench_gradients.py [--quick]
"""

from __future__ import annotations

import argparse
import functools
import time

import gymnasium as gym
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from torch.func import functional_call

from sb3_lapg.common.estimators import batched_gradients, loop_gradients


def best_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and learners")
    parser.add_argument("--n-steps", type=int, default=200, help="steps per learner (N*T)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per learner for the per-episode case")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads (default 1: small MLPs run fastest, and steadiest, on one)")
    args = parser.parse_args()
    th.set_num_threads(args.torch_threads)
    th.manual_seed(0)
    obs_space, act_space = gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2)
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.01, net_arch=[64, 64])
    names = [n for n, _ in policy.named_parameters() if not n.startswith(("value_net", "mlp_extractor.value_net"))]
    params = {n: p.detach() for n, p in policy.named_parameters() if n in names}

    class LogProb(th.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, o: th.Tensor, a: th.Tensor) -> th.Tensor:
            return self.policy.get_distribution(o).log_prob(a)

    module = LogProb()

    def log_prob(theta, o, a):
        return functional_call(module, {f"policy.{k}": v for k, v in theta.items()}, (o, a))

    repeats = 2 if args.quick else 5
    learner_counts = (4, 16) if args.quick else (4, 16, 64)
    print(f"policy 64-64, {sum(p.numel() for p in params.values())} actor parameters, n_steps={args.n_steps}, "
          f"torch threads={th.get_num_threads()}")
    print(f"{'M':>4} {'weightings':>10} {'batched s':>10} {'loop s':>10} {'loop/batched':>13}")
    for n_learners in learner_counts:
        obs = th.randn(n_learners, args.n_steps, 4)
        actions = th.randint(0, 2, (n_learners, args.n_steps))
        for k, label in ((1, "learner"), (args.episodes, "episode")):
            data = (params, obs, actions, th.randn(n_learners, k, args.n_steps))
            batched = best_time(functools.partial(batched_gradients, log_prob, *data), repeats)
            loop = best_time(functools.partial(loop_gradients, log_prob, *data), repeats)
            same = th.allclose(batched_gradients(log_prob, *data), loop_gradients(log_prob, *data), rtol=1e-4,
                               atol=1e-5)
            assert same, "batched and loop gradients differ"
            print(f"{n_learners:>4} {label:>10} {batched:>10.4f} {loop:>10.4f} {loop / batched:>12.1f}x")


if __name__ == "__main__":
    main()

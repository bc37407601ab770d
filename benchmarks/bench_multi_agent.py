"""Benchmark (issue 11): multi-agent training throughput, stacked MultiAgentPolicy vs A2C with one shared MlpPolicy.

Cooperative Navigation through ``cooperative_navigation_v0.agent_vec_env`` (``max_cycles=20``), N = 2, 5, 10, 20
agents and 16 and 64 copies, ``n_steps=200``, 64-64 networks, one torch thread. Three models train on the same
agent VecEnv, alternating, best of ``--repeats``:

* ``A2C shared``: SB3's A2C with one MlpPolicy (actor and critic) for every agent: the reference;
* ``MultiAgentPolicy``: LAPG with one actor per agent, stacked (``sb3_lapg.common.stacked``);
* ``share_parameters``: LAPG with one actor for all agents.

Printed per model: agent-steps/s of training (rollout + train), of the rollout alone (the time outside ``train()``),
the ratio of each to A2C's, and the per-agent cost (seconds per agent-step) relative to N = 2.

``--gradients`` times, instead, the gradient step alone on one iteration's batch (one group of ``n_steps × copies``
joint samples, M = N weightings): ``batched_gradients`` over ``MultiAgentSetting.log_prob`` (what the algorithm
runs) against ``MultiAgentPolicy.score_gradients`` (one backward pass, then a contraction per weighting).

    python benchmarks/bench_multi_agent.py [--agents 2 5 10 20] [--copies 16 64] [--iterations 2] [--repeats 2]
    python benchmarks/bench_multi_agent.py --gradients [--agents ...] [--copies ...]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import torch as th
from stable_baselines3 import A2C
from stable_baselines3.common.base_class import BaseAlgorithm
from torch.func import functional_call

from sb3_lapg import LAPG
from sb3_lapg.common.estimators import batched_gradients
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.envs import cooperative_navigation_v0

N_STEPS, HORIZON = 200, 20
NET = dict(net_arch=[64, 64])
PAPER_RULE = dict(innovation="stale", upload="fresh")  # the rule these figures were measured with


def makers(n_agents: int, n_copies: int) -> dict[str, Callable[[], BaseAlgorithm]]:
    def env() -> Any:
        return cooperative_navigation_v0.agent_vec_env(n_copies=n_copies, N=n_agents, max_cycles=HORIZON)

    return {
        "A2C shared": lambda: A2C("MlpPolicy", env(), n_steps=N_STEPS, seed=0, policy_kwargs=NET),
        "MultiAgentPolicy": lambda: LAPG("MultiAgentPolicy", env(), n_steps=N_STEPS, learning_rate=1e-3, seed=0,
                                         baseline=False, policy_kwargs=NET, **PAPER_RULE),
        "share_parameters": lambda: LAPG("MultiAgentPolicy", env(), n_steps=N_STEPS, learning_rate=1e-3, seed=0,
                                         baseline=False, policy_kwargs=dict(share_parameters=True, **NET),
                                         **PAPER_RULE),
    }


def measure(make: Callable[[], BaseAlgorithm], iterations: int) -> tuple[float, float]:
    """(training agent-steps/s, rollout agent-steps/s) over ``iterations`` iterations after one warm-up."""
    model = make()
    per_iteration = N_STEPS * model.n_envs
    model.learn(per_iteration)  # warm-up: first iteration, allocations
    in_train = [0.0]
    train = model.train

    def timed_train() -> None:
        start = time.perf_counter()
        train()
        in_train[0] += time.perf_counter() - start

    model.train = timed_train
    start = time.perf_counter()
    model.learn(iterations * per_iteration, reset_num_timesteps=False)
    total = time.perf_counter() - start
    steps = iterations * per_iteration
    return steps / total, steps / (total - in_train[0])


class _JointLogProb(th.nn.Module):
    def __init__(self, policy: MultiAgentPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return MultiAgentSetting.log_prob(self.policy, obs, actions)


def gradient_step(n_agents: int, n_copies: int, repeats: int) -> tuple[float, float, float]:
    """Seconds of (batched_gradients, score_gradients) on one iteration's batch, best of ``repeats``, and the
    largest difference between their results relative to the largest entry."""
    env = cooperative_navigation_v0.agent_vec_env(n_copies=n_copies, N=n_agents, max_cycles=HORIZON)
    policy = MultiAgentPolicy(env.observation_space, env.action_space, lambda _: 1e-3, n_agents=n_agents, **NET)
    n_samples = N_STEPS * n_copies
    gen = th.Generator().manual_seed(0)
    obs = th.randn(1, n_samples, n_agents, policy.obs_dim, generator=gen)
    actions = th.randint(0, int(env.action_space.n), (1, n_samples, n_agents), generator=gen)
    weights = th.randn(1, n_agents, n_samples, generator=gen)
    params = {n: p.detach() for n, p in policy.named_parameters()}
    module = _JointLogProb(policy)

    def log_prob(theta: dict[str, th.Tensor], o: th.Tensor, a: th.Tensor) -> th.Tensor:
        return functional_call(module, {f"policy.{n}": p for n, p in theta.items()}, (o, a))

    best_vjp = best_score = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        reference = batched_gradients(log_prob, params, obs, actions, weights)
        best_vjp = min(best_vjp, time.perf_counter() - start)
        start = time.perf_counter()
        ours = policy.score_gradients(obs, actions, weights)
        best_score = min(best_score, time.perf_counter() - start)
    error = float((ours - reference).abs().max() / reference.abs().max())
    return best_vjp, best_score, error


def gradients(args: argparse.Namespace) -> None:
    print(f"Gradient step alone: one group of {N_STEPS} x copies joint samples, M = N weightings, 64-64 nets, "
          f"1 torch thread, best of {args.repeats}")
    print(f"{'copies':>6} {'N':>3} {'batched_gradients s':>20} {'score_gradients s':>18} {'speed-up':>9} "
          f"{'max rel. diff':>14}")
    for n_copies in args.copies:
        for n_agents in args.agents:
            vjp_s, score_s, error = gradient_step(n_agents, n_copies, args.repeats)
            print(f"{n_copies:>6} {n_agents:>3} {vjp_s:>20.3f} {score_s:>18.3f} {vjp_s / score_s:>8.2f}x "
                  f"{error:>14.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[2, 5, 10, 20])
    parser.add_argument("--copies", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--iterations", type=int, default=2, help="measured iterations per model (after a warm-up)")
    parser.add_argument("--repeats", type=int, default=2, help="best of this many alternating rounds")
    parser.add_argument("--gradients", action="store_true", help="time the gradient step alone")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.gradients:
        gradients(args)
        return
    configs = [(n, c) for c in args.copies for n in args.agents]
    best: dict[tuple[int, int, str], tuple[float, float]] = {}
    for _ in range(args.repeats):
        for n_agents, n_copies in configs:
            for name, make in makers(n_agents, n_copies).items():
                train_sps, rollout_sps = measure(make, args.iterations)
                old = best.get((n_agents, n_copies, name), (0.0, 0.0))
                best[(n_agents, n_copies, name)] = (max(old[0], train_sps), max(old[1], rollout_sps))
    names = list(makers(2, 1))
    print(f"Cooperative Navigation, max_cycles={HORIZON}, n_steps={N_STEPS}, 64-64 nets, 1 torch thread, "
          f"{args.iterations} iterations per measurement, best of {args.repeats}")
    print(f"{'copies':>6} {'N':>3} {'model':<17} {'train a-s/s':>12} {'vs A2C':>7} {'rollout a-s/s':>14} {'vs A2C':>7} "
          f"{'cost/agent vs N=2':>18}")
    for n_agents, n_copies in configs:
        ref_train, ref_rollout = best[(n_agents, n_copies, "A2C shared")]
        for name in names:
            train_sps, rollout_sps = best[(n_agents, n_copies, name)]
            first = best.get((min(args.agents), n_copies, name))
            flat = f"{first[0] / train_sps:>17.2f}x" if first else f"{'':>18}"
            print(f"{n_copies:>6} {n_agents:>3} {name:<17} {train_sps:>12.0f} {train_sps / ref_train:>6.2f}x "
                  f"{rollout_sps:>14.0f} {rollout_sps / ref_rollout:>6.2f}x {flat}")


if __name__ == "__main__":
    main()

"""Benchmark (issues 11, 21): multi-agent training throughput of what users get, LAPG's package defaults with the
stacked MultiAgentPolicy, vs A2C with one shared MlpPolicy.

Cooperative Navigation through ``cooperative_navigation_v0.agent_vec_env`` (``max_cycles=20``), N = 2, 5, 10, 20
agents and 16 (and 64) copies, ``n_steps=200``, 64-64 networks, learning rate 1e-3, one torch thread. The models
train on the same agent VecEnv, alternating, best of ``--repeats``:

* ``A2C shared``: SB3's A2C with one MlpPolicy (actor and critic) for every agent: the reference;
* ``LAPG defaults``: ``LAPG("MultiAgentPolicy", env)`` with nothing else set but the net, ``n_steps`` and the
  learning rate: the critic baseline, the same-sample innovation and the window-mean upload;
* ``cheapest``: LAPG with no baseline and the paper's rule (``innovation="stale", upload="fresh"``), the variant
  the defaults are compared with (issue 21: within 1.3x);
* ``DistPG defaults``: DistPG with its defaults (critic baseline);
* ``shared, defaults``: LAPG's defaults with ``share_parameters=True`` (one actor for all agents);
* ``critic <k:v ...>``: with ``--critic k:v ...``, LAPG's defaults with these ``critic_kwargs`` (a candidate or the
  previous critic default, a labelled row; repeat ``--critic`` for several rows).

Printed per model: agent-steps/s of training (rollout + train), of the rollout alone (the time outside ``train()``),
the ratio of each to A2C's, the per-agent cost relative to N = 2, and the arithmetic of one iteration
(:func:`iteration_flops`, multiply-adds x 2) beside A2C's, so the measured ratio can be read against the FLOP floor.

``--gradients`` times, instead, the gradient step alone on one iteration's batch (one group of ``n_steps × copies``
joint samples, M = N weightings): ``batched_gradients`` over ``MultiAgentSetting.log_prob`` against
``MultiAgentPolicy.score_gradients`` (what the algorithm runs: one backward pass, then a contraction per weighting).

    python benchmarks/bench_multi_agent.py [--agents 2 5 10 20] [--copies 16] [--iterations 2] [--repeats 2]
        [--critic n_epochs:10 learning_rate:0.001]
    python benchmarks/bench_multi_agent.py --gradients [--agents ...] [--copies ...]
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections.abc import Callable
from typing import Any

import torch as th
from stable_baselines3 import A2C
from stable_baselines3.common.base_class import BaseAlgorithm
from torch.func import functional_call

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.critics import resolve_critic_kwargs
from sb3_lapg.common.estimators import batched_gradients
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.envs import cooperative_navigation_v0

N_STEPS, HORIZON = 200, 20
NET = dict(net_arch=[64, 64])
LR = 1e-3
CHEAPEST = dict(baseline=False, innovation="stale", upload="fresh")  # no baseline + the paper's rule


def critic_label(critic: dict[str, Any]) -> str:
    return "critic " + " ".join(f"{k}:{v}" for k, v in critic.items())


def makers(n_agents: int, n_copies: int, critics: tuple[dict[str, Any], ...] = ()
           ) -> dict[str, Callable[[], BaseAlgorithm]]:
    def env() -> Any:
        return cooperative_navigation_v0.agent_vec_env(n_copies=n_copies, N=n_agents, max_cycles=HORIZON)

    def with_critic(critic: dict[str, Any]) -> Callable[[], BaseAlgorithm]:
        return lambda: LAPG("MultiAgentPolicy", env(), policy_kwargs=NET, critic_kwargs=critic, **common)

    common = dict(n_steps=N_STEPS, learning_rate=LR, seed=0)
    return {
        "A2C shared": lambda: A2C("MlpPolicy", env(), n_steps=N_STEPS, seed=0, policy_kwargs=NET),
        "LAPG defaults": lambda: LAPG("MultiAgentPolicy", env(), policy_kwargs=NET, **common),
        "cheapest": lambda: LAPG("MultiAgentPolicy", env(), policy_kwargs=NET, **common, **CHEAPEST),
        "DistPG defaults": lambda: DistPG("MultiAgentPolicy", env(), policy_kwargs=NET, **common),
        "shared, defaults": lambda: LAPG("MultiAgentPolicy", env(), policy_kwargs=dict(share_parameters=True, **NET),
                                         **common),
        **{critic_label(c): with_critic(c) for c in critics},
    }


def mlp_macs(widths: list[int]) -> int:
    """Multiply-adds of one forward pass of one row through an MLP of these widths (input first)."""
    return sum(a * b for a, b in itertools.pairwise(widths))


def iteration_flops(name: str, n_agents: int, n_copies: int, obs_dim: int, n_actions: int = 5,
                    critic: dict[str, Any] | None = None, distinct_anchors: int = 1) -> float:
    """FLOPs (2 x multiply-adds) of one iteration's network arithmetic, n_steps × copies joint samples B.

    A2C: actor and critic forward in the rollout, forward + backward (3x a forward) in the update, over B·N rows.
    LAPG/DistPG, per-agent actors: the rollout's forward over B·N rows; the fresh gradients: one forward and backward
    over B·N rows plus the contraction of M = N weightings, each over all N blocks (2·N·B·N·p, the N² of eq. (3));
    the same-sample gradient: a forward at θ^k, a forward and backward per distinct anchor (one here: in these runs
    the learners upload together) and the same contraction; the
    critics: a forward for the baseline and ``n_epochs`` forward + backward passes over B·N rows (``critic``: the
    row's ``critic_kwargs``, completed with the package's defaults).
    """
    resolved = resolve_critic_kwargs(critic)
    rows = N_STEPS * n_copies * n_agents
    actor = mlp_macs([obs_dim, 64, 64, n_actions])
    if name == "A2C shared":
        a2c_critic = mlp_macs([obs_dim, 64, 64, 1])
        return 2.0 * rows * (actor + a2c_critic) * (1 + 3)
    flops = 2.0 * rows * actor  # the rollout
    contraction = 2.0 * rows * actor * n_agents  # M = N weightings of B·N rows
    flops += 2.0 * rows * actor * 3 + contraction  # fresh gradients
    if name != "cheapest":
        critic_macs = mlp_macs([obs_dim + 3, *resolved["net_arch"], 1])
        flops += 2.0 * rows * critic_macs * (1 + 3 * resolved["n_epochs"])
    if name in ("LAPG defaults", "shared, defaults") or name.startswith("critic "):
        # a forward at θ^k (the ratios' denominators), a forward and backward per distinct anchor
        flops += 2.0 * rows * actor * (1 + 3 * distinct_anchors) + contraction
    return flops


def gemm_rate(repeats: int = 5) -> float:
    """FLOP/s of one thread on a matrix product of this workload's shape (10 members of 64 x 3200 @ 3200 x 640, as
    a layer's weighted gradients), best of ``repeats``: what the FLOP floor of an iteration is computed with."""
    a, b = th.randn(10, 64, 3200), th.randn(10, 3200, 640)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        th.bmm(a, b)
        best = min(best, time.perf_counter() - start)
    return 2.0 * 10 * 64 * 3200 * 640 / best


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
    parser.add_argument("--copies", type=int, nargs="+", default=[16])
    parser.add_argument("--iterations", type=int, default=2, help="measured iterations per model (after a warm-up)")
    parser.add_argument("--repeats", type=int, default=2, help="best of this many alternating rounds")
    parser.add_argument("--gradients", action="store_true", help="time the gradient step alone")
    parser.add_argument("--models", nargs="+", default=None, help="a subset of the models (A2C shared is kept)")
    parser.add_argument("--critic", nargs="+", action="append", default=[], metavar="KEY:VALUE",
                        help="a labelled row of LAPG's defaults with these critic_kwargs (repeatable)")
    args = parser.parse_args()
    from sb3_lapg.config import parse_override

    critics = tuple(dict(parse_override(item, "--critic") for item in items) for items in args.critic)
    th.set_num_threads(1)
    if args.gradients:
        gradients(args)
        return
    configs = [(n, c) for c in args.copies for n in args.agents]
    best: dict[tuple[int, int, str], tuple[float, float]] = {}
    rate = 0.0
    for _ in range(args.repeats):
        rate = max(rate, gemm_rate())
        for n_agents, n_copies in configs:
            for name, make in makers(n_agents, n_copies, critics).items():
                if args.models and name != "A2C shared" and name not in args.models:
                    continue
                train_sps, rollout_sps = measure(make, args.iterations)
                old = best.get((n_agents, n_copies, name), (0.0, 0.0))
                best[(n_agents, n_copies, name)] = (max(old[0], train_sps), max(old[1], rollout_sps))
    names = [n for n in makers(2, 1, critics) if n == "A2C shared" or not args.models or n in args.models]
    critic_of = {critic_label(c): c for c in critics}
    print(f"Cooperative Navigation, max_cycles={HORIZON}, n_steps={N_STEPS}, 64-64 nets, lr {LR}, 1 torch thread, "
          f"{args.iterations} iterations per measurement, best of {args.repeats}; GFLOP: one iteration's network "
          f"arithmetic (iteration_flops); floor: GFLOP / {rate / 1e9:.1f} GFLOP/s, one thread's best matrix-product "
          "rate in this run (gemm_rate)")
    print(f"{'copies':>6} {'N':>3} {'model':<17} {'train a-s/s':>12} {'vs A2C':>7} {'rollout a-s/s':>14} {'vs A2C':>7} "
          f"{'cost/agent vs N=2':>18} {'GFLOP/it':>9} {'vs A2C':>7} {'s/it':>6} {'floor s/it':>10} {'vs floor':>8}")
    for n_agents, n_copies in configs:
        ref_train, ref_rollout = best[(n_agents, n_copies, "A2C shared")]
        obs_dim = int(cooperative_navigation_v0.agent_vec_env(n_copies=1, N=n_agents).observation_space.shape[0])
        ref_flops = iteration_flops("A2C shared", n_agents, n_copies, obs_dim)
        for name in names:
            train_sps, rollout_sps = best[(n_agents, n_copies, name)]
            first = best.get((min(args.agents), n_copies, name))
            flat = f"{first[0] / train_sps:>17.2f}x" if first else f"{'':>18}"
            flops = iteration_flops(name, n_agents, n_copies, obs_dim, critic=critic_of.get(name))
            seconds = N_STEPS * n_copies * n_agents / train_sps
            print(f"{n_copies:>6} {n_agents:>3} {name:<17} {train_sps:>12.0f} {train_sps / ref_train:>6.2f}x "
                  f"{rollout_sps:>14.0f} {rollout_sps / ref_rollout:>6.2f}x {flat} {flops / 1e9:>9.2f} "
                  f"{flops / ref_flops:>6.2f}x {seconds:>6.2f} {flops / rate:>10.2f} {seconds * rate / flops:>7.1f}x",
                  flush=True)

if __name__ == "__main__":
    main()

"""Benchmark: training env-steps/s of DistPG and LAPG vs SB3's A2C, measured in the same run.

Part 1 (issue 2, item 9b): the same policy network (SB3's default 64-64 actor and critic), n_envs and n_steps on
CartPole-v1. Part 2 (issue 3, item 8): LAPG in the multi-agent setting ("MultiAgentPolicy", one network per agent)
on Cooperative Navigation, our vectorised ``agent_vec_env`` and mpe2 through ``AgentVecEnv``, against A2C with one
shared MlpPolicy on the same agent VecEnv. Each algorithm is trained for the same number of steps, alternating,
best of ``--repeats``; a step is one sub-env step (an agent-step in part 2).

    python benchmarks/bench_throughput.py [--quick] [--skip-multi-agent]
"""

from __future__ import annotations

import argparse
import time

import torch as th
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
    parser.add_argument("--skip-multi-agent", action="store_true", help="CartPole part only")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads (default 1: small MLPs run fastest, and steadiest, on one)")
    args = parser.parse_args()
    th.set_num_threads(args.torch_threads)
    total = 20_000 if args.quick else 100_000
    common = dict(n_steps=args.n_steps, seed=0, policy_kwargs=dict(net_arch=[64, 64]))
    # the actor alone (bench_critic_cost.py measures the critics' share) and the paper's rule, as measured here
    ours = dict(common, baseline=False)
    rule = PAPER_RULE

    def env():
        return make_vec_env("CartPole-v1", n_envs=args.n_envs, seed=0)

    makers = {
        "A2C": lambda: A2C("MlpPolicy", env(), **common),
        "DistPG": lambda: DistPG("MlpPolicy", env(), learning_rate=1e-3, **ours),
        "LAPG": lambda: LAPG("MlpPolicy", env(), learning_rate=1e-3, **ours, **rule),
        "LAPG sigma2=batch": lambda: LAPG("MlpPolicy", env(), learning_rate=1e-3, sigma2="batch", **ours, **rule),
        # today's rule defaults: the same-sample test (one more batched vjp) and the window-mean upload
        "LAPG default rule": lambda: LAPG("MlpPolicy", env(), learning_rate=1e-3, **ours),
    }
    best = {name: 0.0 for name in makers}
    for _ in range(1 if args.quick else args.repeats):
        for name, make in makers.items():
            best[name] = max(best[name], steps_per_second(make, total))
    print(f"CartPole-v1, n_envs={args.n_envs}, n_steps={args.n_steps}, {total} steps per measurement")
    print(f"{'algorithm':<20} {'env-steps/s':>12} {'ratio to A2C':>13}")
    for name, value in best.items():
        print(f"{name:<20} {value:>12.0f} {value / best['A2C']:>12.2f}x")
    if not args.skip_multi_agent:
        multi_agent(args, total)


#: the rule these figures were measured with (the paper's; the defaults add one batched vjp per iteration)
PAPER_RULE = dict(innovation="stale", upload="fresh")


def multi_agent(args: argparse.Namespace, total: int) -> None:
    import functools

    from sb3_lapg.envs import cooperative_navigation_v0
    from sb3_lapg.envs.cooperative_navigation.mpe2_reference import mpe2_simple_spread
    from sb3_lapg.wrappers import AgentVecEnv

    simple_spread = mpe2_simple_spread()  # v4 (mpe2 1.2) or v3 (mpe2 1.1)
    n_copies, horizon = 16, 20
    common = dict(n_steps=200, seed=0, policy_kwargs=dict(net_arch=[64, 64]))
    rule = PAPER_RULE
    print(f"\nMulti-agent Cooperative Navigation, {n_copies} copies, max_cycles={horizon}, n_steps=200, "
          f"net 64-64 per agent, {total} agent-steps per measurement")
    print(f"{'N':>2} {'algorithm':<36} {'agent-steps/s':>14} {'ratio to A2C':>13}")
    for n_agents in (2, 5):
        ours = functools.partial(cooperative_navigation_v0.agent_vec_env, n_copies=n_copies, N=n_agents,
                                 reward="simple_spread", max_cycles=horizon)
        theirs = functools.partial(
            AgentVecEnv,
            [functools.partial(simple_spread.parallel_env, N=n_agents, max_cycles=horizon)] * n_copies,
        )
        makers = {
            "A2C, shared MlpPolicy, our env": lambda ours=ours: A2C("MlpPolicy", ours(), **common),
            "LAPG MultiAgentPolicy, our env": lambda ours=ours: LAPG("MultiAgentPolicy", ours(), learning_rate=1e-3,
                                                                     baseline=False, **common, **rule),
            "LAPG MultiAgentPolicy, mpe2 env": lambda theirs=theirs: LAPG("MultiAgentPolicy", theirs(),
                                                                          learning_rate=1e-3, baseline=False,
                                                                          **common, **rule),
        }
        best = {name: 0.0 for name in makers}
        for _ in range(1 if args.quick else args.repeats):
            for name, make in makers.items():
                best[name] = max(best[name], steps_per_second(make, total))
        reference = best["A2C, shared MlpPolicy, our env"]
        for name, value in best.items():
            print(f"{n_agents:>2} {name:<36} {value:>14.0f} {value / reference:>12.2f}x")


if __name__ == "__main__":
    main()

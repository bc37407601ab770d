"""Benchmark: training env-steps/s of LAPG and DistPG, as users get them (the package defaults), vs SB3's A2C,
measured in the same run; and the peak memory of the defaults at M = 64 learners.

Part 1 (issues 2, 21): CartPole-v1 with 16 learners (``n_envs=16``), ``n_steps=200``, the same 64-64 network (A2C:
64-64 actor and critic, SB3's defaults otherwise; ours: the actor-only ``MlpPolicy``). The first LAPG and DistPG rows
are the package defaults (critic baseline, same-sample innovation, window-mean upload); the other rows are labelled
variants. Part 2 (issue 3): LAPG's defaults in the multi-agent setting ("MultiAgentPolicy") on Cooperative
Navigation, our vectorised ``agent_vec_env`` and mpe2 through ``AgentVecEnv``, against A2C with one shared MlpPolicy
on the same agent VecEnv. Each algorithm is trained for the same number of steps, alternating, best of
``--repeats``; a step is one sub-env step (an agent-step in part 2). ``--memory``: the peak resident set size of a
fresh process that builds and trains each model for a few iterations with M = 64 CartPole learners.

    python benchmarks/bench_throughput.py [--quick] [--skip-multi-agent] [--memory] [--critic n_epochs:10 ...]

``--critic KEY:VALUE ...`` (repeatable) adds a labelled CartPole row of LAPG's defaults with these ``critic_kwargs``
(e.g. the critic fit before issue 21, ``--critic n_epochs:10 learning_rate:0.001``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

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
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--n-steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-multi-agent", action="store_true", help="CartPole part only")
    parser.add_argument("--memory", action="store_true", help="only the peak RSS at M = 64 learners")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads (default 1: small MLPs run fastest, and steadiest, on one)")
    parser.add_argument("--critic", nargs="+", action="append", default=[], metavar="KEY:VALUE",
                        help="a labelled row of LAPG's defaults with these critic_kwargs (repeatable)")
    args = parser.parse_args()
    from sb3_lapg.config import parse_override

    critics = [dict(parse_override(item, "--critic") for item in items) for items in args.critic]
    th.set_num_threads(args.torch_threads)
    if args.memory:
        memory()
        return
    total = 20_000 if args.quick else 100_000
    common = dict(n_steps=args.n_steps, seed=0, policy_kwargs=dict(net_arch=[64, 64]))

    def env():
        return make_vec_env("CartPole-v1", n_envs=args.n_envs, seed=0)

    makers = {
        "A2C": lambda: A2C("MlpPolicy", env(), **common),
        "LAPG defaults": lambda: LAPG("MlpPolicy", env(), **common),
        "DistPG defaults": lambda: DistPG("MlpPolicy", env(), **common),
        "LAPG cheapest (no baseline, paper's rule)": lambda: LAPG("MlpPolicy", env(), **common, **CHEAPEST),
        "DistPG, no baseline": lambda: DistPG("MlpPolicy", env(), baseline=False, **common),
        "LAPG sigma2=batch, no baseline, paper's rule": lambda: LAPG("MlpPolicy", env(), sigma2="batch", **common,
                                                                     **CHEAPEST),
    }

    def with_critic(critic: dict) -> Callable[[], LAPG]:
        return lambda: LAPG("MlpPolicy", env(), critic_kwargs=critic, **common)

    for critic in critics:
        makers["LAPG defaults, critic " + " ".join(f"{k}:{v}" for k, v in critic.items())] = with_critic(critic)
    best = {name: 0.0 for name in makers}
    for _ in range(1 if args.quick else args.repeats):
        for name, make in makers.items():
            best[name] = max(best[name], steps_per_second(make, total))
    print(f"CartPole-v1, n_envs={args.n_envs}, n_steps={args.n_steps}, {total} steps per measurement")
    print(f"{'algorithm':<45} {'env-steps/s':>12} {'ratio to A2C':>13} {'vs cheapest':>12}")
    cheapest = best["LAPG cheapest (no baseline, paper's rule)"]
    for name, value in best.items():
        print(f"{name:<45} {value:>12.0f} {value / best['A2C']:>12.2f}x {cheapest / value:>11.2f}x", flush=True)
    if not args.skip_multi_agent:
        multi_agent(args, total)


#: the cheapest variant: no baseline and the paper's rule (the defaults add the critics, the same-sample test's
#: gradient at θ̂_m and the window)
CHEAPEST = dict(baseline=False, innovation="stale", upload="fresh")

_MEMORY_CHILD = """
import resource, sys, warnings
import torch as th
th.set_num_threads(1)
warnings.simplefilter("ignore")
from stable_baselines3.common.env_util import make_vec_env
from sb3_lapg import LAPG, DistPG
cls = {"lapg": LAPG, "distpg": DistPG}[sys.argv[1]]
kwargs = dict(baseline=False, innovation="stale", upload="fresh") if sys.argv[2] == "cheapest" else {}
model = cls("MlpPolicy", make_vec_env("CartPole-v1", n_envs=64, seed=0), n_steps=200, seed=0,
            policy_kwargs=dict(net_arch=[64, 64]), **kwargs)
model.learn(200 * 64 * 4)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def memory() -> None:
    """Peak RSS of a fresh process per model: M = 64 CartPole learners, ``n_steps`` 200, 4 iterations."""
    import subprocess
    import sys

    rows = {"LAPG defaults": ("lapg", "defaults"), "DistPG defaults": ("distpg", "defaults"),
            "LAPG cheapest (no baseline, paper's rule)": ("lapg", "cheapest")}
    peak = {}
    for name, argv in rows.items():
        out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, *argv], check=True, capture_output=True,
                             text=True).stdout
        peak[name] = int(out.split()[-1]) / 1024  # ru_maxrss is in KiB on Linux
    print("Peak RSS, M = 64 CartPole-v1 learners, n_steps=200, 64-64 net, 4 iterations, one process per model")
    print(f"{'model':<45} {'peak RSS (MiB)':>15} {'vs DistPG':>10}")
    for name, mib in peak.items():
        print(f"{name:<45} {mib:>15.0f} {mib / peak['DistPG defaults']:>9.2f}x")


def multi_agent(args: argparse.Namespace, total: int) -> None:
    import functools

    from sb3_lapg.envs import cooperative_navigation_v0
    from sb3_lapg.envs.cooperative_navigation.mpe2_reference import mpe2_simple_spread
    from sb3_lapg.wrappers import AgentVecEnv

    simple_spread = mpe2_simple_spread()  # v4 (mpe2 1.2) or v3 (mpe2 1.1)
    n_copies, horizon = 16, 20
    common = dict(n_steps=200, seed=0, policy_kwargs=dict(net_arch=[64, 64]))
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
                                                                     **common),
            "LAPG MultiAgentPolicy, mpe2 env": lambda theirs=theirs: LAPG("MultiAgentPolicy", theirs(),
                                                                          learning_rate=1e-3, **common),
            "LAPG cheapest, our env": lambda ours=ours: LAPG("MultiAgentPolicy", ours(), learning_rate=1e-3,
                                                             **common, **CHEAPEST),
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

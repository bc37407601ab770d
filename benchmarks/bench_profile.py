"""Where one iteration's time goes, with the package defaults (as a user gets them), as % of wall-clock.

Each phase is a public piece of the round that ``train()`` calls, timed by wrapping it (``time.perf_counter``
around the call, nothing else changed); what no phase covers is "other" (SB3's ``learn`` loop, the buffer, the env
resets). Phases:

- rollout: ``collect_rollouts`` minus the policy's forward pass inside it (env steps, buffer, callbacks);
- policy forward (rollout): the policy's ``forward`` while sampling actions;
- per-learner gradients: :func:`sb3_lapg.common.gradients.learner_gradients`;
- learner batches: the setting's ``learner_batch`` (weights, baselines, importance terms);
- same-sample gradient: :func:`sb3_lapg.common.gradients.same_sample_gradients` (IS weights and the vjp at θ̂_m);
- critics: their inputs, values (the baseline) and fit;
- rule: :meth:`~sb3_lapg.common.rules.CommunicationRule.learner_decision` (window, test);
- optimizer: the step with its finiteness checks; logging: the round's and the entropy's records.

Set-ups: CartPole-v1 with 16 learners (single-agent) and Cooperative Navigation agent VecEnvs of 16 copies with
N = 2, 5, 10 agents (multi-agent, ``MultiAgentPolicy``), 64-64 networks, ``n_steps`` 200, everything else default.

    python benchmarks/bench_profile.py [--iterations K]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import torch as th

from sb3_lapg import LAPG
from sb3_lapg.common import base_class, critics, gradients
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.common.parallel_rl import ParallelSetting
from sb3_lapg.common.rules import CommunicationRule

PHASES = ("rollout", "policy forward (rollout)", "learner batches", "per-learner gradients", "same-sample gradient",
          "critics", "rule", "optimizer", "logging")


class Timer:
    """Accumulated seconds per phase, and the patches that feed them (undone by :meth:`restore`)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._undo: list[tuple[Any, str, Any, bool]] = []

    def wrap(self, owner: Any, name: str, phase: str) -> None:
        original = getattr(owner, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[phase] += time.perf_counter() - start

        self._undo.append((owner, name, original, name in vars(owner)))
        setattr(owner, name, timed)

    def restore(self) -> None:
        for owner, name, original, own in reversed(self._undo):
            if own:
                setattr(owner, name, original)
            else:  # it was inherited: remove the patch, and the class finds it where it did
                delattr(owner, name)
        self._undo.clear()


def profile(make_env: Callable[[], Any], policy: str, iterations: int) -> tuple[dict[str, float], float]:
    env = make_env()
    model = LAPG(policy, env, n_steps=200, seed=0, policy_kwargs=dict(net_arch=[64, 64]))
    model.learn(model.n_steps * env.num_envs)  # one warm-up iteration (lazy initialisation, first uploads)
    timer = Timer()
    for owner, name, phase in [
        (gradients, "learner_gradients", "per-learner gradients"),
        (gradients, "same_sample_gradients", "same-sample gradient"),
        (ParallelSetting, "learner_batch", "learner batches"),
        (MultiAgentSetting, "learner_batch", "learner batches"),
        (base_class, "critic_inputs", "critics"),
        (base_class, "fit_on_rollout", "critics"),
        (critics.LocalCritics, "values", "critics"),
        (CommunicationRule, "learner_decision", "rule"),
        (base_class, "optimizer_step", "optimizer"),
        (base_class, "log_round", "logging"),
        (base_class, "log_entropy", "logging"),
        (type(model), "collect_rollouts", "rollout"),
        (type(model.policy), "forward", "policy forward (rollout)"),
    ]:
        timer.wrap(owner, name, phase)
    try:
        start = time.perf_counter()
        model.learn(model.n_steps * env.num_envs * iterations, reset_num_timesteps=False)
        wall = time.perf_counter() - start
    finally:
        timer.restore()
    shares = dict(timer.seconds)
    shares["rollout"] = shares.get("rollout", 0.0) - shares.get("policy forward (rollout)", 0.0)
    return shares, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per set-up (default 5)")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads (default 1, as the other benchmarks: on a shared machine two "
                             "threads contend with other jobs)")
    parser.add_argument("--setups", nargs="+", default=None, help="a subset: cartpole, N2, N5, N10")
    args = parser.parse_args()
    th.set_num_threads(args.torch_threads)
    if args.iterations < 1:
        parser.error(f"--iterations must be >= 1, got {args.iterations}")
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_lapg.envs import cooperative_navigation_v0

    setups: list[tuple[str, Callable[[], Any], str]] = []
    if not args.setups or "cartpole" in args.setups:
        setups.append(("CartPole-v1, 16 learners", lambda: make_vec_env("CartPole-v1", n_envs=16, seed=0),
                       "MlpPolicy"))
    for n in (2, 5, 10):
        if not args.setups or f"N{n}" in args.setups:
            setups.append((f"Cooperative Navigation N = {n}, 16 copies",
                           lambda n=n: cooperative_navigation_v0.agent_vec_env(n_copies=16, N=n, max_cycles=20),
                           "MultiAgentPolicy"))
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, torch {th.__version__}, {th.get_num_threads()} threads; "
          f"LAPG package defaults, 64-64 nets, n_steps 200, {args.iterations} timed iterations per set-up")
    print()
    print("| set-up | s/iteration | " + " | ".join(PHASES) + " | other |")
    print("|---|---:|" + "---:|" * (len(PHASES) + 1))
    for name, make_env, policy in setups:
        shares, wall = profile(make_env, policy, args.iterations)
        cells = [f"{100 * shares.get(p, 0.0) / wall:.0f} %" for p in PHASES]
        other = 100 * (wall - sum(shares.get(p, 0.0) for p in PHASES)) / wall
        print(f"| {name} | {wall / args.iterations:.2f} | " + " | ".join(cells) + f" | {other:.0f} % |", flush=True)


if __name__ == "__main__":
    main()

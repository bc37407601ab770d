"""Benchmark (issue 12): the mini-batch policy gradient's signal-to-noise ratio per learner, by baseline.

At a fixed θ (the entry's initial policy, or after ``--train`` PG iterations with the critic baseline), R rollouts
are drawn; on each the learners' gradients are computed with no baseline, the leave-one-out baseline and the local
critics (fitted only on earlier rollouts, so unbiased). From the R replicates, per learner m:

    SNR_m = ‖E ĝ_m‖² / tr Var(ĝ_m),   ‖E ĝ_m‖² ≈ ‖ḡ_m‖² − s²_m / R   (unbiased),

ĝ_m being learner m's mini-batch gradient of N episodes and s²_m the sample trace variance over the replicates.
Every baseline is unbiased, so E ĝ_m is the same for all three: it is estimated once, from the lowest-variance
replicates (the critic's), and the SNR ratio of two baselines is the inverse ratio of their variances, which the
replicates measure far more precisely than ‖E ĝ_m‖² at an SNR of 0.01. The critics first get ``--warmup``
rollouts at the same θ. Nothing steps θ during the measurement.

``--oracle C`` adds the bound of every state baseline: b_τ = γ^τ V̂^π_m(s_τ, τ), with V̂^π_m the mean loss-to-go of
C fresh continuations of the current policy from the visited state itself (Cooperative Navigation's state is
read back from the observation; the continuations are independent of the batch, so the estimator stays
unbiased). No function of (s_τ, τ) fitted from data can do better than V^π itself, so the "oracle" column is the
most a critic of the kind issue 12 asks for can remove; V̂^π's own noise adds tr Var / C at most.

    python benchmarks/bench_gradient_snr.py [--entries coopnav-parallel-M2 ...] [--replicates 100] [--oracle 64]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.config import load_experiment
from sb3_lapg.envs.cooperative_navigation.core import CooperativeNavigationCore
from sb3_lapg.resources import packaged_config

ENTRIES = ("coopnav-parallel-M2-critic", "coopnav-parallel-M5-critic", "coopnav-multiagent-M2-critic",
           "coopnav-multiagent-M5-critic")
BASELINES = ("none", "leave_one_out", "critic alone", "critic")  # "critic": with the residuals' leave-one-out


class OracleValues:
    """Stands in for the model's critics: ``values`` is V̂^π_m(s_τ, τ) by C continuations per visited state."""

    leave_one_out = False

    def __init__(self, model, env, continuations: int) -> None:
        self.model, self.continuations = model, continuations
        venv, self.scales = env, np.ones(1)
        while isinstance(getattr(venv, "venv", None), VecEnv):  # the reward-scale wrapper of parallel RL holds c_m
            if "reward_scales" in vars(venv):
                self.scales = np.asarray(venv.reward_scales, dtype=np.float64)
            venv = venv.venv
        core = venv.core
        self.multi_agent = model.layout.setting == "multi_agent"
        self.N, self.gamma = core.N, model.gamma
        self.kwargs = dict(N=core.N, reward=core.reward_mode, max_cycles=core.max_cycles,
                           reward_coefs=core.reward_coefs, collision_penalty=core.collision_penalty)

    def _states(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """agent positions, velocities, landmark positions ``(S, N, 2)`` from joint states or agent 0's views."""
        n = self.N
        if not self.multi_agent:  # the joint task observes the global state: positions, velocities, landmarks
            return tuple(obs[:, i * 2 * n:(i + 1) * 2 * n].reshape(-1, n, 2) for i in range(3))
        own_vel, own_pos = obs[:, 0:2], obs[:, 2:4]  # agent 0's view: vel, pos, target, landmarks, others, their vel
        landmarks = own_pos[:, None] + obs[:, 6:6 + 2 * n].reshape(-1, n, 2)
        others = own_pos[:, None] + obs[:, 6 + 2 * n:4 + 4 * n].reshape(-1, n - 1, 2)
        other_vel = obs[:, 4 + 4 * n:2 + 6 * n].reshape(-1, n - 1, 2)
        pos = np.concatenate([own_pos[:, None], others], axis=1)
        vel = np.concatenate([own_vel[:, None], other_vel], axis=1)
        return pos, vel, landmarks

    def values(self, obs, steps, last_loss=None) -> np.ndarray:
        obs = np.asarray(obs.cpu(), dtype=np.float64)  # (rows, M, obs_dim)
        steps = np.asarray(steps.cpu(), dtype=np.int64)  # (rows, M)
        rows, M = steps.shape
        C = self.continuations
        flat = obs[:, 0] if self.multi_agent else obs.reshape(rows * M, -1)  # one world per row / per (row, m)
        start = steps[:, 0] if self.multi_agent else steps.reshape(-1)
        pos, vel, landmarks = self._states(flat)
        core = CooperativeNavigationCore(len(start) * C, **self.kwargs)
        core.agent_pos[:] = np.repeat(pos, C, axis=0)
        core.agent_vel[:] = np.repeat(vel, C, axis=0)
        core.landmark_pos[:] = np.repeat(landmarks, C, axis=0)
        core.steps[:] = np.repeat(start, C)
        # the state read back must reproduce what the learner observed (float32 observations)
        seen = core.agent_observations()[::C].reshape(len(start), self.N, -1) if self.multi_agent \
            else core.state()[::C]
        observed = obs.reshape(rows, self.N, -1) if self.multi_agent else flat
        if not np.allclose(seen, observed, atol=1e-4):
            raise RuntimeError("the Cooperative Navigation state read back from the observations does not match them")
        to_go = np.zeros((core.n_copies, self.N))
        discount = np.ones(core.n_copies)
        while (active := core.steps < core.max_cycles).any():
            view = core.agent_observations().reshape(core.n_copies * self.N, -1) if self.multi_agent else core.state()
            actions, _ = self.model.policy.predict(view, deterministic=False)
            rewards = core.step(np.asarray(actions).reshape(core.n_copies, self.N))
            to_go += (active * discount)[:, None] * -rewards
            discount = np.where(active, discount * self.gamma, discount)
        if self.multi_agent:  # agent m's own (scaled) loss, all agents from one world's continuations
            return to_go.reshape(rows, C, self.N).mean(axis=1)
        team = to_go.sum(axis=1).reshape(rows, M, C).mean(axis=2)  # the learner's reward: team reward x c_m
        return team * np.broadcast_to(self.scales, (M,))[None, :]

    def fit(self, *args, **kwargs) -> float:
        return 0.0


def measure(entry: str, replicates: int, warmup: int, train: int, seed: int,
            critic_kwargs: dict | None = None, oracle: int = 0) -> dict[str, np.ndarray]:
    experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
    env = experiment.make_env(seed)
    extra = {"critic_kwargs": critic_kwargs} if critic_kwargs else {}
    model = experiment.make_model(env, seed=seed, device="cpu", baseline="critic", **extra)
    if train:
        model.learn(train * model.n_steps * env.num_envs)
    for _ in range(warmup):  # fit the critics at this θ
        model.collect_round()
        model.learner_step()
    baselines = BASELINES + (("oracle",) if oracle else ())
    grads: dict[str, list[np.ndarray]] = {b: [] for b in baselines}
    critics, values = model.critics, OracleValues(model, env, oracle) if oracle else None
    for _ in range(replicates):
        model.collect_round()
        for baseline in BASELINES:  # the critic last: its step fits V_m after the gradient is taken
            model.baseline = "critic" if baseline.startswith("critic") else baseline
            model.critics.leave_one_out = baseline == "critic"
            alone = baseline == "critic alone"
            if alone:  # the same V_m as the last variant: no fit here (fit once per rollout, in "critic")
                model.critics.n_epochs, epochs = 0, model.critics.n_epochs
                scale = model.critics.scale.clone()
            grads[baseline].append(model.learner_step().fresh.double().numpy())
            if alone:
                model.critics.n_epochs = epochs
                model.critics.scale.copy_(scale)
        if oracle:
            model.critics = values
            grads["oracle"].append(model.learner_step().fresh.double().numpy())
            model.critics = critics
    variance, signal = {}, None
    for baseline in BASELINES:
        g = np.stack(grads[baseline])  # (R, M, P)
        mean = g.mean(axis=0)
        variance[baseline] = ((g - mean) ** 2).sum(axis=2).sum(axis=0) / (replicates - 1)  # (M,) tr Var ĝ_m
        signal = (mean**2).sum(axis=1) - variance[baseline] / replicates  # the critic's, the last one
    if oracle:
        g = np.stack(grads["oracle"])
        variance["oracle"] = ((g - g.mean(axis=0)) ** 2).sum(axis=2).sum(axis=0) / (replicates - 1)
    return {b: np.stack([signal, v, signal / v]) for b, v in variance.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--entries", nargs="+", default=list(ENTRIES))
    parser.add_argument("--replicates", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=50, help="rollouts that fit the critics before measuring")
    parser.add_argument("--train", type=int, default=0, help="PG iterations (critic baseline) before measuring")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--critic-epochs", type=int, default=None, help="critic_kwargs n_epochs (default: the entry's)")
    parser.add_argument("--critic-lr", type=float, default=None, help="critic_kwargs learning_rate")
    parser.add_argument("--critic", nargs="+", default=[], metavar="KEY:VALUE",
                        help="further critic_kwargs, values read as YAML (e.g. time_left:false)")
    parser.add_argument("--oracle", type=int, default=0, metavar="C",
                        help="also the exact-V^π baseline, by C continuations per visited state (0: not measured)")
    args = parser.parse_args()
    critic_kwargs = {k: v for k, v in (("n_epochs", args.critic_epochs), ("learning_rate", args.critic_lr))
                     if v is not None}
    for item in args.critic:
        key, _, value = item.partition(":")
        critic_kwargs[key] = yaml.safe_load(value)
    th.set_num_threads(1)
    print(f"R = {args.replicates} replicates, critics warmed up on {args.warmup} rollouts, θ after {args.train} "
          f"PG iterations, critic_kwargs {critic_kwargs or 'of the entry'}; per learner m: ‖E ĝ_m‖², tr Var ĝ_m, SNR")
    print("| entry | m | ‖E ĝ_m‖² | tr Var none | tr Var leave-one-out | tr Var critic alone | tr Var critic | "
          "SNR none | SNR leave-one-out | SNR critic | SNR gain vs none | vs leave-one-out |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for entry in args.entries:
        start = time.time()
        result = measure(entry, args.replicates, args.warmup, args.train, args.seed, critic_kwargs, args.oracle)
        if args.oracle:
            oracle = result["oracle"][1]
            for m in range(result["none"].shape[1]):
                print(f"| {entry} | {m} | oracle V^π (C = {args.oracle}) | tr Var {oracle[m]:.4g} | SNR "
                      f"{result['critic'][0, m] / oracle[m]:.2g} | vs leave-one-out "
                      f"{result['leave_one_out'][1, m] / oracle[m]:.2f}x | vs critic "
                      f"{result['critic'][1, m] / oracle[m]:.2f}x |", flush=True)
        for m in range(result["none"].shape[1]):
            var = {b: result[b][1, m] for b in BASELINES}
            snr = {b: result[b][2, m] for b in BASELINES}
            print(f"| {entry} | {m} | {result['critic'][0, m]:.3g} | {var['none']:.4g} | {var['leave_one_out']:.4g} "
                  f"| {var['critic alone']:.4g} | {var['critic']:.4g} | {snr['none']:.2g} | {snr['leave_one_out']:.2g} "
                  f"| {snr['critic']:.2g} "
                  f"| {var['none'] / var['critic']:.1f}x | {var['leave_one_out'] / var['critic']:.1f}x |", flush=True)
        print(f"<!-- {entry}: {time.time() - start:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()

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

    python benchmarks/bench_gradient_snr.py [--entries coopnav-parallel-M2 ...] [--replicates 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th

from sb3_lapg.config import load_experiment
from sb3_lapg.resources import packaged_config

ENTRIES = ("coopnav-parallel-M2-critic", "coopnav-parallel-M5-critic", "coopnav-multiagent-M2-critic",
           "coopnav-multiagent-M5-critic")
BASELINES = ("none", "leave_one_out", "critic alone", "critic")  # "critic": with the residuals' leave-one-out


def measure(entry: str, replicates: int, warmup: int, train: int, seed: int,
            critic_kwargs: dict | None = None) -> dict[str, np.ndarray]:
    experiment = load_experiment(packaged_config("distpg"), entry, "distpg")
    env = experiment.make_env(seed)
    extra = {"critic_kwargs": critic_kwargs} if critic_kwargs else {}
    model = experiment.make_model(env, seed=seed, device="cpu", baseline="critic", **extra)
    if train:
        model.learn(train * model.n_steps * env.num_envs)
    for _ in range(warmup):  # fit the critics at this θ
        model.collect_round()
        model.learner_step()
    grads: dict[str, list[np.ndarray]] = {b: [] for b in BASELINES}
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
    variance, signal = {}, None
    for baseline in BASELINES:
        g = np.stack(grads[baseline])  # (R, M, P)
        mean = g.mean(axis=0)
        variance[baseline] = ((g - mean) ** 2).sum(axis=2).sum(axis=0) / (replicates - 1)  # (M,) tr Var ĝ_m
        signal = (mean**2).sum(axis=1) - variance[baseline] / replicates  # the critic's, the last one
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
    args = parser.parse_args()
    critic_kwargs = {k: v for k, v in (("n_epochs", args.critic_epochs), ("learning_rate", args.critic_lr))
                     if v is not None}
    th.set_num_threads(1)
    print(f"R = {args.replicates} replicates, critics warmed up on {args.warmup} rollouts, θ after {args.train} "
          f"PG iterations, critic_kwargs {critic_kwargs or 'of the entry'}; per learner m: ‖E ĝ_m‖², tr Var ĝ_m, SNR")
    print("| entry | m | ‖E ĝ_m‖² | tr Var none | tr Var leave-one-out | tr Var critic alone | tr Var critic | "
          "SNR none | SNR leave-one-out | SNR critic | SNR gain vs none | vs leave-one-out |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for entry in args.entries:
        start = time.time()
        result = measure(entry, args.replicates, args.warmup, args.train, args.seed, critic_kwargs)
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

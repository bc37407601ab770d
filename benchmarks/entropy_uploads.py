"""Upload fraction of LAPG (package defaults) on CartPole-v1 with ent_coef = 0 and 0.01 (docs/algorithms.md,
Entropy bonus): the innovation then includes the change of the entropy term, so the uploads can change only where
that change is not negligible; also the bonus's share of the gradient at the first iteration. A few seeds, short:
an indication, not a sweep.

    python benchmarks/entropy_uploads.py --timesteps 50000 --seeds 0 1 2
    python benchmarks/entropy_uploads.py --timesteps 50000 --seeds 0 --ent-coefs 0.1 1.0
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from stable_baselines3.common.logger import Logger

from sb3_lapg import LAPG
from sb3_lapg.common import gradients


def bonus_share(ent_coef: float, seed: int) -> float:
    """‖Σ_m bonus_m‖ / ‖Σ_m (∇̂_m − bonus_m)‖ at the first iteration: the entropy term against the policy gradient."""
    model = LAPG("MlpPolicy", "CartPole-v1", ent_coef=ent_coef, seed=seed)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.collect_round()
    step = model.learner_step()
    bonus = gradients.learner_means(gradients.entropy_gradients(model.policy, model._setting.entropy, step.batch),
                                    step.batch, model.n_learners)[0]
    return float(bonus.sum(0).norm() / (step.fresh - bonus).sum(0).norm())


def run(ent_coef: float, timesteps: int, seed: int) -> dict[str, float]:
    model = LAPG("MlpPolicy", "CartPole-v1", ent_coef=ent_coef, seed=seed)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(timesteps)
    ledger = model.communication
    returns = np.asarray(ledger.mean_returns)
    return {"ent_coef": ent_coef, "iterations": ledger.n_iterations, "upload_fraction": ledger.upload_fraction,
            "uploads": ledger.total_uploads, "last_5_return": float(np.mean(returns[-5:])),
            "seconds": time.perf_counter() - start}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--ent-coefs", type=float, nargs="+", default=[0.01], help="the variants, after ent_coef=0")
    args = parser.parse_args()
    for ent_coef in args.ent_coefs:
        print(f"ent_coef={ent_coef}: bonus / policy gradient, iteration 1: {bonus_share(ent_coef, args.seeds[0]):.3g}",
              flush=True)
    for seed in args.seeds:
        for ent_coef in (0.0, *args.ent_coefs):  # the package default first, the variants as labelled rows
            row = run(ent_coef, args.timesteps, seed)
            print(f"seed={seed}, " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                              for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()

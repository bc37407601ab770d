"""Upload fraction of LAPG (package defaults) on CartPole-v1 with ent_coef = 0 and 0.01 (docs/algorithms.md,
Entropy bonus): the innovation then includes the change of the entropy term, so uploads can only be more frequent
where that change is not negligible. A few seeds, short: an indication, not a sweep.

    python benchmarks/entropy_uploads.py --timesteps 50000 --seeds 0 1 2
    python benchmarks/entropy_uploads.py --timesteps 50000 --seeds 0 --ent-coefs 0.1 1.0
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from sb3_lapg import LAPG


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
    for seed in args.seeds:
        for ent_coef in (0.0, *args.ent_coefs):  # the package default first, the variants as labelled rows
            row = run(ent_coef, args.timesteps, seed)
            print(f"seed={seed}, " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                              for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()

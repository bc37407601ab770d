"""The figures of docs/results/workflow/: a user's workflow with the CLI, end to end (about 3 min on one core).

Usage (from the repository root)::

    python experiments/workflow_figures.py                      # writes docs/results/workflow/
    python experiments/workflow_figures.py --out /tmp/workflow  # anywhere else

It runs ``sb3-lapg compare`` (DistPG and LAPG, the packaged ``CartPole-v1`` entry: 5 learners with reward scales
1, 0.5, 0.2, 0.1, 0.05, a budget of 20 iterations, seeds 0 and 1, ``--jobs 2``), then ``sb3-lapg report`` and
``sb3-lapg plot``: the return against iterations, environment steps and uploads, the upload raster and the
trigger's two sides of every (algorithm, seed 0). The runs are trained into ``<out>/runs`` (git-ignored below
docs/results/workflow); the table and the figures are what is committed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time

from sb3_lapg.cli import main

ITERATIONS, N_ENVS, N_STEPS = 20, 5, 1000


def run(out: str, jobs: int) -> int:
    runs = os.path.join(out, "runs")
    start = time.perf_counter()
    common = ["--env", "CartPole-v1", "--seed", "0", "1", "-f", runs, "-n", str(ITERATIONS * N_ENVS * N_STEPS),
              "--log-every", "5", "--jobs", str(jobs)]
    if main(["compare", *common, "--overwrite"]) != 0:
        return 1
    if main(["report", "-f", runs, "-o", os.path.join(out, "table.md")]) != 0:
        return 1
    figures = os.path.join(out, "figures")
    shutil.rmtree(figures, ignore_errors=True)
    if main(["plot", "-f", runs, "-o", figures, "--format", "png", "--window", "3"]) != 0:
        return 1
    print(f"{time.perf_counter() - start:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join("docs", "results", "workflow"))
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    sys.exit(run(args.out, args.jobs))

"""Golden torchrun checkpoints, recorded by the release before the rule refactor (commit 853f5a1):

    git worktree add /tmp/old 853f5a1 && PYTHONPATH=/tmp/old python tests/golden/make_old_checkpoints.py OUT

writes, for three variants, a simulated run's folder stopped after 3 of 6 iterations (checkpoint.zip, traffic.csv,
sb3/progress.csv; copied into tests/golden/files/torchrun/) and the θ and upload pattern of the uninterrupted run
(checkpoint_traces.npz). tests/test_golden.py resumes each folder with today's code and compares bit for bit."""
import os
import shutil
import sys

import numpy as np
import torch as th

import sb3_lapg
from sb3_lapg.torchrun import build_config, simulate

print("sb3_lapg from", sb3_lapg.__file__)
out = sys.argv[1]
th.set_num_threads(1)
VARIANTS = {
    "ckpt-lapg-default": ("lapg", ["n_steps=64"]),
    "ckpt-lapg-paper": ("lapg", ["n_steps=64", "innovation=stale", "upload=fresh", "baseline=false", "xi=1"]),
    "ckpt-distpg": ("distpg", ["n_steps=64"]),
}
traces = {}
for name, (algo, hp) in VARIANTS.items():
    def config(logdir, algo=algo, hp=hp, **o):
        return build_config(algo=algo, env_id="CartPole-v1", n_learners=2, n_timesteps=2 * 64 * 6, seed=3,
                            conf_file=None, config_name=None, hp=hp, logdir=logdir, **o)
    straight = simulate(config(os.path.join(out, "tmp", name, "straight")))
    stopped = os.path.join(out, name)
    simulate(config(stopped), stop_after=3)
    model = straight.controller.model
    traces[f"{name}/theta"] = model.parameter_vector().cpu().numpy()
    traces[f"{name}/uploads"] = np.asarray(model.communication.uploads, dtype=bool)
shutil.rmtree(os.path.join(out, "tmp"))
np.savez_compressed(os.path.join(out, "checkpoint_traces.npz"), **traces)
print(sorted(os.listdir(out)), [os.listdir(os.path.join(out, n)) for n in VARIANTS])

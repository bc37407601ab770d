"""Golden traces: what the algorithms do on fixed seeds, recorded once and compared bit for bit ever after.

``python -m tests.golden.traces`` (from the repository root) records, for every rule variant (stale / same-sample
test × fresh / window-mean upload × critic / no baseline, the paper's σ² and staleness options, and DistPG), in the
parallel and the multi-agent setting:

- ``train()``: θ after 20 iterations, the upload pattern, the ledger's bytes, the lagged gradients and the rule's
  state;
- the torchrun simulation (:func:`sb3_lapg.torchrun.simulate`, the controller and learner code without a transport):
  θ, the upload pattern and the bytes counted on the wire;
- old files: ``model.zip`` files saved after 10 iterations by the release that recorded them, and θ after loading
  each and continuing 5 more iterations, so that a refactor is checked against files it did not write.

Refactors must leave every trace bit-identical (``tests/test_golden.py``). Re-record only for a change that is
meant to change results, and say so in the changelog.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

HERE = os.path.dirname(os.path.abspath(__file__))
TRACES = os.path.join(HERE, "traces.npz")
FILES = os.path.join(HERE, "files")
ITERATIONS = 20

#: rule variants: (name, algorithm, keyword arguments)
RULES: list[tuple[str, str, dict[str, Any]]] = [
    *[(f"lapg-{inn}-{up}-{'critic' if base == 'critic' else 'none'}", "lapg",
       {"innovation": inn, "upload": up, "baseline": base, **({"is_clip": 5.0} if inn == "same_sample" else {})})
      for inn in ("stale", "same_sample") for up in ("fresh", "window_mean") for base in ("critic", False)],
    ("lapg-paper-batch-sigma2", "lapg", {"innovation": "stale", "upload": "fresh", "baseline": False,
                                         "sigma2": "batch", "sigma2_coef": 0.5, "movement": "step", "xi": 1.0}),
    ("lapg-default-staleness", "lapg", {"max_staleness": 3, "xi": 1.0, "baseline": True}),
    ("distpg-critic", "distpg", {"baseline": "critic"}),
    ("distpg-none", "distpg", {"baseline": False}),
]
SETTINGS = ("parallel", "multi_agent")


def make_env(setting: str) -> Any:
    if setting == "parallel":
        from sb3_lapg.wrappers import make_learner_vec_env

        return make_learner_vec_env("CartPole-v1", 3, reward_scales=[1.0, 0.5, 0.2],
                                    env_kwargs=dict(max_episode_steps=50), seed=0)
    from sb3_lapg.envs import cooperative_navigation_v0

    return cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=10, reward_coefs=[1.0, 0.5])


def make_model(algo: str, setting: str, kwargs: dict[str, Any]) -> Any:
    from sb3_lapg import LAPG, DistPG

    cls = LAPG if algo == "lapg" else DistPG
    policy = "MlpPolicy" if setting == "parallel" else "MultiAgentPolicy"
    n_steps = 100 if setting == "parallel" else 20
    # n_episodes=None: the fixed n_steps sampling these traces were recorded with (the default before "auto")
    return cls(policy, make_env(setting), n_steps=n_steps, seed=0, policy_kwargs=dict(net_arch=[16, 16]),
               **{"n_episodes": None, **kwargs})


def _run_trace(model: Any) -> dict[str, np.ndarray]:
    ledger = model.communication
    return {
        "theta": model.parameter_vector().cpu().numpy(),
        "uploads": np.asarray(ledger.uploads, dtype=bool),
        "bytes": np.asarray([ledger.bytes_uploaded], dtype=np.int64),
        "lagged": model.lagged_gradients.cpu().numpy(),
        "rule_state": np.asarray(model.rule.state_vector(), dtype=np.float64),
    }


def train_trace(algo: str, setting: str, kwargs: dict[str, Any]) -> dict[str, np.ndarray]:
    model = make_model(algo, setting, kwargs)
    model.learn(model.n_steps * model.env.num_envs * ITERATIONS)
    assert model.communication.n_iterations == ITERATIONS
    return _run_trace(model)


#: the torchrun simulation's variants: (name, algorithm, --hp items)
#: (``n_episodes=null``: the fixed n_steps sampling they were recorded with, the default before "auto")
SIMULATIONS: list[tuple[str, str, list[str]]] = [
    ("sim-lapg-default", "lapg", ["n_steps=64", "n_episodes=null"]),
    ("sim-lapg-paper", "lapg", ["n_steps=64", "innovation=stale", "upload=fresh", "baseline=false", "xi=1",
                                "n_episodes=null"]),
    ("sim-lapg-same-sample-fresh", "lapg", ["n_steps=64", "upload=fresh", "xi=0.1", "is_clip=5", "n_episodes=null"]),
    ("sim-distpg", "distpg", ["n_steps=64", "n_episodes=null"]),
]


def simulate_trace(algo: str, hp: list[str], logdir: str) -> dict[str, np.ndarray]:
    from sb3_lapg.torchrun import build_config, simulate

    config = build_config(algo=algo, env_id="CartPole-v1", n_learners=2, n_timesteps=2 * 64 * 8, seed=3,
                          conf_file=None, config_name=None, hp=hp, logdir=logdir)
    result = simulate(config)
    model = result.controller.model
    trace = _run_trace(model)
    trace["wire_bytes"] = np.asarray([sum(t.bytes_up + t.bytes_down for t in result.traffic)], dtype=np.int64)
    return trace


#: the old-file fixtures: (name, algorithm, setting, keyword arguments)
OLD_FILES: list[tuple[str, str, str, dict[str, Any]]] = [
    ("lapg-default-parallel", "lapg", "parallel", {}),
    ("lapg-paper-parallel", "lapg", "parallel", {"innovation": "stale", "upload": "fresh", "baseline": False}),
    ("lapg-default-multi_agent", "lapg", "multi_agent", {}),
    ("distpg-default-parallel", "distpg", "parallel", {}),
]


def continue_from_file(algo: str, setting: str, path: str) -> Any:
    from sb3_lapg import LAPG, DistPG

    cls = LAPG if algo == "lapg" else DistPG
    model = cls.load(path, env=make_env(setting))
    model.learn(model.n_steps * model.env.num_envs * 5, reset_num_timesteps=False)
    return model


def record_all(progress: Callable[[str], None] = print) -> dict[str, np.ndarray]:
    th.set_num_threads(1)
    traces: dict[str, np.ndarray] = {}

    def put(name: str, trace: dict[str, np.ndarray]) -> None:
        for key, value in trace.items():
            traces[f"{name}/{key}"] = value
        progress(name)

    for setting in SETTINGS:
        for name, algo, kwargs in RULES:
            put(f"train/{setting}/{name}", train_trace(algo, setting, kwargs))
    with tempfile.TemporaryDirectory() as tmp:
        for name, algo, hp in SIMULATIONS:
            put(name, simulate_trace(algo, hp, os.path.join(tmp, name)))
    os.makedirs(FILES, exist_ok=True)
    for name, algo, setting, kwargs in OLD_FILES:
        model = make_model(algo, setting, kwargs)
        model.learn(model.n_steps * model.env.num_envs * 10)
        path = os.path.join(FILES, f"{name}.zip")
        model.save(path)
        put(f"file/{name}", _run_trace(continue_from_file(algo, setting, path)))
    return traces


if __name__ == "__main__":
    import importlib.metadata

    traces = record_all()
    traces["meta/versions"] = np.asarray([f"{p} {importlib.metadata.version(p)}" for p in
                                          ("torch", "stable-baselines3", "numpy", "gymnasium")])
    np.savez_compressed(TRACES, **traces)
    print(f"wrote {len(traces)} arrays to {TRACES}")
    shutil.rmtree(os.path.join(HERE, "__pycache__"), ignore_errors=True)

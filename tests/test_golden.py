"""The algorithms do today exactly what they did when the golden traces were recorded (``tests/golden/traces.py``):
θ, upload patterns, bytes, lagged gradients and rule state, bit for bit, for every rule variant in both settings,
in ``train()`` and in the torchrun simulation, and for model files saved by an earlier release, loaded and trained
on. A refactor that changes any number fails here."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
import torch as th

from tests.golden import traces as golden

RECORDED = dict(np.load(golden.TRACES))


@pytest.fixture(autouse=True)
def _one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)  # as recorded: reductions in the same order
    warnings.filterwarnings("ignore", message=".*belong to an episode cut by the end of the rollout.*")
    yield
    th.set_num_threads(threads)


def _same(name: str, trace: dict[str, np.ndarray]) -> None:
    for key, value in trace.items():
        expected = RECORDED[f"{name}/{key}"]
        assert value.shape == expected.shape and value.dtype == expected.dtype, (name, key)
        if not np.array_equal(value, expected):
            diff = np.abs(value.astype(np.float64) - expected.astype(np.float64)).max()
            pytest.fail(f"{name}: {key} differs from the golden trace (largest difference {diff:.3g})")


def test_the_uploads_recorded_include_skips() -> None:
    """The traces exercise the rule: some iterations skip uploads, where the rule can skip."""
    for setting in golden.SETTINGS:
        for name, algo, _ in golden.RULES:
            uploads = RECORDED[f"train/{setting}/{name}/uploads"]
            assert uploads.shape[0] == golden.ITERATIONS and uploads[0].all()
            assert uploads.all() if algo == "distpg" else not uploads.all(), (setting, name)


@pytest.mark.parametrize("setting", golden.SETTINGS)
@pytest.mark.parametrize(("name", "algo", "kwargs"), golden.RULES, ids=[r[0] for r in golden.RULES])
def test_train_matches_the_golden_trace(setting: str, name: str, algo: str, kwargs: dict) -> None:
    _same(f"train/{setting}/{name}", golden.train_trace(algo, setting, kwargs))


@pytest.mark.parametrize(("name", "algo", "hp"), golden.SIMULATIONS, ids=[s[0] for s in golden.SIMULATIONS])
def test_torchrun_simulation_matches_the_golden_trace(name: str, algo: str, hp: list[str], tmp_path) -> None:
    _same(name, golden.simulate_trace(algo, hp, str(tmp_path / name)))


@pytest.mark.parametrize(("name", "algo", "setting", "kwargs"), golden.OLD_FILES, ids=[f[0] for f in golden.OLD_FILES])
def test_an_old_model_file_loads_and_continues_as_recorded(name: str, algo: str, setting: str, kwargs: dict) -> None:
    path = os.path.join(golden.FILES, f"{name}.zip")
    _same(f"file/{name}", golden._run_trace(golden.continue_from_file(algo, setting, path)))


CHECKPOINTS = dict(np.load(os.path.join(golden.HERE, "checkpoint_traces.npz")))
#: the variants of tests/golden/make_old_checkpoints.py
#: (``n_episodes=null``: the fixed n_steps sampling of that release, the default before "auto"; a checkpoint of a
#: release before it is resumed with its own sampling only when asked for, see test_distributed)
CHECKPOINT_RUNS = {"ckpt-lapg-default": ("lapg", ["n_steps=64", "n_episodes=null"]),
                   "ckpt-lapg-paper": ("lapg", ["n_steps=64", "innovation=stale", "upload=fresh", "baseline=false",
                                                "xi=1", "n_episodes=null"]),
                   "ckpt-distpg": ("distpg", ["n_steps=64", "n_episodes=null"])}


@pytest.mark.parametrize("name", sorted(CHECKPOINT_RUNS))
def test_an_old_torchrun_checkpoint_resumes_as_the_old_release_ran(name: str, tmp_path) -> None:
    """A torchrun checkpoint written by the release before the rule refactor, stopped after 3 of 6 iterations, resumed
    by today's code: θ and the upload pattern end where the old release's uninterrupted run ended."""
    import shutil

    from sb3_lapg.torchrun import build_config, simulate

    logdir = tmp_path / name
    shutil.copytree(os.path.join(golden.FILES, "torchrun", name), logdir)
    algo, hp = CHECKPOINT_RUNS[name]
    config = build_config(algo=algo, env_id="CartPole-v1", n_learners=2, n_timesteps=2 * 64 * 6, seed=3,
                          conf_file=None, config_name=None, hp=hp, logdir=str(logdir), resume=True)
    model = simulate(config).controller.model
    assert model.communication.n_iterations == 6
    assert np.array_equal(model.parameter_vector().cpu().numpy(), CHECKPOINTS[f"{name}/theta"])
    assert np.array_equal(np.asarray(model.communication.uploads, dtype=bool), CHECKPOINTS[f"{name}/uploads"])


def test_files_carry_their_version_and_a_newer_one_is_refused(tmp_path) -> None:
    """The old fixtures are version 1 (no ``file_version``): loaded through sb3_lapg.common.legacy.upgrade; what this
    release saves is version 2; a file of a newer release is refused in one line that names the field."""
    import json
    import zipfile

    from sb3_lapg import LAPG
    from sb3_lapg.common.legacy import FILE_VERSION

    old = os.path.join(golden.FILES, "lapg-paper-parallel.zip")
    saved = json.loads(zipfile.ZipFile(old).read("data"))
    assert "file_version" not in saved
    model = LAPG.load(old)
    assert model.innovation == "stale" and model.upload == "fresh"  # as it was trained
    assert all(getattr(model, k) == saved[k] for k in ("D", "xi", "sigma2_coef", "movement", "innovation", "upload"))
    model.save(tmp_path / "new.zip")
    data = json.loads(zipfile.ZipFile(tmp_path / "new.zip").read("data"))
    assert data["file_version"] == FILE_VERSION == 2 and data["xi"] == model.xi and data["innovation"] == "stale"
    with pytest.raises(ValueError, match=r"^file_version=3 is not one this release reads \(1 to 2\)"):
        LAPG.load(tmp_path / "new.zip", custom_objects={"file_version": 3})

"""What a model keeps and refuses: its class, its lazy state, its learners; comm/* logged without a callback;
whole-episode collection; warnings that fit the settings; a ledger whose per-iteration cost does not grow."""

from __future__ import annotations

import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.ledger import CommunicationLedger


def trained(model_class, tmp_path, n_envs: int = 4):
    # n_episodes=None: exactly n_steps per iteration, so that the budgets below count iterations
    model = model_class("MlpPolicy", make_vec_env("CartPole-v1", n_envs=n_envs, seed=0), n_steps=20, n_episodes=None,
                        seed=0)
    model.learn(20 * n_envs * 2)
    path = tmp_path / "model.zip"
    model.save(path)
    return model, path


@pytest.mark.parametrize(("saved", "loader"), [(LAPG, DistPG), (DistPG, LAPG)])
def test_the_other_class_refuses_the_file(saved, loader, tmp_path) -> None:
    _, path = trained(saved, tmp_path)
    with pytest.raises(ValueError, match=f"holds a {saved.__name__} model; load it with {saved.__name__}.load"):
        loader.load(path)


def strip_member(path, member: str, out) -> None:
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            if item.filename != member:
                dst.writestr(item, src.read(item.filename))


def test_missing_lagged_gradients_are_an_error(tmp_path) -> None:
    _, path = trained(LAPG, tmp_path)
    strip_member(path, "pytorch_variables.pth", tmp_path / "cut.zip")
    with pytest.raises(ValueError, match="lacks its lagged gradients"):
        LAPG.load(tmp_path / "cut.zip")


def test_missing_ledger_is_an_error(tmp_path) -> None:
    import json

    _, path = trained(LAPG, tmp_path)
    with zipfile.ZipFile(path) as src:
        data = json.loads(src.read("data"))
    del data["communication"]
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp_path / "cut.zip", "w") as dst:
        for item in src.infolist():
            dst.writestr(item, json.dumps(data) if item.filename == "data" else src.read(item.filename))
    with pytest.raises(ValueError, match="lacks its communication ledger"):
        LAPG.load(tmp_path / "cut.zip")


@pytest.mark.parametrize("model_class", [LAPG, DistPG])
def test_a_four_learner_model_evaluates_on_one_env_but_does_not_train_there(model_class, tmp_path) -> None:
    model, path = trained(model_class, tmp_path, n_envs=4)
    one = make_vec_env("CartPole-v1", n_envs=1, seed=1)
    loaded = model_class.load(path, env=one)
    assert th.equal(loaded.parameter_vector(), model.parameter_vector()) and loaded.n_learners == 4
    mean, _ = evaluate_policy(loaded, one, n_eval_episodes=3)
    assert mean > 0
    with pytest.raises(ValueError, match="trained with 4 learners; the env gives 1"):
        loaded.learn(100)
    again = model_class.load(path, env=make_vec_env("CartPole-v1", n_envs=4, seed=1))
    again.learn(20 * 4, reset_num_timesteps=False)
    assert again.communication.n_iterations == 3


def test_comm_scalars_reach_tensorboard_without_a_callback(tmp_path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=20, seed=0,
                 tensorboard_log=str(tmp_path), n_episodes=None)  # exactly n_steps: the budget is 4 iterations
    model.learn(20 * 3 * 4)
    events = EventAccumulator(str(next(tmp_path.glob("LAPG_*")))).Reload()
    tags = events.Tags()["scalars"]
    for tag in ("comm/total_uploads", "comm/uploads", "comm/upload_fraction", "comm/learner_2/uploads"):
        assert tag in tags, tags
    totals = [e.value for e in events.Scalars("comm/total_uploads")]
    assert len(totals) == 4 and totals[-1] == model.communication.total_uploads  # the last iteration included


def test_n_episodes_collects_exactly_n_whole_episodes() -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=2000, n_episodes=4, seed=0)
    model.collect_round()
    step = model.learner_step()
    assert list(step.batch.n_episodes) == [4, 4, 4]
    starts = model.rollout_buffer.episode_starts
    assert starts.shape[0] < 2000  # stopped once every learner had its 4 episodes
    ended = model.rollout_buffer.rewards.shape[0]
    assert model.num_timesteps == 3 * ended
    with pytest.raises(ValueError, match="n_episodes=0 is invalid"):
        DistPG("MlpPolicy", "CartPole-v1", n_episodes=0)


def test_auto_collects_whole_episodes_past_n_steps_and_sizes_the_next_iteration() -> None:
    """The default: N_i fixed before the iteration (n_steps // T at the first), every kept episode whole, the buffer
    grown past n_steps when the episodes need it, the next N_i = n_steps / the mean length; saved with the model."""
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=30, seed=0)
    assert model.n_episodes == "auto" and list(model.episode_targets(3)) == [1, 1, 1]  # 30 // 500 → at least 1
    model.episode_lengths = [10.0, 15.0, 60.0]
    targets = model.episode_targets(3)
    assert list(targets) == [3, 2, 1]
    model.collect_round()
    step = model.learner_step()
    assert list(step.batch.n_episodes) == list(targets)
    buffer = model.rollout_buffer
    from sb3_lapg.common.estimators import episode_ids
    ids, _ = episode_ids(buffer.episode_starts, model.rollout_last_dones)
    for column, n in enumerate(targets):  # the first n episodes, whole (each ends with done), then nothing kept
        kept = np.flatnonzero(ids[:, column] >= 0)
        assert len(set(ids[kept, column])) == n and kept[0] == 0 and (np.diff(kept) == 1).all()
        assert model.episode_lengths[column] == pytest.approx(len(kept) / n)
    assert model.rollout_cap(targets, 30) == 3 * 500  # room for N episodes of the time limit
    model.episode_lengths = [float("nan"), 1.0, 1.0]
    with pytest.raises(ValueError, match=r"episode_lengths=\[nan, 1.0, 1.0\] is invalid"):
        model.episode_targets(3)
    with pytest.raises(ValueError, match="n_episodes='sometimes' is invalid: allowed are 'auto'"):
        DistPG("MlpPolicy", "CartPole-v1", n_episodes="sometimes")


def test_auto_episode_lengths_travel_in_the_local_state_and_the_file(tmp_path) -> None:
    """A torchrun learner's mean episode length is part of its local state (checkpoints, resume); a model file keeps
    every sub-env's."""
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=40, seed=0, baseline=False)
    fixed = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=40, seed=0, baseline=False,
                   n_episodes=None)
    assert model.local_state_size == fixed.local_state_size + 1
    model.learn(200)
    lengths = list(model.episode_lengths)
    state = model.local_state_vector(1)
    assert float(state[-1]) == lengths[1]
    other = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=1), n_steps=40, seed=1, baseline=False)
    other.load_local_state(state, member=0)
    assert other.episode_lengths == [lengths[1], 0.0] and list(other.episode_targets(2))[1] == 1  # 0: first rule
    bad = state.clone()
    bad[-1] = -3.0
    with pytest.raises(ValueError, match="mean episode length -3.0 is not in"):
        other.check_local_state(bad)
    model.save(tmp_path / "m.zip")
    assert DistPG.load(tmp_path / "m.zip").episode_lengths == lengths


def test_n_episodes_warns_when_the_cap_is_too_small() -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=30, n_episodes=5, seed=0)
    with pytest.warns(UserWarning, match="completed only"):
        model.collect_round()


def test_a_rollout_without_a_whole_episode_warns_once_pointing_at_user_code() -> None:
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=5, seed=0, n_episodes=None)
    with pytest.warns(UserWarning, match="completed no episode") as record:
        model.learn(5 * 2 * 3)
    assert len([w for w in record if "completed no episode" in str(w.message)]) == 1
    assert record[0].filename == __file__


def test_stale_warning_advice_fits_sigma2() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=6), n_steps=100, sigma2=1e12, seed=6,
                 n_episodes=None)
    with pytest.warns(UserWarning, match="lower xi or D") as record:
        model.learn(100 * 2 * 22)
    assert all("sigma2='batch'" not in str(w.message) for w in record)


def test_long_runs_do_not_restack_the_ledger(monkeypatch) -> None:
    """Per-iteration bookkeeping uses running totals: the (iterations, M) array is never built while training."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=10, seed=0, n_episodes=None)

    def refuse(self):
        raise AssertionError("ledger.uploads stacked during training")

    monkeypatch.setattr(CommunicationLedger, "uploads", property(refuse))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(10 * 2 * 5)
    assert model.communication.total_uploads >= 2 and model.communication.n_iterations == 5


def test_ledger_totals_equal_the_stacked_masks() -> None:
    ledger = CommunicationLedger(3, 10)
    rng = np.random.default_rng(0)
    masks = rng.random((50, 3)) < 0.4
    for k, mask in enumerate(masks):
        ledger.record(mask, k)
    assert ledger.total_uploads == masks.sum() and np.array_equal(ledger.uploads_per_learner, masks.sum(0))
    rows = list(ledger.csv_rows(10))
    assert rows[0][0] == 11 and rows[-1][4] == masks.sum() and rows[0][4] == masks[:11].sum()
    silent = 0
    for row in masks[::-1]:
        if row.any():
            break
        silent += 1
    assert ledger.iterations_since_any_upload() == silent


def test_a_pettingzoo_conversion_as_parallel_learners_warns() -> None:
    """A SuperSuit-made VecEnv (agents x copies sub-envs) given to MlpPolicy silently meant independent learners."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    class SB3VecEnvWrapper(DummyVecEnv):  # stands for SuperSuit's class of that name (SuperSuit is not a dependency)
        pass

    SB3VecEnvWrapper.__module__ = "supersuit.vector.sb3_vector_wrapper"
    import gymnasium as gym

    env = SB3VecEnvWrapper([lambda: gym.make("CartPole-v1") for _ in range(4)])
    with pytest.warns(UserWarning, match="comes from a PettingZoo conversion") as record:
        LAPG("MlpPolicy", env, n_steps=10)
    assert record[0].filename == __file__
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), n_steps=10)  # an ordinary VecEnv: no warning


def test_per_learner_diagnostics_reach_tensorboard(tmp_path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=100, seed=0, sigma2="batch",
                 sigma2_coef=0.0, tensorboard_log=str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(100 * 2 * 3)
    events = EventAccumulator(str(next(tmp_path.glob("LAPG_*")))).Reload()
    tags = set(events.Tags()["scalars"])
    for m in range(2):
        for tag in ("comm/learner_{m}/staleness", "train/learner_{m}/innovation_sq", "train/learner_{m}/threshold",
                    "train/learner_{m}/gradient_snr"):
            assert tag.format(m=m) in tags, (tag, sorted(tags))
    staleness = [e.value for e in events.Scalars("comm/learner_1/staleness")]
    uploads = model.communication.uploads[:, 1]
    expected, age = [], 0
    for uploaded in uploads:
        age = 0 if uploaded else age + 1
        expected.append(age)
    assert staleness == expected and np.array_equal(model.communication.staleness[1], expected[-1])


def test_a_torchrun_checkpoint_of_an_earlier_release_resumes_only_with_its_fixed_n_steps() -> None:
    """Fingerprints written before the whole-episode default have no ``n_episodes``: they sampled a fixed n_steps
    (unless their hyper-parameters named n_episodes), so a resume must ask for it (``n_episodes:null``)."""
    from sb3_lapg.config import ConfigError
    from sb3_lapg.torchrun.controller import _check_same_run

    old = {"algo": "'lapg'", "hyperparams": "{'n_steps': 64, 'xi': 1}"}
    same = {"algo": "'lapg'", "hyperparams": "{'n_steps': 64, 'xi': 1}", "n_episodes": "None"}
    _check_same_run(old, same, "ckpt")
    with pytest.raises(ConfigError, match="n_episodes='auto' differs from the checkpoint's n_episodes=None"):
        _check_same_run(old, {**same, "n_episodes": "'auto'"}, "ckpt")
    named = {"algo": "'lapg'", "hyperparams": "{'n_steps': 64, 'n_episodes': 4}"}
    _check_same_run(named, {"algo": "'lapg'", "hyperparams": "{'n_steps': 64}", "n_episodes": "4"}, "ckpt")

"""CommunicationCallback: TensorBoard scalars and the CSV, read back independently."""

import csv

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_lapg import LAPG
from sb3_lapg.callbacks import CSV_FIELDS, CommunicationCallback


def test_tensorboard_and_csv(tmp_path) -> None:
    # n_episodes=None: exactly n_steps per iteration, so that every row's timesteps are known in advance
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=32, seed=0,
                 tensorboard_log=str(tmp_path / "tb"), n_episodes=None)
    csv_path = tmp_path / "comm.csv"
    model.learn(32 * 3 * 6, callback=CommunicationCallback(csv_path=str(csv_path)))
    ledger = model.communication

    rows = list(csv.DictReader(open(csv_path)))
    assert tuple(rows[0]) == CSV_FIELDS
    assert [int(r["iteration"]) for r in rows] == list(range(1, 7))
    assert [int(r["uploads"]) for r in rows] == list(ledger.uploads_per_iteration)
    assert int(rows[-1]["cumulative_uploads"]) == ledger.total_uploads
    assert [int(r["timesteps"]) for r in rows] == [96 * k for k in range(1, 7)]
    assert np.allclose([float(r["mean_return"]) for r in rows], ledger.mean_returns)

    events = EventAccumulator(str(next((tmp_path / "tb").glob("LAPG_1")))).Reload()
    tags = events.Tags()["scalars"]
    for tag in ["comm/uploads", "comm/total_uploads", "comm/upload_fraction", "comm/learner_0/uploads",
                "train/grad_norm", "train/sigma2_mean", "train/trigger_rhs"]:
        assert tag in tags, tag
    total = events.Scalars("comm/total_uploads")
    assert total[-1].value == ledger.total_uploads
    per_learner = sum(events.Scalars(f"comm/learner_{m}/uploads")[-1].value for m in range(3))
    assert per_learner == ledger.total_uploads


def test_csv_appends_on_resume(tmp_path) -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=20, seed=0, n_episodes=None)
    path = tmp_path / "c.csv"
    model.learn(80, callback=CommunicationCallback(csv_path=str(path)))
    model.save(tmp_path / "m")
    loaded = LAPG.load(tmp_path / "m", env=make_vec_env("CartPole-v1", n_envs=2, seed=1))
    loaded.learn(80, callback=CommunicationCallback(csv_path=str(path)), reset_num_timesteps=False)
    rows = list(csv.DictReader(open(path)))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    assert int(rows[-1]["cumulative_uploads"]) == loaded.communication.total_uploads

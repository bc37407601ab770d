"""Writers of the four sources the results reader knows, each the real one: SB3's Monitor and EvalCallback in
RL Zoo's layout, torchrun's RunLog, CommunicationCallback (the fourth, sb3-lapg train, is the CLI itself)."""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import yaml
from stable_baselines3 import A2C
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.callbacks import CommunicationCallback


def write_callback_csv(path: Path) -> LAPG:
    """A CommunicationCallback CSV of 5 iterations of 3 learners."""
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=32, n_episodes=None, seed=0)
    model.learn(32 * 3 * 5, callback=CommunicationCallback(str(path)))
    return model


def write_zoo(folder: Path) -> dict:
    """``<folder>/a2c/CartPole-v1_1`` (Monitor files, evaluations.npz, args.yml with seed 7) and
    ``<folder>/a2c/CartPole-v1_2`` (Monitor files only), as RL Zoo lays them out."""
    save_path = folder / "a2c" / "CartPole-v1_1"
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, monitor_dir=str(save_path))
    evaluation = EvalCallback(make_vec_env("CartPole-v1", n_envs=1, seed=1), eval_freq=50, n_eval_episodes=2,
                              log_path=str(save_path), verbose=0)
    A2C("MlpPolicy", env, seed=0).learn(500, callback=evaluation)
    os.makedirs(save_path / "CartPole-v1")
    with open(save_path / "CartPole-v1" / "args.yml", "w") as file:  # as RL Zoo writes it (yaml.dump, not safe)
        yaml.dump(OrderedDict([("algo", "a2c"), ("env", "CartPole-v1"), ("seed", 7)]), file)
    monitors_only = folder / "a2c" / "CartPole-v1_2"  # --no-eval: only the Monitor files
    env2 = make_vec_env("CartPole-v1", n_envs=2, seed=3, monitor_dir=str(monitors_only))
    A2C("MlpPolicy", env2, seed=3).learn(600)
    episodes = [r for e in env2.envs for r in e.get_episode_rewards()]  # the Monitor wrappers' own record
    lengths = [n for e in env2.envs for n in e.get_episode_lengths()]
    return dict(evaluation=evaluation, episodes=episodes, lengths=lengths)


#: the upload masks of :func:`write_torchrun`
MASKS = [[True, True, True], [False, True, False], [False, False, True], [True, False, False]]


def write_torchrun(folder: Path) -> None:
    """A torchrun run folder (``traffic.csv``) of 4 iterations of 3 learners, written by its RunLog."""
    from sb3_lapg.torchrun.controller import IterationResult
    from sb3_lapg.torchrun.runlog import RunLog
    from sb3_lapg.torchrun.transport import Traffic

    log = RunLog(str(folder), 0, ["csv"])
    for k, mask in enumerate(MASKS, 1):
        log.write(IterationResult(k, np.array(mask), np.zeros(3, bool), float(10 * k), 0.1),
                  timesteps=300 * k, traffic=Traffic(bytes_down=64, bytes_up=40 * sum(mask)), wall_s=0.5)
    log.close()

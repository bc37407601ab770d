"""sb3_lapg.callbacks against SB3's own CheckpointCallback / EvalCallback semantics: the same file names and
evaluation steps, but the state after whole iterations; plain SB3 callbacks that would act inside an iteration
warn once, by name."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback, EveryNTimesteps
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.callbacks import (
    IterationCheckpointCallback,
    IterationEvalCallback,
    MidIterationWarning,
    StopTrainingOnRewardThreshold,
)

N_ENVS, N_STEPS = 2, 25
ITERATION = N_ENVS * N_STEPS
pytestmark = pytest.mark.filterwarnings("ignore:.*(completed no episode|cut by the end|dropped)")


def make_model() -> LAPG:
    # a fixed n_steps per iteration (not whole episodes): SB3's callbacks count env steps, iterations are n_steps·M
    return LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=N_ENVS, seed=0), n_steps=N_STEPS, n_episodes=None,
                seed=0)


def theta_after(iterations: int) -> th.Tensor:
    model = make_model()
    model.learn(iterations * ITERATION)
    return model.parameter_vector()


def test_checkpoints_have_sb3s_names_and_whole_iterations(tmp_path) -> None:
    ours, theirs = tmp_path / "ours", tmp_path / "sb3"
    with pytest.warns(MidIterationWarning, match="CheckpointCallback fires inside an LAPG iteration"):
        make_model().learn(4 * ITERATION, callback=CheckpointCallback(2 * N_STEPS, str(theirs)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MidIterationWarning)
        make_model().learn(4 * ITERATION, callback=IterationCheckpointCallback(save_freq=2 * ITERATION,
                                                                               save_path=str(ours)))
    names = sorted(os.listdir(ours))
    assert names == sorted(os.listdir(theirs)) == [f"rl_model_{2 * ITERATION}_steps.zip",
                                                   f"rl_model_{4 * ITERATION}_steps.zip"]
    for k in (2, 4):
        name = f"rl_model_{k * ITERATION}_steps.zip"
        saved, plain = LAPG.load(ours / name), LAPG.load(theirs / name)
        assert saved.num_timesteps == plain.num_timesteps == k * ITERATION
        assert saved.communication.n_iterations == k
        th.testing.assert_close(saved.parameter_vector(), theta_after(k), rtol=0, atol=0)
        # SB3's own file of the same name is one update behind: what the warning says
        assert plain.communication.n_iterations == k - 1
        th.testing.assert_close(plain.parameter_vector(), theta_after(k - 1), rtol=0, atol=0)


def test_evaluations_at_sb3s_steps_after_whole_iterations(tmp_path) -> None:
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=5)
    theirs = EvalCallback(eval_env, eval_freq=N_STEPS, n_eval_episodes=2, log_path=str(tmp_path / "sb3"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MidIterationWarning)  # eval_freq a multiple of n_steps: aligned already
        make_model().learn(3 * ITERATION, callback=theirs)
    ours = IterationEvalCallback(make_vec_env("CartPole-v1", n_envs=1, seed=5), eval_freq=ITERATION,
                                 n_eval_episodes=2, log_path=str(tmp_path / "ours"))
    make_model().learn(3 * ITERATION, callback=ours)
    ours_npz, theirs_npz = (np.load(tmp_path / name / "evaluations.npz") for name in ("ours", "sb3"))
    assert list(ours_npz["timesteps"]) == list(theirs_npz["timesteps"]) == [ITERATION, 2 * ITERATION, 3 * ITERATION]
    assert ours_npz["results"].shape == theirs_npz["results"].shape == (3, 2)


def test_stop_training_on_reward_threshold_stops_after_a_whole_iteration() -> None:
    model = make_model()
    stop = StopTrainingOnRewardThreshold(reward_threshold=-np.inf)
    model.learn(10 * ITERATION, callback=IterationEvalCallback(make_vec_env("CartPole-v1", n_envs=1, seed=5),
                                                               eval_freq=2 * ITERATION, n_eval_episodes=1,
                                                               callback_on_new_best=stop))
    assert model.communication.n_iterations == 2  # stopped at the first evaluation, after iteration 2's update
    th.testing.assert_close(model.parameter_vector(), theta_after(2), rtol=0, atol=0)


def test_a_misaligned_callback_warns_once_by_name() -> None:
    model = make_model()
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=5)
    with pytest.warns(MidIterationWarning) as record:
        model.learn(ITERATION, callback=[EvalCallback(eval_env, eval_freq=N_STEPS + 3, n_eval_episodes=1),
                                         EveryNTimesteps(ITERATION + 1, CheckpointCallback(1000, "/tmp/unused"))])
    messages = [str(w.message) for w in record if issubclass(w.category, MidIterationWarning)]
    assert any(m.startswith("EvalCallback fires inside an LAPG iteration: eval_freq=28") for m in messages)
    assert any(m.startswith("EveryNTimesteps fires inside") for m in messages)
    assert any(m.startswith("CheckpointCallback fires inside") for m in messages)  # nested in EveryNTimesteps
    assert len(messages) == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error", MidIterationWarning)  # once per model and callback class
        model.learn(ITERATION, callback=EvalCallback(eval_env, eval_freq=N_STEPS + 3, n_eval_episodes=1),
                    reset_num_timesteps=False)

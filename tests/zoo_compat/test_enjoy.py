"""Port of RL Zoo 2.9.2's tests/test_enjoy.py (MIT, see README.md): RL Zoo's enjoy and record_video through
``python -m sb3_lapg.zoo``, over lapg and distpg."""

import os

import pytest

from tests.zoo_compat._zoo import ALGOS, DATA, _assert_eq, other_algorithms, zoo

N_STEPS = 100


def test_trained_agents():
    other_algorithms("RL Zoo's pre-trained agents (rl-trained-agents/, the Hugging Face hub) are of its own algorithms")


def test_benchmark():
    other_algorithms("rl_zoo3.benchmark runs RL Zoo's pre-trained agents; the shim wraps train, optimize, enjoy and "
                     "record_video only")


@pytest.mark.parametrize("algo", ALGOS)
def test_load(tmp_path, algo):
    env_id = "Pendulum-v1"
    # Train and save checkpoints and best model with a custom config (that changes the gravity)
    cmd = (
        f"-c {DATA}/test_config.yml --algo {algo} --env {env_id} -n 1000 -f {tmp_path} "
        # Enable progress bar
        # a fixed n_steps per iteration, so that iterations end at the 500 steps of --save-freq (sb3-lapg)
        "-params n_envs:1 n_episodes:None --eval-freq 500 --save-freq 500 -P"
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)

    # Load best model
    base_cmd = f"--algo {algo} --env {env_id} -n {N_STEPS} -f {tmp_path} --no-render "
    # Enable progress bar
    return_code = zoo("enjoy", base_cmd + "--load-best -P")

    _assert_eq(return_code, 0)

    # Load checkpoint
    return_code = zoo("enjoy", base_cmd + "--load-checkpoint 500")
    _assert_eq(return_code, 0)

    # Load last checkpoint
    return_code = zoo("enjoy", base_cmd + "--load-last-checkpoint")
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ["lapg", pytest.param("distpg", marks=pytest.mark.zoo_slow)])
def test_record_video(tmp_path, algo):
    # RL Zoo records its pre-trained SAC and skips without an X server; the shim records headless
    pytest.importorskip("moviepy", reason="VecVideoRecorder writes mp4 files with moviepy")
    pytest.importorskip("pygame", reason="Pendulum renders its frames with pygame")
    return_code = zoo("train", f"-n 100 --algo {algo} --env Pendulum-v1 -f {tmp_path} -params n_envs:1 n_steps:100")
    _assert_eq(return_code, 0)

    cmd = f"-n 100 --algo {algo} --env Pendulum-v1 -f {tmp_path} -o {tmp_path}"
    return_code = zoo("record_video", cmd)

    _assert_eq(return_code, 0)
    video_path = str(tmp_path / f"final-model-{algo}-Pendulum-v1-step-0-to-step-100.mp4")
    # File is not empty
    assert os.stat(video_path).st_size != 0, "Recorded video is empty"


def test_record_training():
    other_algorithms("rl_zoo3.record_training is not wrapped by the shim")

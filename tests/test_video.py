"""render() draws each world once; the GIF helper records a policy in Cooperative Navigation and a Gymnasium env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env.base_vec_env import tile_images

from sb3_lapg import DistPG
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.video import record_gif, rollout_frames
from sb3_lapg.wrappers.agent_vec_env import AgentVecEnv
from tests.mpe2_reference import simple_spread

N, COPIES = 3, 2


def test_agent_vec_env_render_draws_each_world_once() -> None:
    venv = AgentVecEnv([lambda: simple_spread.parallel_env(N=N, max_cycles=5, render_mode="rgb_array")
                        for _ in range(COPIES)])
    venv.seed(0)
    venv.reset()
    worlds = [env.render() for env in venv.envs]  # the PettingZoo copies' own images
    image = venv.render()
    assert np.array_equal(image, tile_images(worlds))  # 2 tiles, not 2 × 3
    assert image.size == 2 * worlds[0].size
    assert len(venv.get_images()) == COPIES * N  # SB3's per-sub-env list stays as it was


def test_the_vectorised_agent_vec_env_renders_each_world_once() -> None:
    venv = cooperative_navigation_v0.agent_vec_env(n_copies=3, N=2, render_mode="rgb_array")
    venv.seed(0)
    venv.reset()
    images = venv.get_images()
    assert np.array_equal(venv.render(), tile_images([images[0], images[2], images[4]]))


def test_record_gif_of_a_multi_agent_policy(tmp_path) -> None:
    from PIL import Image

    env = cooperative_navigation_v0.agent_vec_env(n_copies=COPIES, N=N, max_cycles=5, render_mode="rgb_array")
    model = DistPG(MultiAgentPolicy, cooperative_navigation_v0.agent_vec_env(n_copies=1, N=N), n_steps=10, seed=0)
    frames = rollout_frames(model, env, n_steps=7)
    assert len(frames) == 8 and frames[0].size == 2 * 256 * 256 * 3
    assert not np.array_equal(frames[0], frames[-1])  # the agents moved
    path = record_gif(model, env, str(tmp_path / "out" / "coopnav.gif"), n_steps=7, fps=10)
    with Image.open(path) as gif:
        assert gif.size[0] * gif.size[1] == 2 * 256 * 256
        durations = []
        for i in range(gif.n_frames):  # Pillow merges identical consecutive frames, adding their durations
            gif.seek(i)
            durations.append(gif.info["duration"])
        assert sum(durations) == 8 * 100 and gif.n_frames > 1


def test_record_frames_of_a_gymnasium_env_across_episode_ends() -> None:
    env = gym.make("CartPole-v1", render_mode="rgb_array", max_episode_steps=5)
    model = DistPG("MlpPolicy", "CartPole-v1", n_steps=10, seed=0)
    frames = rollout_frames(model, env, n_steps=12)  # two resets on the way
    assert len(frames) == 13 and frames[0].ndim == 3


def test_bad_input_is_named() -> None:
    model = DistPG("MlpPolicy", "CartPole-v1", n_steps=10, seed=0)
    with pytest.raises(ValueError, match="render_mode is None; make the env with render_mode='rgb_array'"):
        rollout_frames(model, gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="n_steps=0 is invalid"):
        rollout_frames(model, gym.make("CartPole-v1", render_mode="rgb_array"), n_steps=0)

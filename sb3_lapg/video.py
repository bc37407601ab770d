"""Watch a policy: the frames of a rollout, and a GIF of them (Cooperative Navigation or any render-capable env).

::

    from sb3_lapg.envs import cooperative_navigation_v0
    from sb3_lapg.video import record_gif

    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=3, render_mode="rgb_array")
    record_gif(model, env, "coopnav.gif", n_steps=50)  # one tile per world, each world drawn once

``env`` is a Gymnasium env or an SB3 VecEnv made with ``render_mode="rgb_array"``; a VecEnv's frame is SB3's tiled
image of its sub-environments (an agent-grouped VecEnv draws each world once, not once per agent). The GIF is
written with Pillow, which matplotlib (the ``plot`` and ``extra`` extras) brings; for MP4 files use RL Zoo's
``record_video`` (``python -m sb3_lapg.zoo record_video``, the ``zoo`` extra).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.fileio import atomic_write
from sb3_lapg.validation import check_int, check_real

#: most frames one call records (a GIF of 256 × 256 frames takes about 65 kB per frame before compression)
MAX_FRAMES = 10_000


def rollout_frames(model: Any, env: gym.Env | VecEnv, n_steps: int = 100, deterministic: bool = True,
                   seed: int | None = 0) -> list[np.ndarray]:
    """The frames of ``n_steps`` steps of ``model``'s policy in ``env`` (the first frame is after the reset).

    :param model: anything with SB3's ``predict(observation, deterministic=...)`` (an LAPG/DistPG/SB3 model).
    :param env: a Gymnasium env or an SB3 VecEnv, made with ``render_mode="rgb_array"``; episodes that end are
        reset (a VecEnv resets its sub-environments itself).
    :param n_steps: steps to take (1 to :data:`MAX_FRAMES` − 1).
    :param deterministic: the policy's most likely action (SB3's ``predict`` argument).
    :param seed: seed of the first reset (None: unseeded).
    :return: ``n_steps + 1`` ``(H, W, 3)`` uint8 frames.
    """
    check_int("n_steps", n_steps, minimum=1, maximum=MAX_FRAMES - 1)
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(f"env: render_mode is {getattr(env, 'render_mode', None)!r}; make the env with "
                         "render_mode='rgb_array' to record frames")
    vec = isinstance(env, VecEnv)
    if vec:
        if seed is not None:
            env.seed(seed)
        obs = env.reset()
    else:
        obs, _ = env.reset(seed=seed)
    frames = [_frame(env.render())]
    for _ in range(n_steps):
        action, _ = model.predict(obs, deterministic=deterministic)
        if vec:
            obs, _, _, _ = env.step(action)
        else:
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()
        frames.append(_frame(env.render()))
    return frames


def _frame(image: Any) -> np.ndarray:
    array = np.asarray(image)
    if image is None or array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"env.render() gave {type(image).__name__} of shape {getattr(array, 'shape', None)}; "
                         "an (H, W, 3) RGB image was expected")
    return array.astype(np.uint8, copy=False)


def save_gif(frames: Sequence[np.ndarray], path: str, fps: float = 20.0) -> str:
    """Write ``frames`` as an animated GIF (looping), atomically; return ``path``."""
    check_real("fps", fps, low=0.0, low_open=True, high=100.0)
    if not frames:
        raise ValueError("frames is empty: nothing to write")
    try:
        from PIL import Image
    except ImportError:
        raise ImportError("save_gif needs Pillow, which matplotlib brings: pip install 'sb3-lapg[plot]' "
                          "(or pillow)") from None
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)

    def write(file: Any) -> None:
        images[0].save(file, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                       loop=0)

    return atomic_write(path, write)


def record_gif(model: Any, env: gym.Env | VecEnv, path: str, n_steps: int = 100, fps: float = 20.0,
               deterministic: bool = True, seed: int | None = 0) -> str:
    """:func:`rollout_frames` then :func:`save_gif`; return ``path``."""
    return save_gif(rollout_frames(model, env, n_steps, deterministic, seed), path, fps)


__all__ = ["MAX_FRAMES", "record_gif", "rollout_frames", "save_gif"]

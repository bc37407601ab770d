"""A small numpy raster renderer (no pygame): filled disks for landmarks and agents on a white canvas."""

from __future__ import annotations

import numpy as np

from sb3_lapg.envs import _physics as phys

_AGENT_RGB = np.array([0.35, 0.35, 0.85]) * 255  # mpe2's simple_spread colours
_LANDMARK_RGB = np.array([0.25, 0.25, 0.25]) * 255


def _palette(n: int) -> np.ndarray:
    """``n`` distinct saturated colours (HSV hues spread evenly), used to pair agents with their targets."""
    hue = np.arange(n) / max(n, 1)
    k = (np.array([5.0, 3.0, 1.0])[None, :] + hue[:, None] * 6) % 6
    rgb = 1 - np.clip(np.minimum(k, 4 - k), 0, 1)  # v = 1, s = 1
    return 0.15 * 255 + 0.7 * 255 * rgb


def render_rgb(agent_pos: np.ndarray, landmark_pos: np.ndarray, paired: bool = False, size: int = 256) -> np.ndarray:
    """Draw one world.

    The camera is centred at the origin and shows ``[-r, r]^2`` with ``r = max(1, max |coordinate|) * 1.1``.

    :param agent_pos: ``(N, 2)``.
    :param landmark_pos: ``(N, 2)``.
    :param paired: colour agent m and landmark m alike (the ``"lapg"`` task), else mpe2's colours.
    :param size: image side in pixels.
    :return: ``(size, size, 3)`` uint8 image, y axis pointing up.
    """
    n = agent_pos.shape[0]
    extent = max(1.0, float(np.max(np.abs(np.concatenate([agent_pos, landmark_pos]))))) * 1.1
    coords = (np.arange(size) + 0.5) / size * 2 * extent - extent
    x = coords[None, :, None]
    y = coords[::-1, None, None]
    centres = np.concatenate([landmark_pos, agent_pos])  # landmarks first so agents are drawn on top
    radii = np.concatenate([np.full(n, phys.LANDMARK_SIZE), np.full(n, phys.AGENT_SIZE)])
    if paired:
        colours = np.concatenate([_palette(n) * 0.6, _palette(n)])
    else:
        colours = np.concatenate([np.tile(_LANDMARK_RGB, (n, 1)), np.tile(_AGENT_RGB, (n, 1))])
    inside = (x - centres[:, 0]) ** 2 + (y - centres[:, 1]) ** 2 < radii**2  # (H, W, entities)
    # index of the last (top-most) entity covering each pixel, -1 for background
    top = np.where(inside.any(axis=-1), inside.shape[-1] - 1 - np.argmax(inside[..., ::-1], axis=-1), -1)
    image = np.full((size, size, 3), 255, dtype=np.uint8)
    covered = top >= 0
    image[covered] = colours[top[covered]].astype(np.uint8)
    return image

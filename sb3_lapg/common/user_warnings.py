"""Warnings that point at the user's line: the first frame outside sb3_lapg and stable_baselines3."""

from __future__ import annotations

import sys


def find_user_stacklevel() -> int:
    """The ``stacklevel`` that makes a warning raised by the caller point at the first frame outside sb3_lapg and
    stable_baselines3 (the user's code)."""
    frame, level = sys._getframe(1), 1  # the caller of this function, i.e. the frame that calls warnings.warn
    while frame is not None and frame.f_globals.get("__name__", "").startswith(("sb3_lapg", "stable_baselines3")):
        frame, level = frame.f_back, level + 1
    return level

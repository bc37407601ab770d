"""Running-statistics normalisation is refused on every entry point (the constructor, ``set_env``, ``learn``,
configs, the RL Zoo shim, torchrun); fixed transforms and frame stacking are accepted.

Why: ``VecNormalize(training=True)`` and Gymnasium's ``NormalizeObservation`` / ``NormalizeReward`` update their
mean and variance with every step, so the learners' losses ℓ_m change from one iteration to the next. LAPG keeps
each learner's last uploaded gradient ∇̂_m(θ̂_m), computed under older statistics, in the aggregate, and its rule
compares ∇̂_m(θ^k) with it: the innovation would then measure the drift of the statistics as much as the change of
θ. The statistics also live outside the model file, so a saved or resumed LAPG model would not hold them; and one
``VecNormalize`` over the M learners' VecEnv pools their data, which learners of the paper do not share.

A fixed transform has none of these problems: a ``VecNormalize`` with ``training=False`` (its statistics fitted
before, e.g. ``VecNormalize.load``), or a ``TransformObservation`` / ``TransformReward`` with constants. Frame
stacking (``VecFrameStack``, ``FrameStackObservation``) keeps no statistics (only the current episode's last
frames) and is accepted.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

#: what to do instead, said by every refusal
INSTEAD = ("use a fixed normalisation instead: gymnasium.wrappers.TransformObservation / TransformReward with "
           "constants, or VecNormalize(training=False) with statistics fitted beforehand (VecNormalize.load)")
WHY = ("its running statistics change the learners' losses between iterations, while LAPG keeps each learner's "
       "older gradient and its rule compares gradients across iterations (and the statistics are not in the model "
       "file)")
#: Gymnasium's running-statistics wrappers (both have ``update_running_mean``)
GYM_RUNNING: tuple[type[gym.Wrapper], ...] = (gym.wrappers.NormalizeObservation, gym.wrappers.NormalizeReward)


def running_normalization(env: Any) -> str | None:
    """A description of the first running-statistics normaliser in ``env`` (a VecEnv, its wrappers and the gym
    wrappers of its sub-envs), or ``None`` when there is none."""
    layer = env
    while isinstance(layer, VecEnv):
        if isinstance(layer, VecNormalize) and layer.training and (layer.norm_obs or layer.norm_reward):
            return (f"VecNormalize(training=True, norm_obs={layer.norm_obs}, norm_reward={layer.norm_reward})")
        if not isinstance(layer, VecEnvWrapper):
            break
        layer = layer.venv
    if isinstance(layer, VecEnv):
        for cls in GYM_RUNNING:
            try:
                wrapped = any(layer.env_is_wrapped(cls))
                updating = wrapped and any(layer.get_attr("update_running_mean"))
            except (AttributeError, NotImplementedError):  # a VecEnv that cannot tell (the controller's spaces-only)
                continue
            if updating:
                return f"gymnasium.wrappers.{cls.__name__} (update_running_mean=True)"
    elif isinstance(env, gym.Env):
        inner = env
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, GYM_RUNNING) and inner.update_running_mean:
                return f"gymnasium.wrappers.{type(inner).__name__} (update_running_mean=True)"
            inner = inner.env
    return None


def check_no_running_normalization(env: Any, where: str = "env") -> None:
    """Raise one ``ValueError`` line naming the wrapper, the reason and what to do instead, if ``env`` normalises
    with running statistics (:func:`running_normalization`)."""
    found = running_normalization(env)
    if found is not None:
        raise ValueError(f"{where}: {found} is refused: {WHY}; {INSTEAD}")


class RefusesRunningNormalization:
    """Mixin of the algorithms: every env they are given (constructor, ``set_env``, ``load``: all go through SB3's
    ``_wrap_env``) and the env ``learn`` trains on (a ``VecNormalize`` may be switched to ``training=True`` later)
    is checked by :func:`check_no_running_normalization`."""

    env: VecEnv | None

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        check_no_running_normalization(env)
        return BaseAlgorithm._wrap_env(env, verbose, monitor_wrapper)

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.env is not None:
            check_no_running_normalization(self.env)
        return super().learn(*args, **kwargs)  # type: ignore[misc]


__all__ = ["GYM_RUNNING", "INSTEAD", "WHY", "RefusesRunningNormalization", "check_no_running_normalization",
           "running_normalization"]

"""``make_learner_vec_env``: M heterogeneous learners of the parallel-RL setting as one SB3 VecEnv."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_lapg.limits import MAX_LEARNERS
from sb3_lapg.validation import check_int
from sb3_lapg.wrappers.initial_state import InitialStateWrapper, ResetFn
from sb3_lapg.wrappers.reward_scale import LearnerRewardScale, validate_reward_scales

#: the most learners a VecEnv of this module builds (a mistyped count should not exhaust memory)


def make_learner_vec_env(
    env_id: str | Callable[..., gym.Env],
    n_learners: int,
    reward_scales: Sequence[float] | None = None,
    reset_options: Sequence[dict[str, Any] | None] | None = None,
    reset_fns: Sequence[ResetFn | None] | None = None,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    vec_env_cls: type[DummyVecEnv] | type[SubprocVecEnv] | None = None,
    monitor_dir: str | None = None,
) -> VecEnv:
    """One sub-env per learner m = 0..M-1, learner m with reward scale c_m and initial-state distribution ρ_m.

    :param env_id: a registered env id or an env factory (as in ``make_vec_env``).
    :param n_learners: M.
    :param reward_scales: c_m > 0 per learner (default: all 1, no wrapper).
    :param reset_options: per-learner reset options, see :class:`InitialStateWrapper`.
    :param reset_fns: per-learner state setters, see :class:`InitialStateWrapper`.
    :param seed: base seed; learner m's env is seeded with ``seed + m``.
    :param env_kwargs: keyword arguments of the env.
    :param wrapper_class: an extra gym wrapper applied to each env (inside the initial-state wrapper).
    :param vec_env_cls: ``DummyVecEnv`` (default) or ``SubprocVecEnv``.
    :param monitor_dir: where the ``Monitor`` files go (None: not written).
    """
    n_learners = check_int("n_learners", n_learners, minimum=1, maximum=MAX_LEARNERS)
    for name, per_learner in (("reset_options", reset_options), ("reset_fns", reset_fns)):
        if per_learner is not None and len(per_learner) != n_learners:
            raise ValueError(f"{name} has {len(per_learner)} entries; expected one per learner, {n_learners} in all")
    scales = None if reward_scales is None else validate_reward_scales(reward_scales, n_learners)

    def learner_wrapper(env: gym.Env, learner: int) -> gym.Env:
        if wrapper_class is not None:
            env = wrapper_class(env)
        options = None if reset_options is None else reset_options[learner]
        reset_fn = None if reset_fns is None else reset_fns[learner]
        if options is None and reset_fn is None:
            return env
        return InitialStateWrapper(env, reset_options=options, reset_fn=reset_fn)

    def make_env(learner: int) -> Callable[[], gym.Env]:
        def _init() -> gym.Env:
            env = gym.make(env_id, **(env_kwargs or {})) if isinstance(env_id, str) else env_id(**(env_kwargs or {}))
            monitor_path = os.path.join(monitor_dir, f"learner_{learner}") if monitor_dir is not None else None
            # Monitor first, as make_vec_env does: episode statistics are the env's own, unscaled
            return learner_wrapper(Monitor(env, filename=monitor_path), learner)

        return _init

    venv = (vec_env_cls or DummyVecEnv)([make_env(m) for m in range(n_learners)])
    if seed is not None:
        venv.seed(seed)
    return venv if scales is None else LearnerRewardScale(venv, scales)

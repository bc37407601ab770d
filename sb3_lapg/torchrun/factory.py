"""Building the pieces both ends share: the algorithm object and a learner's environment."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack
from stable_baselines3.common.vec_env.stacked_observations import StackedObservations

from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.torchrun.config import RunConfig
from sb3_lapg.wrappers import LearnerRewardScale


class SpacesVecEnv(VecEnv):
    """A VecEnv of ``num_envs`` learners that only carries the spaces (and the env's spec, whose episode cap scales
    the critics' time feature as on the learners): the controller never steps an env, but the SB3 algorithm object
    it updates wants one to size its policy and its M learners."""

    def __init__(self, num_envs: int, observation_space: gym.Space, action_space: gym.Space,
                 spec: Any = None) -> None:
        self.spec = spec
        super().__init__(num_envs, observation_space, action_space)

    def _unavailable(self, *args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("the controller's SpacesVecEnv has no environments: learners own them")

    reset = step_async = step_wait = env_method = _unavailable

    def close(self) -> None:
        return None

    def seed(self, seed: int | None = None) -> Sequence[None]:
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":  # asked by VecEnv.__init__
            return [None] * self.num_envs
        if attr_name == "spec" and self.spec is not None:
            return [self.spec] * self.num_envs
        raise AttributeError(attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(attr_name)

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def probe_spaces(config: RunConfig) -> tuple[gym.Space, gym.Space, Any]:
    """Observation space, action space and spec of a learner's env as the learners see it (its gym wrappers and
    frame stacking applied; one instance, closed at once)."""
    env = _wrapped(config)(gym.make(config.env_id, **config.env_kwargs))
    try:
        space = env.observation_space
        if config.frame_stack is not None:  # what VecFrameStack gives, without stepping an env
            space = StackedObservations(1, config.frame_stack, space).stacked_observation_space
        return space, env.action_space, env.spec
    finally:
        env.close()


def _wrapped(config: RunConfig) -> Callable[[gym.Env], gym.Env]:
    def wrap(env: gym.Env) -> gym.Env:
        for fn, kwargs in config.env_wrappers:
            env = fn(env, **kwargs)
        return env

    return wrap


def make_learner_env(config: RunConfig, learner: int) -> VecEnv:
    """Learner m's own environment: a one-env VecEnv (``Monitor``, then the config's gym wrappers), its reward
    scaled by c_m if given, its observations frame-stacked if ``frame_stack`` is set (a one-env ``VecFrameStack``
    per learner is the M-env one of ``sb3-lapg train``, sub-env by sub-env)."""
    venv = make_vec_env(config.env_id, n_envs=1, env_kwargs=config.env_kwargs,
                        wrapper_class=_wrapped(config) if config.env_wrappers else None)
    if config.reward_scales is not None:
        venv = LearnerRewardScale(venv, [config.reward_scales[learner]])
    if config.frame_stack is not None:
        venv = VecFrameStack(venv, config.frame_stack)
    return venv


def build_model(config: RunConfig, env: VecEnv) -> AggregatedPolicyGradient:
    """The algorithm object: the controller's (M learners, a :class:`SpacesVecEnv`) or a learner's (its env)."""
    return config.algo_class(config.policy, env, policy_kwargs=copy.deepcopy(config.policy_kwargs),
                             seed=config.seed, device=config.device, **config.hyperparams)

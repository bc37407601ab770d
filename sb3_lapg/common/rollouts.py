"""Iteration k's samples: every learner's rollout under θ^k only, each episode from the reset distribution ρ_m,
checked before anything reaches a gradient. A mixin of :class:`~sb3_lapg.common.base_class.AggregatedPolicyGradient`
(it overrides SB3's ``collect_rollouts``), kept apart from the update so that each reads on its own."""

from __future__ import annotations

import warnings
from collections import deque
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.estimators import episode_ids
from sb3_lapg.common.user_warnings import find_user_stacklevel


class _Continue(BaseCallback):
    def _on_step(self) -> bool:
        return True


class EpisodeRollouts:
    """Rollouts for the policy-gradient estimators: no value predictions and no timeout bootstrap, an episode left
    unfinished by a rollout not continued, optionally exactly ``n_episodes`` whole episodes per sub-env."""

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Sample iteration k's rollout under θ^k only, every episode from the reset distribution ρ_m.

        SB3's loop without a critic: no value predictions and no timeout bootstrap (the estimators use the
        rewards as they are); an episode left unfinished by the last rollout is not continued (it would span two
        parameter values), the envs are reset instead.
        """
        if self._last_episode_starts is not None and not np.all(self._last_episode_starts):
            self._last_obs = env.reset()
            self._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        no_values = th.zeros(env.num_envs, device=self.device)
        completed = np.zeros(env.num_envs, dtype=np.int64)  # whole episodes per sub-env (for n_episodes)
        last_needed = np.full(env.num_envs, n_rollout_steps - 1)  # the step that ends a sub-env's n-th episode
        steps = 0
        while steps < n_rollout_steps:
            self._check_observation_finite(self._last_obs)
            with th.no_grad():
                actions, log_probs = self.policy(obs_as_tensor(self._last_obs, self.device))
            actions = actions.cpu().numpy()
            env_actions = actions
            if isinstance(self.action_space, spaces.Box):  # a Gaussian sample may leave the bounds
                env_actions = np.clip(actions, self.action_space.low, self.action_space.high)
            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)
            rollout_buffer.add(self._last_obs, actions, rewards, self._last_episode_starts, no_values, log_probs)
            self._last_obs = new_obs
            self._last_episode_starts = dones
            if self.n_episodes is not None:
                reached = dones & (completed < self.n_episodes)
                completed += reached
                last_needed[reached & (completed == self.n_episodes)] = steps
            steps += 1
            if self.n_episodes is not None and (completed >= self.n_episodes).all():
                break
        if self.n_episodes is not None:
            self._keep_first_episodes(rollout_buffer, steps, completed, last_needed)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _keep_first_episodes(self, buffer: RolloutBuffer, steps: int, completed: np.ndarray,
                             last_needed: np.ndarray) -> None:
        """``n_episodes``: cut the buffer to the steps taken and make every sub-env's steps after its n-th whole
        episode one trailing unfinished episode, which the estimators drop."""
        if steps < buffer.buffer_size:
            for name in ("actions", "rewards", "episode_starts", "values", "log_probs"):
                setattr(buffer, name, getattr(buffer, name)[:steps])
            if isinstance(buffer.observations, dict):
                buffer.observations = {key: value[:steps] for key, value in buffer.observations.items()}
            else:
                buffer.observations = buffer.observations[:steps]
        dones = np.asarray(self._last_episode_starts, dtype=bool).copy()
        for column in np.flatnonzero((completed >= self.n_episodes) & (last_needed < steps - 1)):
            first_extra = int(last_needed[column]) + 1
            buffer.episode_starts[first_extra:, column] = 0.0
            buffer.episode_starts[first_extra, column] = 1.0
            dones[column] = False
        self._last_episode_starts = dones
        short = np.flatnonzero(completed < self.n_episodes)
        if len(short) and "n_episodes" not in self._warned:
            self._warned.add("n_episodes")
            warnings.warn(f"n_episodes={self.n_episodes}: sub-env {int(short[0])} completed only "
                          f"{int(completed[short[0]])} episodes within the cap n_steps={self.n_steps}; raise "
                          "n_steps (it caps the steps per learner per iteration)", stacklevel=find_user_stacklevel())

    def collect_round(self, callback: BaseCallback | None = None) -> None:
        """Collect one iteration's rollout into ``rollout_buffer`` outside :meth:`learn`, from a reset of the env
        (what a learner process of :mod:`sb3_lapg.torchrun` does each iteration)."""
        if not hasattr(self, "_logger"):  # learn() has not set one up: record nowhere
            self.set_logger(Logger(folder=None, output_formats=[]))
        if self.ep_info_buffer is None:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        callback = callback or _Continue()
        callback.init_callback(self)
        self._last_obs = self.env.reset()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        self.collect_rollouts(self.env, callback, self.rollout_buffer, n_rollout_steps=self.n_steps)

    @property
    def rollout_last_dones(self) -> np.ndarray:
        """``(n_envs,)`` whether the last step of the latest rollout ended each sub-env's episode (a copy)."""
        return np.asarray(self._last_episode_starts, dtype=bool).copy()

    def _check_observation_finite(self, obs: Any) -> None:
        """A NaN observation would reach the policy's distribution (a torch error) and then θ: refuse it here."""
        for _, array in _observation_arrays(obs):
            finite = np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
            if not finite.all():
                column = int(np.flatnonzero(~finite)[0])
                raise NonFiniteError("observation", self.iteration, int(self.layout.learner_of_column()[column]),
                                     detail=f"sub-env {column} returned NaN or inf")

    def _check_rollout_finite(self) -> None:
        buffer = self.rollout_buffer
        learner_of = self.layout.learner_of_column()
        for what, array in (("reward", buffer.rewards), *_observation_arrays(buffer.observations)):
            bad = ~np.isfinite(array.reshape(array.shape[0], array.shape[1], -1)).all(axis=(0, 2))
            if bad.any():
                column = int(np.flatnonzero(bad)[0])
                raise NonFiniteError(what, self.iteration, int(learner_of[column]),
                                     detail=f"sub-env {column}'s rollout holds NaN or inf")

    def _check_rollout_coverage(self) -> None:
        """Warn once when a learner's rollout holds no whole episode, or the cut trailing episode is a large share."""
        buffer = self.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.rollout_last_dones)
        started = np.asarray(buffer.episode_starts, dtype=bool).sum(axis=0)
        no_episode = (started == 1) & ~self.rollout_last_dones  # one episode, cut by the end of the rollout
        dropped = (ids < 0).mean(axis=0)
        if no_episode.any() and "no_episode" not in self._warned:
            self._warned.add("no_episode")
            warnings.warn(f"sub-env {int(np.flatnonzero(no_episode)[0])} completed no episode in its "
                          f"n_steps={self.n_steps} steps: its gradient uses one truncated episode. Raise n_steps "
                          "to a multiple of the episode length, or set n_episodes", stacklevel=find_user_stacklevel())
        elif (dropped > 0.25).any() and "dropped" not in self._warned:
            self._warned.add("dropped")
            warnings.warn(f"{dropped.max():.0%} of a learner's steps belong to an episode cut by the end of the "
                          f"rollout and are dropped (n_steps={self.n_steps}); choose n_steps as a multiple of the "
                          "episode length, or set n_episodes to collect whole episodes",
                          stacklevel=find_user_stacklevel())


def _observation_arrays(observations: Any) -> list[tuple[str, np.ndarray]]:
    values = observations.values() if isinstance(observations, dict) else [observations]
    return [("observation", np.asarray(v)) for v in values]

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
from sb3_lapg.common.horizon import episode_horizon
from sb3_lapg.common.user_warnings import find_user_stacklevel
from sb3_lapg.limits import MAX_N_STEPS, MAX_ROLLOUT_ROWS
from sb3_lapg.validation import check_int, short

#: ``n_episodes`` values besides a positive integer: whole episodes sized from the last iteration, or none
N_EPISODES_MODES = ("auto", None)


def check_n_episodes(n_episodes: Any, n_steps: int) -> None:
    """``ValueError`` naming ``n_episodes`` unless it is ``"auto"``, ``None`` or an integer in [1, n_steps]."""
    if n_episodes in N_EPISODES_MODES and (n_episodes is None or isinstance(n_episodes, str)):
        return
    if isinstance(n_episodes, str):
        raise ValueError(f"n_episodes={short(n_episodes)} is invalid: allowed are 'auto' (the default: whole "
                         "episodes, about n_steps steps per sub-env), None (a fixed n_steps, the cut trailing episode "
                         f"dropped) or an integer in [1, n_steps={n_steps}]")
    check_int("n_episodes", n_episodes, minimum=1, maximum=n_steps)


class _Continue(BaseCallback):
    def _on_step(self) -> bool:
        return True


class EpisodeRollouts:
    """Rollouts for the policy-gradient estimators: no value predictions and no timeout bootstrap, an episode left
    unfinished by a rollout not continued; by default whole episodes, a number per sub-env fixed before the
    iteration (``n_episodes="auto"`` or N), else a fixed ``n_steps`` with the cut trailing episode dropped
    (``n_episodes=None``)."""

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Sample iteration k's rollout under θ^k only, every episode from the reset distribution ρ_m.

        SB3's loop without a critic: no value predictions and no timeout bootstrap (the estimators use the
        rewards as they are); an episode left unfinished by the last rollout is not continued (it would span two
        parameter values), the envs are reset instead. With whole episodes (``n_episodes``, by default ``"auto"``)
        each sub-env's number of episodes is fixed before the first action (:meth:`episode_targets`), and the
        rollout runs until every sub-env has them, within :meth:`rollout_cap` steps.
        """
        if self._last_episode_starts is not None and not np.all(self._last_episode_starts):
            self._last_obs = env.reset()
            self._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        self.policy.set_training_mode(False)
        rollout_buffer.buffer_size = n_rollout_steps  # a grown buffer of the last iteration is allocated anew
        rollout_buffer.reset()
        callback.on_rollout_start()
        no_values = th.zeros(env.num_envs, device=self.device)
        targets = self.episode_targets(env.num_envs)  # N_i per sub-env, fixed before any of its actions
        cap = n_rollout_steps if targets is None else self.rollout_cap(targets, n_rollout_steps)
        completed = np.zeros(env.num_envs, dtype=np.int64)  # whole episodes per sub-env (for n_episodes)
        last_needed = np.full(env.num_envs, -1)  # the step that ends a sub-env's last counted (its N-th) episode
        steps = 0
        while steps < cap:
            if steps == rollout_buffer.buffer_size:
                _grow(rollout_buffer, min(cap, 2 * steps))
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
            if targets is not None:
                reached = dones & (completed < targets)
                completed += reached
                last_needed[reached] = steps
            steps += 1
            if targets is not None and (completed >= targets).all():
                break
        if targets is not None:
            self._keep_first_episodes(rollout_buffer, steps, completed, last_needed, targets, cap)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def episode_targets(self, n_envs: int) -> np.ndarray | None:
        """``(n_envs,)`` the number N_i of whole episodes sub-env i collects this iteration (``None``: a fixed
        ``n_steps``). Fixed before the iteration's first action, whatever its episodes turn out to be, so that the
        episodes kept are N_i independent episodes of θ^k (the condition for every baseline to be unbiased,
        docs/algorithms.md). ``"auto"``: N_i = max(1, ⌊n_steps / L̄_i⌋), L̄_i the mean length of sub-env i's
        episodes in the previous iteration (before the first: n_steps // T, T the env's episode cap, else 1), so
        that an iteration holds at most about ``n_steps`` steps per sub-env, as with SB3's fixed ``n_steps``."""
        if self.n_episodes is None:
            return None
        if self.n_episodes != "auto":
            return np.full(n_envs, int(self.n_episodes), dtype=np.int64)
        cap = self._episode_cap()  # T; 0: the env names none, and one episode is all that surely fits
        first = max(1, self.n_steps // cap) if cap else 1
        lengths = getattr(self, "episode_lengths", None)
        if lengths is None or len(lengths) != n_envs:
            return np.full(n_envs, first, dtype=np.int64)
        try:  # from a file, maybe: a number in [0, MAX_N_STEPS] per sub-env (0: not measured yet)
            lengths = np.asarray(lengths, dtype=np.float64)
        except (TypeError, ValueError):
            lengths = np.full(1, np.nan)
        if lengths.shape != (n_envs,) or not (np.isfinite(lengths) & (lengths >= 0) & (lengths <= MAX_N_STEPS)).all():
            raise ValueError(f"episode_lengths={short(getattr(self, 'episode_lengths', None))} is invalid: one mean "
                             f"episode length in [0, {MAX_N_STEPS}] per sub-env ({n_envs})")
        sized = np.clip(np.floor(self.n_steps / np.maximum(lengths, 1.0)), 1, self.n_steps)  # N·L̄ ≤ n_steps
        return np.where(lengths > 0, sized, first).astype(np.int64)

    def rollout_cap(self, targets: np.ndarray, n_rollout_steps: int) -> int:
        """The most steps of one iteration: ``n_steps`` with an explicit ``n_episodes`` (the cap the user set);
        with ``"auto"``, room for N_i episodes of the env's episode cap T (``n_steps`` when the env names none),
        so that the cap cannot cut a sub-env's N_i-th episode (within :data:`~sb3_lapg.limits.MAX_ROLLOUT_ROWS`).
        The buffer grows to it only as far as the episodes need."""
        if self.n_episodes != "auto":
            return n_rollout_steps
        longest = self._episode_cap() or n_rollout_steps
        room = max(1, MAX_ROLLOUT_ROWS // max(1, len(targets)))
        return int(max(n_rollout_steps, min(int(targets.max()) * longest, room, MAX_N_STEPS)))

    def _episode_cap(self) -> int:
        """T, the env's episode cap when it says one (``spec.max_episode_steps``, ``max_cycles``), else 0."""
        return episode_horizon(self.env, 0) if self.env is not None else 0

    def _keep_first_episodes(self, buffer: RolloutBuffer, steps: int, completed: np.ndarray,
                             last_needed: np.ndarray, targets: np.ndarray, cap: int) -> None:
        """Whole episodes: cut the buffer to the steps taken and make every sub-env's steps after its N_i-th whole
        episode one trailing unfinished episode, which the estimators drop; remember the mean episode length of
        each sub-env (for ``"auto"``'s next N_i)."""
        if steps < buffer.buffer_size:
            for name in ("actions", "rewards", "episode_starts", "values", "log_probs", "returns", "advantages"):
                setattr(buffer, name, getattr(buffer, name)[:steps])
            if isinstance(buffer.observations, dict):
                buffer.observations = {key: value[:steps] for key, value in buffer.observations.items()}
            else:
                buffer.observations = buffer.observations[:steps]
        buffer.buffer_size, buffer.pos, buffer.full = steps, steps, True
        dones = np.asarray(self._last_episode_starts, dtype=bool).copy()
        for column in np.flatnonzero((completed >= targets) & (last_needed < steps - 1)):
            first_extra = int(last_needed[column]) + 1
            buffer.episode_starts[first_extra:, column] = 0.0
            buffer.episode_starts[first_extra, column] = 1.0
            dones[column] = False
        self._last_episode_starts = dones
        if self.n_episodes == "auto":  # the mean length of the episodes kept (of those completed, at the cap)
            whole = np.minimum(completed, targets)
            mean = np.where(whole > 0, (last_needed + 1) / np.maximum(whole, 1), steps)  # steps: none ended
            self.episode_lengths = [float(x) for x in mean]
        if hasattr(self, "_logger"):
            self.logger.record("rollout/episodes_per_learner", float(np.minimum(completed, targets).mean()))
        short = np.flatnonzero(completed < targets)
        if len(short) and "n_episodes" not in self._warned:
            self._warned.add("n_episodes")
            limit = (f"the cap n_steps={self.n_steps}; raise n_steps (it caps the steps per learner per iteration)"
                     if self.n_episodes != "auto" else
                     f"the cap of {cap} steps (episodes longer than the env's cap or n_steps={self.n_steps}); give "
                     "the env a time limit")
            warnings.warn(f"n_episodes={self.n_episodes!r}: sub-env {int(short[0])} completed only "
                          f"{int(completed[short[0]])} of its {int(targets[short[0]])} episodes within {limit}",
                          stacklevel=find_user_stacklevel())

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
        """With a fixed ``n_steps`` (``n_episodes=None``), warn once when a learner's rollout holds no whole
        episode, or the cut trailing episode is a large share (whole episodes warn at the cap instead)."""
        if self.n_episodes is not None:
            return
        buffer = self.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.rollout_last_dones)
        started = np.asarray(buffer.episode_starts, dtype=bool).sum(axis=0)
        no_episode = (started == 1) & ~self.rollout_last_dones  # one episode, cut by the end of the rollout
        dropped = (ids < 0).mean(axis=0)
        if no_episode.any() and "no_episode" not in self._warned:
            self._warned.add("no_episode")
            warnings.warn(f"sub-env {int(np.flatnonzero(no_episode)[0])} completed no episode in its "
                          f"n_steps={self.n_steps} steps: its gradient uses one truncated episode. Raise n_steps "
                          "to a multiple of the episode length, or leave n_episodes at 'auto' (the default)",
                          stacklevel=find_user_stacklevel())
        elif (dropped > 0.25).any() and "dropped" not in self._warned:
            self._warned.add("dropped")
            warnings.warn(f"{dropped.max():.0%} of a learner's steps belong to an episode cut by the end of the "
                          f"rollout and are dropped (n_steps={self.n_steps}); choose n_steps as a multiple of the "
                          "episode length, or leave n_episodes at 'auto' (the default) to collect whole episodes",
                          stacklevel=find_user_stacklevel())


def _grow(buffer: RolloutBuffer, size: int) -> None:
    """Make room for ``size`` steps in an SB3 rollout buffer that is full (whole episodes past ``n_steps``)."""
    def longer(array: np.ndarray) -> np.ndarray:
        return np.concatenate([array, np.zeros((size - array.shape[0], *array.shape[1:]), dtype=array.dtype)])

    for name in ("actions", "rewards", "episode_starts", "values", "log_probs", "returns", "advantages"):
        setattr(buffer, name, longer(getattr(buffer, name)))
    if isinstance(buffer.observations, dict):
        buffer.observations = {key: longer(value) for key, value in buffer.observations.items()}
    else:
        buffer.observations = longer(buffer.observations)
    buffer.buffer_size, buffer.full = size, False


def _observation_arrays(observations: Any) -> list[tuple[str, np.ndarray]]:
    values = observations.values() if isinstance(observations, dict) else [observations]
    return [("observation", np.asarray(v)) for v in values]

"""Turn PettingZoo ParallelEnv copies into one SB3 VecEnv whose sub-environments are the agents.

A SuperSuit-free, numpy-only replacement for ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` that keeps
what that route loses: ``terminal_observation`` and ``TimeLimit.truncated`` in the infos, working ``seed()``,
``get_attr`` / ``set_attr`` / ``env_method``, same-step auto-reset and Monitor-style ``episode`` infos.

Sub-environment ``i`` is agent ``i % n_agents`` of copy ``i // n_agents``. The module knows nothing about
learning algorithms; it only imports numpy, Gymnasium, PettingZoo and Stable-Baselines3.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_lapg.grouping import AgentGroupingMixin


class AgentVecEnv(AgentGroupingMixin, VecEnv):
    """SB3 VecEnv over the agents of several PettingZoo ParallelEnv copies.

    - all agents of all copies must share one observation space and one action space (else ValueError);
    - every agent acts every step; a copy's episode ends when all its agents are terminated or truncated, and they
      must end on the same step (else RuntimeError); the copy is then reset on that same step;
    - infos of every sub-environment carry the ParallelEnv's per-agent info plus ``TimeLimit.truncated``
      (truncated and not terminated); at an episode end also ``terminal_observation`` and
      ``episode = {"r": agent's return, "l": length, "t": seconds since creation}`` as SB3's Monitor writes;
    - ``seed(s)``: copy ``c`` is reset with seed ``s + c`` at the next :meth:`reset`;
      ``set_options``: the options of a copy's agents (which must agree) are passed to that copy's next reset;
    - ``get_attr`` / ``set_attr`` / ``env_method`` act on the copy a sub-environment belongs to (a method or
      assignment runs once per distinct copy; results are returned per requested index); reads and method
      look-ups go down the copy's wrapper chain to the first layer that has the name, assignments go to the
      outermost layer;
    - ``env_is_wrapped(Monitor)`` is True because the episode statistics are recorded here; other wrapper classes
      are looked up along the copies' ``.env`` / ``.aec_env`` chains.

    :param envs: ParallelEnv instances or zero-argument functions returning them (one per copy).
    """

    def __init__(self, envs: Sequence[ParallelEnv | Callable[[], ParallelEnv]]) -> None:
        if isinstance(envs, ParallelEnv) or not isinstance(envs, Sequence) or len(envs) == 0:
            raise ValueError(f"envs must be a non-empty sequence of ParallelEnv instances or factories, got {envs!r}")
        self.envs: list[ParallelEnv] = [e if isinstance(e, ParallelEnv) else e() for e in envs]
        if len({id(e.unwrapped) for e in self.envs}) != len(self.envs):
            raise ValueError("envs must be distinct ParallelEnv instances (one per copy); an instance was given twice")
        agents = list(self.envs[0].possible_agents)
        for c, env in enumerate(self.envs):
            if list(env.possible_agents) != agents:
                raise ValueError(
                    f"all copies must have the same possible_agents; copy 0 has {agents}, "
                    f"copy {c} has {env.possible_agents}"
                )
        obs_space = self.envs[0].observation_space(agents[0])
        act_space = self.envs[0].action_space(agents[0])
        for c, env in enumerate(self.envs):
            for a in agents:
                if env.observation_space(a) != obs_space or env.action_space(a) != act_space:
                    raise ValueError(
                        "all agents must share one observation space and one action space; "
                        f"{agents[0]} of copy 0 has {obs_space} / {act_space}, {a} of copy {c} has "
                        f"{env.observation_space(a)} / {env.action_space(a)}. Heterogeneous agents are not "
                        "supported (an SB3 VecEnv and MultiAgentPolicy have one space each): pad them to one "
                        "(SuperSuit's pad_observations_v0 / pad_action_space_v0)"
                    )
        if not isinstance(obs_space, spaces.Box):
            raise ValueError(f"the agents' observation space must be a gymnasium Box, got {obs_space}")
        self._init_grouping(len(self.envs), agents)
        self.num_envs = self.n_copies * self.n_agents  # VecEnv.__init__ calls get_attr, which needs it
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)
        self._buf_obs = np.zeros((self.num_envs, *obs_space.shape), dtype=obs_space.dtype)
        self._ep_returns = np.zeros(self.num_envs)
        self._ep_lengths = np.zeros(self.n_copies, dtype=np.int64)
        self._t_start = time.time()
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ core API
    def reset(self) -> VecEnvObs:
        """Reset every copy with the pending seeds / options (used once, as in DummyVecEnv)."""
        seeds, options = self._copy_seeds(), self._copy_options()
        for c in range(self.n_copies):
            self._reset_copy(c, seeds[c], options[c])
        self._reset_seeds()
        self._reset_options()
        return self._buf_obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions, one row per sub-environment."""
        actions = np.asarray(actions)
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions must have leading dimension num_envs={self.num_envs}, got shape {actions.shape}")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step every copy; finished copies are reset on the same step."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        n = self.n_agents
        for c, env in enumerate(self.envs):
            base = c * n
            joint = {a: actions[base + j] for j, a in enumerate(self.agents)}
            obs, rew, term, trunc, info = env.step(joint)
            ended = [bool(term.get(a, False) or trunc.get(a, False)) for a in self.agents]
            if any(ended) and not all(ended):
                raise RuntimeError(
                    f"agents of copy {c} ended their episodes on different steps "
                    f"({dict(zip(self.agents, ended, strict=True))}); "
                    "AgentVecEnv needs all agents of a copy to end together"
                )
            self._ep_lengths[c] += 1
            for j, a in enumerate(self.agents):
                i = base + j
                r = float(rew[a])
                rewards[i] = r
                self._ep_returns[i] += r
                self._buf_obs[i] = obs[a]
                infos[i] = dict(info.get(a, {}))
                infos[i]["TimeLimit.truncated"] = bool(trunc.get(a, False) and not term.get(a, False))
            if ended[0]:
                t = round(time.time() - self._t_start, 6)
                for j, a in enumerate(self.agents):
                    i = base + j
                    dones[i] = True
                    infos[i]["terminal_observation"] = np.array(obs[a], dtype=self.observation_space.dtype)
                    ret, length = round(float(self._ep_returns[i]), 6), int(self._ep_lengths[c])
                    infos[i]["episode"] = {"r": ret, "l": length, "t": t}
                self._reset_copy(c, None, None)
        return self._buf_obs.copy(), rewards, dones, infos

    def _reset_copy(self, c: int, seed: int | None, options: dict[str, Any] | None) -> None:
        obs, infos = self.envs[c].reset(seed=seed, options=options or None)
        missing = [a for a in self.agents if a not in obs]
        if missing:
            raise RuntimeError(f"copy {c} returned no reset observation for agents {missing}")
        for j, a in enumerate(self.agents):
            i = c * self.n_agents + j
            self._buf_obs[i] = obs[a]
            self.reset_infos[i] = dict(infos.get(a, {})) if isinstance(infos, dict) else {}
            self._ep_returns[i] = 0.0
        self._ep_lengths[c] = 0

    def close(self) -> None:
        """Close every copy."""
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ attribute access
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the copy of every requested sub-environment, looked up along its wrapper chain."""
        idx, _ = self._distinct_copies(indices)
        return [_chain_getattr(self.envs[self.copy_of(i)], attr_name) for i in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """``setattr`` once on every copy the requested sub-environments belong to."""
        _, copies = self._distinct_copies(indices)
        for c in copies:
            setattr(self.envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method once per distinct copy; the result is repeated for each requested index of that copy."""
        idx, copies = self._distinct_copies(indices)
        results = {c: _chain_getattr(self.envs[c], method_name)(*method_args, **method_kwargs) for c in copies}
        return [results[self.copy_of(i)] for i in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """True for SB3's Monitor (statistics are recorded here), else whether a copy's wrapper chain has the class."""
        idx, _ = self._distinct_copies(indices)
        if wrapper_class is Monitor:
            return [True] * len(idx)
        return [_chain_has(self.envs[self.copy_of(i)], wrapper_class) for i in idx]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each sub-environment's copy rendered (``render_mode="rgb_array"`` copies only)."""
        if self.render_mode != "rgb_array":
            warnings.warn(f"render_mode is {self.render_mode}, but get_images needs 'rgb_array'.", stacklevel=2)
            return [None] * self.num_envs
        images = [env.render() for env in self.envs]
        return [images[c] for c in self.copy_index]


def _chain(env: Any) -> list[Any]:
    """The env, then what it wraps (``.env`` for PettingZoo wrappers, ``.aec_env`` for aec_to_parallel)."""
    chain: list[Any] = []
    while env is not None and all(env is not e for e in chain):
        chain.append(env)
        inner = getattr(env, "env", None)
        env = inner if inner is not None else getattr(env, "aec_env", None)
    return chain


def _chain_has(env: Any, wrapper_class: type) -> bool:
    return any(isinstance(e, wrapper_class) for e in _chain(env))


def _chain_getattr(env: Any, name: str) -> Any:
    """``getattr`` on the outermost layer that has ``name`` (as Gymnasium's ``get_wrapper_attr``)."""
    for layer in _chain(env):
        if hasattr(layer, name):
            return getattr(layer, name)
    raise AttributeError(f"{type(env).__name__} and the environments it wraps have no attribute {name!r}")

"""Batched Cooperative Navigation: B independent copies of an N-agent MPE world stepped as arrays.

This is the engine behind every public interface in :mod:`sb3_lapg.envs.cooperative_navigation_v0` (PettingZoo
ParallelEnv and AEC env, Gymnasium env, SB3 VecEnvs). Physics are mpe2's ``simple_spread_v4`` (``_v3`` in mpe2 1.1;
identical physics; see
:mod:`sb3_lapg.envs.cooperative_navigation.physics`);
two reward modes are offered:

``"simple_spread"``
    exactly mpe2's: ``r_i = (1 - local_ratio) * global + local_ratio * local_i`` with
    ``global = -sum_l min_a |p_a - q_l|`` and ``local_i = -#{j != i : |p_i - p_j| < 0.3}``.
``"lapg"``
    the LAPG paper's modified task: agent m covers its own landmark m,
    ``r_m = -|p_m - q_m| - collision_penalty * #{j != m : |p_m - p_j| < 0.3}``.

In both modes the per-agent reward is finally multiplied by ``reward_coefs[m]`` (all ones by default, which leaves
mpe2's rewards untouched).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding

import sb3_lapg.envs.cooperative_navigation.physics as phys
from sb3_lapg.envs.cooperative_navigation.checks import (
    REWARD_MODES,
    check_mpe2_options,
    check_reward_coefs,
    check_spawn,
)
from sb3_lapg.validation import check_bool, check_choice, check_int, check_real, short

#: caps on the world's size (a mistyped number should not exhaust memory: the pairwise terms are O(B·N²))
MAX_AGENTS = 256
MAX_COPIES = 65_536


class CooperativeNavigationCore:
    """State and dynamics of ``n_copies`` worlds of ``N`` agents and ``N`` landmarks.

    Every copy has its own random generator, so copy ``c`` seeded with ``s`` draws exactly what a single
    environment (or mpe2's ``simple_spread_v4`` / ``_v3``) seeded with ``s`` draws.

    :param n_copies: number of independent worlds B.
    :param N: number of agents (= number of landmarks).
    :param reward: ``"lapg"`` or ``"simple_spread"``.
    :param local_ratio: weight of the local (collision) term in ``"simple_spread"`` mode, in ``[0, 1]``;
        unused in ``"lapg"`` mode.
    :param max_cycles: episode length; copies are truncated once they have made ``max_cycles`` steps.
    :param continuous_actions: ``Box(0, 1, (5,))`` actions instead of ``Discrete(5)``.
    :param reward_coefs: positive per-agent reward multipliers c_m (default all 1).
    :param collision_penalty: penalty per overlapping other agent in ``"lapg"`` mode (default 1, as mpe2).
    :param spawn_low: lower corner of the uniform initial-position box, a number or (x, y) (default -1).
    :param spawn_high: upper corner of that box (default 1).
    :param mpe2_options: mpe2 ``simple_spread`` options at the value reproduced exactly (mpe2's defaults, e.g.
        ``terminate_on_success=False``, ``radius=None``); any other value is refused by name
        (:data:`~sb3_lapg.envs.cooperative_navigation.checks.MPE2_FIXED_OPTIONS`).
    """

    def __init__(
        self,
        n_copies: int,
        N: int = 3,
        reward: str = "lapg",
        local_ratio: float = 0.5,
        max_cycles: int = 25,
        continuous_actions: bool = False,
        reward_coefs: Sequence[float] | np.ndarray | None = None,
        collision_penalty: float = 1.0,
        spawn_low: float | Sequence[float] = -1.0,
        spawn_high: float | Sequence[float] = 1.0,
        **mpe2_options: Any,
    ) -> None:
        check_mpe2_options(mpe2_options)
        self.n_copies = check_int("n_copies", n_copies, 1, MAX_COPIES)
        self.N = check_int("N", N, 1, MAX_AGENTS)
        self.reward_mode: str = check_choice("reward", reward, REWARD_MODES)
        self.local_ratio = check_real("local_ratio", local_ratio, 0.0, 1.0)
        self.max_cycles = max_cycles
        self.continuous_actions = check_bool("continuous_actions", continuous_actions)
        self.reward_coefs = check_reward_coefs(reward_coefs, self.N)
        self.collision_penalty = check_real("collision_penalty", collision_penalty, 0.0)
        low, high = check_spawn(spawn_low, spawn_high)
        self.spawn_low = np.tile(low, (self.n_copies, 1))
        self.spawn_high = np.tile(high, (self.n_copies, 1))

        B, n = self.n_copies, self.N
        self.agent_pos = np.zeros((B, n, 2))
        self.agent_vel = np.zeros((B, n, 2))
        self.landmark_pos = np.zeros((B, n, 2))
        self.steps = np.zeros(B, dtype=np.int64)
        self.rngs: list[np.random.Generator | None] = [None] * B
        # others[i] = the other agents in ascending order, the order of mpe2's observation
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)
        self._rows = np.arange(n)[:, None]
        self._offdiag = ~np.eye(n, dtype=bool)
        self._pairs: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ configuration
    @property
    def max_cycles(self) -> int:
        """Episode length (settable; PettingZoo's API test sets it)."""
        return self._max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self._max_cycles = check_int("max_cycles", value, 1)

    @property
    def obs_dim(self) -> int:
        """Length of one agent's observation: 6N (simple_spread) or 6N + 2 (lapg)."""
        return 6 * self.N if self.reward_mode == "simple_spread" else 6 * self.N + 2

    @property
    def state_dim(self) -> int:
        """Length of the flat global state: agent positions, agent velocities, landmark positions (6N)."""
        return 6 * self.N

    # ------------------------------------------------------------------ reset
    def seed(self, copy: int, seed: int | None) -> None:
        """Give copy ``copy`` a fresh generator (``seed=None``: OS entropy), as ``gymnasium.Env.reset`` does."""
        self.rngs[copy], _ = seeding.np_random(seed)

    def rng(self, copy: int) -> np.random.Generator:
        """The generator of ``copy``, created unseeded on first use."""
        rng = self.rngs[copy]
        if rng is None:
            self.seed(copy, None)
            rng = self.rngs[copy]
        return rng  # type: ignore[return-value]

    def reset_copy(self, copy: int, seed: int | None = None, options: Mapping[str, Any] | None = None) -> None:
        """Start a new episode in one copy.

        Draw order is mpe2's: all agent positions, then all landmark positions, each ``U(spawn_low, spawn_high)``
        per coordinate (default ``U(-1, 1)``); velocities are zero.

        :param seed: reseed this copy's generator first (otherwise it continues).
        :param options: ``spawn_low`` / ``spawn_high`` change this copy's box for this and all later resets
            (so the choice survives VecEnv auto-resets); ``state`` = ``{"agent_pos", "landmark_pos"[, "agent_vel"]}``
            (arrays ``(N, 2)``) sets this episode's initial state exactly and draws nothing. Other keys are ignored.
        """
        if seed is not None:
            self.seed(copy, seed)
        options = options or {}
        if "spawn_low" in options or "spawn_high" in options:
            low, high = check_spawn(
                options.get("spawn_low", self.spawn_low[copy]), options.get("spawn_high", self.spawn_high[copy])
            )
            self.spawn_low[copy], self.spawn_high[copy] = low, high
        if options.get("state") is not None:
            self.set_state(copy, options["state"])
        else:
            rng = self.rng(copy)
            low, high = self.spawn_low[copy], self.spawn_high[copy]
            self.agent_pos[copy] = rng.uniform(low, high, (self.N, 2))
            self.landmark_pos[copy] = rng.uniform(low, high, (self.N, 2))
            self.agent_vel[copy] = 0.0
        self.steps[copy] = 0
        self._pairs = None

    def reset_copies(
        self,
        copies: Sequence[int] | np.ndarray,
        seeds: Sequence[int | None] | None = None,
        options: Sequence[Mapping[str, Any] | None] | None = None,
    ) -> None:
        """Reset several copies; ``seeds[k]`` / ``options[k]`` go to ``copies[k]``.

        The loop only draws random numbers (each copy has its own generator); stepping is loop-free.
        """
        for k, c in enumerate(copies):
            self.reset_copy(int(c), None if seeds is None else seeds[k], None if options is None else options[k])

    def get_state(self, copy: int) -> dict[str, np.ndarray]:
        """Copies of one world's state: ``agent_pos``, ``agent_vel``, ``landmark_pos`` (each ``(N, 2)``), ``steps``."""
        return {
            "agent_pos": self.agent_pos[copy].copy(),
            "agent_vel": self.agent_vel[copy].copy(),
            "landmark_pos": self.landmark_pos[copy].copy(),
            "steps": int(self.steps[copy]),
        }

    def set_state(self, copy: int, state: Mapping[str, Any]) -> None:
        """Overwrite one world's state; ``agent_vel`` defaults to zero, ``steps`` is left unchanged unless given."""
        if not isinstance(state, Mapping) or "agent_pos" not in state or "landmark_pos" not in state:
            raise ValueError(
                "state must be a mapping with keys 'agent_pos' and 'landmark_pos' (and optionally 'agent_vel', "
                f"'steps'), got {short(state)}"
            )
        for key in ("agent_pos", "agent_vel", "landmark_pos"):
            if key not in state:
                continue
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape != (self.N, 2) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"state[{key!r}] must be a finite array of shape ({self.N}, 2), got {short(state[key])}"
                )
            getattr(self, key)[copy] = arr
        if "agent_vel" not in state:
            self.agent_vel[copy] = 0.0
        if "steps" in state:
            self.steps[copy] = check_int("state['steps']", state["steps"], 0)
        self._pairs = None

    # ------------------------------------------------------------------ step
    def control(self, actions: Any) -> np.ndarray:
        """Validate actions and convert them to control forces ``(B, N, 2)``.

        :param actions: ``(B, N)`` integers in ``[0, 5)`` (discrete) or ``(B, N, 5)`` numbers (continuous,
            clipped to ``[0, 1]`` as mpe2's ``ClipOutOfBoundsWrapper`` does); any array of that size is reshaped.
        """
        a = np.asarray(actions)
        B, n = self.n_copies, self.N
        if self.continuous_actions:
            if a.size != B * n * 5:
                raise ValueError(f"actions must have {B * n * 5} entries (shape ({B}, {n}, 5)), got shape {a.shape}")
            if not np.issubdtype(a.dtype, np.floating):
                a = a.astype(np.float64)
            if np.isnan(a).any():
                raise ValueError(f"actions must not contain NaN, got {short(actions)}")
            return phys.continuous_control(a.reshape(B, n, 5))
        if a.size != B * n:
            raise ValueError(f"actions must have {B * n} entries (shape ({B}, {n})), got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.integer):
            if not (np.issubdtype(a.dtype, np.number) and np.all(a == np.round(a))):
                raise ValueError(f"discrete actions must be integers in [0, 5), got {short(actions)}")
            a = a.astype(np.int64)
        if a.min() < 0 or a.max() >= phys.N_DISCRETE_ACTIONS:
            raise ValueError(f"discrete actions must be integers in [0, 5), got {short(actions)}")
        return phys.discrete_control(a.reshape(B, n))

    def step(self, actions: Any) -> np.ndarray:
        """Advance every copy by one step and return the per-agent rewards ``(B, N)`` (float64, scaled).

        Truncation is not applied here (see :meth:`truncated`); callers reset finished copies themselves.
        """
        control = self.control(actions)
        delta, dist = self._pair_geometry()
        force = control + phys.contact_forces(delta, dist)
        self.agent_vel = phys.integrate(self.agent_pos, self.agent_vel, force)
        self.steps += 1
        self._pairs = None
        return self.rewards()

    def truncated(self) -> np.ndarray:
        """``(B,)`` bools: the copy has made ``max_cycles`` steps."""
        return self.steps >= self._max_cycles

    def _pair_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        # Cached between a step's reward/observation and the next step's contact forces (same positions).
        if self._pairs is None:
            self._pairs = phys.pairwise_delta_dist(self.agent_pos)
        return self._pairs

    # ------------------------------------------------------------------ reward and observations
    def collision_counts(self) -> np.ndarray:
        """``(B, N)`` number of OTHER agents closer than the sum of radii (strict ``<``, mpe2's ``is_collision``)."""
        _, dist = self._pair_geometry()
        return ((dist < 2 * phys.AGENT_SIZE) & self._offdiag).sum(axis=-1)

    def rewards(self) -> np.ndarray:
        """Per-agent rewards ``(B, N)`` of the current state (float64, multiplied by ``reward_coefs``)."""
        collisions = self.collision_counts()
        if self.reward_mode == "simple_spread":
            diff = self.agent_pos[:, :, None, :] - self.landmark_pos[:, None, :, :]
            dist_al = np.sqrt(np.square(diff).sum(axis=-1))  # (B, agent, landmark)
            global_rew = -dist_al.min(axis=1).sum(axis=-1)
            local_rew = -1.0 * collisions
            rew = global_rew[:, None] * (1 - self.local_ratio) + local_rew * self.local_ratio
        else:
            own = np.sqrt(np.square(self.agent_pos - self.landmark_pos).sum(axis=-1))
            rew = -own - self.collision_penalty * collisions
        return rew * self.reward_coefs

    def agent_observations(self) -> np.ndarray:
        """Per-agent observations ``(B, N, obs_dim)`` as float32.

        ``"simple_spread"`` (mpe2's, 6N): own vel (2), own pos (2), landmark l - own pos for every l (2N),
        other agent j - own pos for j != i ascending (2(N-1)), other agents' comm (2(N-1), always 0).
        ``"lapg"`` (global state from the agent's view, 6N + 2): own vel (2), own pos (2), own target landmark
        - own pos (2), landmark l - own pos for every l (2N), other agent j - own pos (2(N-1)), other agents'
        velocities (2(N-1)), both for j != i ascending.
        """
        B, n = self.n_copies, self.N
        delta, _ = self._pair_geometry()
        pos, vel = self.agent_pos, self.agent_vel
        landmark_rel = (self.landmark_pos[:, None, :, :] - pos[:, :, None, :]).reshape(B, n, 2 * n)
        # p_j - p_i == -(p_i - p_j) exactly in floating point
        other_rel = (-delta[:, self._rows, self._others]).reshape(B, n, 2 * (n - 1))
        if self.reward_mode == "simple_spread":
            parts = [vel, pos, landmark_rel, other_rel, np.zeros((B, n, 2 * (n - 1)))]
        else:
            target_rel = self.landmark_pos - pos
            other_vel = vel[:, self._others].reshape(B, n, 2 * (n - 1))
            parts = [vel, pos, target_rel, landmark_rel, other_rel, other_vel]
        return np.concatenate(parts, axis=-1).astype(np.float32)

    def state(self) -> np.ndarray:
        """Flat global state ``(B, 6N)`` float32: agent positions, agent velocities, landmark positions (x, y each)."""
        B = self.n_copies
        parts = [self.agent_pos.reshape(B, -1), self.agent_vel.reshape(B, -1), self.landmark_pos.reshape(B, -1)]
        return np.concatenate(parts, axis=-1).astype(np.float32)

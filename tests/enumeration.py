"""Exact expectations of the package's own estimators: every rollout its sampler can produce, enumerated.

The package's ``collect_round`` is run once per path of a tree of random choices (the reset state, every action,
every termination): a scripted env and a scripted policy take the choices of the path, and when the sampler asks
for one beyond it, :class:`Branch` stops the run and the path is extended by each possible outcome. So the rollouts,
the episodes the sampler keeps and where it stops are the package's own; the probabilities of the paths, the score
vectors and the exact gradients (:func:`exact_loss_gradient`) are computed here, in float64, from the policy's
parameters and the MDP's tables only.

The MDPs have random episode lengths: a step ends the episode with a probability that depends on the state and the
action, and a time limit ``T`` truncates it.
"""

from __future__ import annotations

import inspect
import itertools
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from pettingzoo import ParallelEnv

GAMMA = 0.9
# the single-agent MDP: s' = NEXT[s, a], the episode ends after (s, a) with probability QUIT[s, a], or at T steps
S, A, T = 2, 2, 3
RHO = np.array([0.6, 0.4])
NEXT = np.array([[0, 1], [1, 0]])
QUIT = np.array([[0.2, 0.6], [0.5, 0.1]])
R = np.array([[1.0, 0.0], [0.25, 2.0]])  # exact in float32, as SB3's buffer stores rewards
# the two-agent game (one shared state, both agents see it; the episode ends for both together):
# s' = a_0, ends after (s, a_0, a_1) with probability QUIT2, or at T2 steps; agent m's reward R2[m, s, a_0, a_1]
T2 = 2
QUIT2 = np.array([[[0.3, 0.7], [0.5, 0.1]], [[0.6, 0.2], [0.4, 0.8]]])
R2 = np.array([[[[1.0, 0.0], [0.5, 2.0]], [[0.25, 1.5], [1.0, 0.375]]],
               [[[0.0, 1.0], [2.0, 0.5]], [[1.25, 0.125], [0.25, 1.75]]]])


class Branch(Exception):
    """The sampler asked for a choice beyond the path: its outcomes have these probabilities."""

    def __init__(self, probs: np.ndarray) -> None:
        super().__init__(len(probs))
        self.probs = probs


class Path:
    """The choices of one path, consumed in the order the sampler asks for them, with their probability."""

    def __init__(self, prefix: list[int]) -> None:
        self.prefix, self.used, self.prob = prefix, 0, 1.0

    def pick(self, probs: np.ndarray) -> int:
        if self.used == len(self.prefix):
            raise Branch(np.asarray(probs, dtype=np.float64))
        k = self.prefix[self.used]
        self.used += 1
        self.prob *= float(probs[k])
        return k


class Holder:
    """Where the scripted env and policy find the current path."""

    path: Path


def paths(run: Callable[[Path], Any]) -> Iterator[tuple[float, Any]]:
    """``(probability, run(path))`` for every complete path (depth first); outcomes of probability 0 are skipped."""
    stack: list[list[int]] = [[]]
    while stack:
        prefix = stack.pop()
        path = Path(prefix)
        try:
            result = run(path)
        except Branch as branch:
            stack.extend(prefix + [k] for k in range(len(branch.probs)) if branch.probs[k] > 0)
            continue
        yield path.prob, result


class ScriptedMDP(gym.Env):
    """The single-agent MDP, its randomness taken from ``holder.path``; one-hot observations."""

    def __init__(self, holder: Holder) -> None:
        self.holder = holder
        self.observation_space = spaces.Box(0.0, 1.0, (S,), dtype=np.float32)
        self.action_space = spaces.Discrete(A)
        self._max_episode_steps = T  # the episode cap, where the package looks for one
        self.state, self.t = 0, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.state, self.t = self.holder.path.pick(RHO), 0
        return np.eye(S, dtype=np.float32)[self.state], {}

    def step(self, action):
        s, a = self.state, int(action)
        self.t += 1
        truncated = self.t >= T
        terminated = False if truncated else bool(self.holder.path.pick(np.array([1 - QUIT[s, a], QUIT[s, a]])))
        self.state = int(NEXT[s, a])
        return np.eye(S, dtype=np.float32)[self.state], float(R[s, a]), terminated, truncated, {}


class ScriptedGame(ParallelEnv):
    """The two-agent game, its randomness taken from ``holder.path``."""

    metadata = {"name": "scripted_game_v0"}
    render_mode = None
    possible_agents = ["agent_0", "agent_1"]

    def __init__(self, holder: Holder) -> None:
        self.holder = holder
        self.agents: list[str] = []
        self.max_cycles = T2
        self.state, self.t = 0, 0

    def observation_space(self, agent):
        return spaces.Box(0.0, 1.0, (S,), dtype=np.float32)

    def action_space(self, agent):
        return spaces.Discrete(A)

    def _obs(self) -> dict[str, np.ndarray]:
        return {a: np.eye(S, dtype=np.float32)[self.state] for a in self.possible_agents}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.state, self.t = self.holder.path.pick(RHO), 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        s, a0, a1 = self.state, int(actions["agent_0"]), int(actions["agent_1"])
        self.t += 1
        truncated = self.t >= T2
        quit_ = QUIT2[s, a0, a1]
        terminated = False if truncated else bool(self.holder.path.pick(np.array([1 - quit_, quit_])))
        rewards = {agent: float(R2[m, s, a0, a1]) for m, agent in enumerate(self.possible_agents)}
        self.state = a0
        obs = self._obs()
        self.agents = [] if terminated or truncated else list(self.possible_agents)
        return (obs, rewards, {a: terminated for a in obs}, {a: truncated for a in obs}, {a: {} for a in obs})


# ----------------------------------------------------------------------------------------- the policies
def linear_softmax(weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """``(S, A)`` log π(a|s) of logits ``weight @ one_hot(s) + bias`` (SB3's action net without hidden layers)."""
    return th.log_softmax(weight.T + bias, dim=1)


def script_policy(policy: Any, holder: Holder, probs: Callable[[int, int], np.ndarray]) -> None:
    """Make ``policy(obs)`` draw row i's action from the path, with probabilities ``probs(i, s)`` (s: the one-hot
    observation's state). Its log-probabilities are not used by the estimators."""

    def forward(obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        states = obs.reshape(obs.shape[0], -1).argmax(dim=1).tolist()
        actions = [holder.path.pick(probs(i, s)) for i, s in enumerate(states)]
        return th.tensor(actions), th.zeros(len(actions))

    policy.forward = forward


def score_table(log_pi: Callable[[list[th.Tensor]], th.Tensor], leaves: list[th.Tensor]) -> th.Tensor:
    """``(*index, P)``: ∇ log π for every entry of the table ``log_pi(leaves)``, flattened in ``leaves``' order."""
    table = log_pi(leaves)
    out = th.zeros(*table.shape, sum(p.numel() for p in leaves), dtype=th.float64)
    for index in itertools.product(*(range(n) for n in table.shape)):
        grads = th.autograd.grad(table[index], leaves, retain_graph=True)
        out[index] = th.cat([g.reshape(-1) for g in grads])
    return out


def batch_estimate(batch: Any, scores: th.Tensor, n_learners: int, joint: bool = False,
                   weights: th.Tensor | None = None) -> th.Tensor:
    """``(M, P)`` Σ over learner m's weightings of Σ_τ w_τ ∇log π(a_τ|s_τ), divided by its N_m, in float64, with
    the scores of ``scores[s, a]`` (``joint``: ``scores[j, s, a]`` summed over the agents j of a joint sample)."""
    w = (batch.weights if weights is None else weights).double()  # (G, K, L)
    states = batch.observations.argmax(dim=-1)
    actions = batch.actions.long()
    if joint:  # (G, L, N): the joint score is the sum of every agent's own
        agents = th.arange(states.shape[-1])
        per_step = scores[agents, states, actions].sum(dim=2)
    else:
        per_step = scores[states, actions]  # (G, L, P)
    grads = th.einsum("gkl,glp->gkp", w, per_step)
    out = th.zeros(n_learners, scores.shape[-1], dtype=th.float64)
    for g, k in zip(*np.nonzero(batch.owner >= 0), strict=True):
        out[batch.owner[g, k]] += grads[g, k]
    return out / th.as_tensor(batch.n_episodes, dtype=th.float64)[:, None]


def learner_batch(setting: Any, buffer: Any, last_dones: np.ndarray, **kwargs: Any) -> Any:
    """The setting's batch with float64 weights (where this version can give them: on a release before the
    ``dtype`` argument, float32, which still tells the biases apart: they are ~1e-2, float32 rounding ~1e-7)."""
    if "dtype" in inspect.signature(setting.learner_batch).parameters:
        kwargs["dtype"] = th.float64
    return setting.learner_batch(buffer, last_dones, GAMMA, **kwargs)


# ----------------------------------------------------------------------------------------- exact targets
def episodes(n_agents: int = 1) -> Iterator[tuple[list[int], list[tuple[int, ...]], list[float]]]:
    """Every episode of the MDP (``n_agents=1``) or of the game (2): states, joint actions and the probability
    factors that do not depend on θ (reset and transitions)."""
    horizon = T if n_agents == 1 else T2

    def grow(states, actions, p):
        s = states[-1]
        for joint in itertools.product(range(A), repeat=n_agents):
            quit_ = QUIT[s, joint[0]] if n_agents == 1 else QUIT2[s, joint[0], joint[1]]
            nxt = int(NEXT[s, joint[0]]) if n_agents == 1 else joint[0]
            if len(actions) + 1 == horizon:
                yield states, [*actions, joint], p
                continue
            yield states, [*actions, joint], p * quit_
            yield from grow([*states, nxt], [*actions, joint], p * (1 - quit_))

    for s0 in range(S):
        yield from grow([s0], [], RHO[s0])


def exact_loss_gradient(log_pis: Callable[[list[th.Tensor]], list[th.Tensor]], leaves: list[th.Tensor],
                        n_agents: int = 1) -> th.Tensor:
    """``(n_agents, P)`` ∇L_m = −∇ E[Σ_t γ^t r_{m,t}] over one whole episode, by enumeration and autograd;
    ``log_pis(leaves)`` gives every agent's ``(S, A)`` log π_j."""
    tables = log_pis(leaves)
    objective = [th.zeros((), dtype=th.float64) for _ in range(n_agents)]
    for states, actions, p in episodes(n_agents):
        logp = sum(tables[j][s, a[j]] for s, a in zip(states, actions, strict=True) for j in range(n_agents))
        prob = p * th.exp(logp)
        for m in range(n_agents):
            rewards = [R[s, a[0]] if n_agents == 1 else R2[m, s, a[0], a[1]] for s, a in zip(states, actions,
                                                                                          strict=True)]
            objective[m] = objective[m] + prob * float(np.sum(GAMMA ** np.arange(len(rewards)) * rewards))
    grads = [th.autograd.grad(-J, leaves, retain_graph=True) for J in objective]
    return th.stack([th.cat([g.reshape(-1) for g in grad]) for grad in grads])

"""A small tabular MDP whose truncated discounted return is computed exactly by enumerating trajectories."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

N_STATES, N_ACTIONS, HORIZON = 2, 2, 3
RHO = np.array([0.7, 0.3])
# P[s, a, s'] and r[s, a]
P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.6, 0.4], [0.3, 0.7]]])
R = np.array([[1.0, 0.0], [0.2, 2.0]])


class TabularMDP(gym.Env):
    """One-hot observations, Discrete actions, truncated after ``HORIZON`` steps."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (N_STATES,), dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._state = 0
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.eye(N_STATES, dtype=np.float32)[self._state]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = int(self.np_random.choice(N_STATES, p=RHO))
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        reward = float(R[self._state, action])
        self._state = int(self.np_random.choice(N_STATES, p=P[self._state, action]))
        self._t += 1
        return self._obs(), reward, False, self._t >= HORIZON, {}


def trajectories():
    """Every (s_0, a_0, ..., s_{H-1}, a_{H-1}) with its probability factors that do not depend on θ."""
    for states in itertools.product(range(N_STATES), repeat=HORIZON):
        env_prob = RHO[states[0]]
        for actions in itertools.product(range(N_ACTIONS), repeat=HORIZON):
            p = env_prob * np.prod([P[states[t], actions[t], states[t + 1]] for t in range(HORIZON - 1)])
            if p > 0:
                yield states, actions, p


def exact_return_and_estimator_moments(weight: th.Tensor, bias: th.Tensor, gamma: float, estimator: str,
                                       values: np.ndarray | None = None):
    """J(θ) = E[Σ_t γ^t r_t] by enumeration, its gradient by autograd, and the exact mean and variance of one
    episode's estimate of ∇L = −∇J (per coordinate) under the same enumeration.

    :param values: a state baseline V(s) of the loss, ``(N_STATES,)``, or a time-and-state one V(τ, s),
        ``(HORIZON, N_STATES)``; the estimate's weight at step τ is then w_τ − γ^τ V(s_τ) (resp. V(τ, s_τ)). Or a
        callable ``values(states, actions, rewards) -> (HORIZON,)``, a baseline of the history: its entry τ may use
        s_0..s_τ, a_0..a_{τ−1} and r_0..r_{τ−1} only (the caller's promise).
    """
    weight = weight.detach().double().requires_grad_(True)
    bias = bias.detach().double().requires_grad_(True)
    log_pi = th.log_softmax(weight.T + bias, dim=1)  # (S, A): logits = W one_hot(s) + b
    J = 0.0
    per_traj = []
    for states, actions, p_env in trajectories():
        logp = th.stack([log_pi[s, a] for s, a in zip(states, actions, strict=True)])
        prob = p_env * th.exp(logp.sum())
        rewards = np.array([R[s, a] for s, a in zip(states, actions, strict=True)])
        J = J + prob * float((gamma ** np.arange(HORIZON) * rewards).sum())
        per_traj.append((prob, logp, rewards, states))
    grad_J = th.autograd.grad(J, [weight, bias], retain_graph=True)
    grad_J = th.cat([g.reshape(-1) for g in grad_J])
    mean = th.zeros_like(grad_J)
    second = th.zeros_like(grad_J)
    for prob, logp, rewards, states in per_traj:
        losses = -(gamma ** np.arange(HORIZON)) * rewards
        if estimator == "gpomdp":
            coef = np.cumsum(losses[::-1])[::-1].copy()
        else:
            coef = np.full(HORIZON, losses.sum())
        if callable(values):
            coef = coef - gamma ** np.arange(HORIZON) * np.asarray(values(states, actions, rewards))
        elif values is not None:
            table = np.asarray(values)
            baseline = table[list(states)] if table.ndim == 1 else table[np.arange(HORIZON), list(states)]
            coef = coef - gamma ** np.arange(HORIZON) * baseline
        g = th.autograd.grad((th.as_tensor(coef) * logp).sum(), [weight, bias], retain_graph=True)
        g = th.cat([x.reshape(-1) for x in g])
        mean = mean + prob.detach() * g
        second = second + prob.detach() * g**2
    return float(J.detach()), grad_J.detach(), mean.detach(), (second - mean**2).detach()


def exact_state_values(weight: th.Tensor, bias: th.Tensor, gamma: float) -> np.ndarray:
    """V(s) = E[Σ_{t≥0} γ^t ℓ_t | s_0 = s] of the loss over the full horizon, by enumeration (a good baseline)."""
    log_pi = th.log_softmax(weight.detach().double().T + bias.detach().double(), dim=1).exp().numpy()
    totals, masses = np.zeros(N_STATES), np.zeros(N_STATES)
    for states, actions, p_env in trajectories():
        p = p_env * np.prod([log_pi[s, a] for s, a in zip(states, actions, strict=True)]) / RHO[states[0]]
        losses = -np.array([R[s, a] for s, a in zip(states, actions, strict=True)]) * gamma ** np.arange(HORIZON)
        totals[states[0]] += p * losses.sum()
        masses[states[0]] += p
    return totals / masses


def _pi(weight: th.Tensor, bias: th.Tensor) -> np.ndarray:
    return th.softmax(weight.detach().double().T + bias.detach().double(), dim=1).numpy()  # (S, A)


def exact_mean_weights(weight: th.Tensor, bias: th.Tensor, gamma: float, estimator: str,
                       scale: float = 1.0) -> np.ndarray:
    """E[w_j] under π(·; θ) of the ordinary weight at step j ``(HORIZON,)``: the fixed baseline that the
    leave-one-out baseline (the mean of the other episodes' weights at j) estimates."""
    pi = _pi(weight, bias)
    mean = np.zeros(HORIZON)
    for states, actions, p_env in trajectories():
        p = p_env * np.prod([pi[s, a] for s, a in zip(states, actions, strict=True)])
        losses = -scale * gamma ** np.arange(HORIZON) * np.array([R[s, a] for s, a in zip(states, actions,
                                                                                          strict=True)])
        w = np.cumsum(losses[::-1])[::-1] if estimator == "gpomdp" else np.full(HORIZON, losses.sum())
        mean += p * w
    return mean


def exact_importance_moments(behaviour: tuple[th.Tensor, th.Tensor], target: tuple[th.Tensor, th.Tensor],
                             gamma: float, estimator: str, clip: float | None = None, scale: float = 1.0,
                             state_values: np.ndarray | None = None, step_baseline: np.ndarray | None = None):
    """Exact mean and per-coordinate variance of ONE episode's importance-weighted estimate of ∇L(θ̂), the episode
    sampled under θ^k (``behaviour``) and the score taken at θ̂ (``target``), by enumeration.

    ρ_t = Π_{τ≤t} π̂(a_τ|s_τ)/π_k(a_τ|s_τ), truncated to min(ρ_t, clip). G(PO)MDP's weight at τ is
    Σ_{t≥τ} ρ_t γ^t ℓ_t − ρ_τ b_τ, REINFORCE's ρ_{H−1} (Σ_t γ^t ℓ_t − b_τ), with ℓ = −scale·r and b_τ either
    γ^τ V(s_τ) (``state_values``, already scaled) or a fixed per-step baseline (``step_baseline``).
    """
    pi_k = _pi(*behaviour)
    weight = target[0].detach().double().requires_grad_(True)
    bias = target[1].detach().double().requires_grad_(True)
    log_pi = th.log_softmax(weight.T + bias, dim=1)
    pi_hat = log_pi.detach().exp().numpy()
    discount = gamma ** np.arange(HORIZON)
    mean, second = 0.0, 0.0
    for states, actions, p_env in trajectories():
        pairs = list(zip(states, actions, strict=True))
        p = p_env * np.prod([pi_k[s, a] for s, a in pairs])
        rho = np.cumprod([pi_hat[s, a] / pi_k[s, a] for s, a in pairs])
        if clip is not None:
            rho = np.minimum(rho, clip)
        losses = -scale * discount * np.array([R[s, a] for s, a in pairs])
        b = np.zeros(HORIZON)
        if state_values is not None:
            b = discount * np.asarray(state_values)[list(states)]
        elif step_baseline is not None:
            b = np.asarray(step_baseline, dtype=np.float64)
        if estimator == "gpomdp":
            coef = np.cumsum((rho * losses)[::-1])[::-1] - rho * b
        else:
            coef = rho[-1] * (losses.sum() - b)
        logp = th.stack([log_pi[s, a] for s, a in pairs])
        g = th.autograd.grad((th.as_tensor(coef) * logp).sum(), [weight, bias], retain_graph=True)
        g = th.cat([x.reshape(-1) for x in g])
        mean, second = mean + p * g, second + p * g**2
    return mean.detach(), (second - mean**2).detach()

"""Local critics: every learner m's own value function V_m of its own discounted loss, used only as a baseline.

V_m is trained by learner m alone, on its own rollouts, with its own optimizer state (the M critics are one stacked
network, :class:`~sb3_lapg.common.stacked.StackedMLP`, whose members never interact, so fitting them together is
fitting each on its own data). A critic is never uploaded, never part of θ or of the aggregate and never counted in
the ledger: the paper's communication model is unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, get_obs_shape, preprocess_obs
from torch import nn

from sb3_lapg.common.estimators import episode_ids, loss_to_go, steps_in_episode
from sb3_lapg.common.layout import LearnerLayout
from sb3_lapg.common.stacked import StackedMLP
from sb3_lapg.limits import MAX_N_STEPS
from sb3_lapg.validation import check_int, check_real, short

CRITIC_DEFAULTS: dict[str, Any] = {"net_arch": [64, 64], "learning_rate": 1e-3, "n_epochs": 10, "time_feature": True,
                                   "time_left": True, "loss_feature": True, "leave_one_out": True}
#: weight of the newest batch in the running scale of the targets
SCALE_MOMENTUM = 0.1


def resolve_critic_kwargs(critic_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """``critic_kwargs`` completed with :data:`CRITIC_DEFAULTS` and checked (each error names the key)."""
    given = dict(critic_kwargs or {})
    allowed = {*CRITIC_DEFAULTS, "activation_fn", "horizon"}
    unknown = set(given) - allowed
    if unknown:
        raise ValueError(f"critic_kwargs has unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    resolved = {**CRITIC_DEFAULTS, "activation_fn": nn.Tanh, **given}
    arch = resolved["net_arch"]
    if not isinstance(arch, (list, tuple)) or len(arch) > 16:
        raise ValueError(f"critic_kwargs['net_arch']={short(arch)} is invalid: a list of at most 16 layer widths")
    resolved["net_arch"] = [check_int(f"critic_kwargs['net_arch'][{i}]", w, 1, 65_536) for i, w in enumerate(arch)]
    resolved["learning_rate"] = check_real("critic_kwargs['learning_rate']", resolved["learning_rate"], 0.0,
                                           low_open=True)
    resolved["n_epochs"] = check_int("critic_kwargs['n_epochs']", resolved["n_epochs"], 1, 10_000)
    if "horizon" in resolved:
        resolved["horizon"] = check_int("critic_kwargs['horizon']", resolved["horizon"], 1, MAX_N_STEPS)
    for key in ("time_feature", "time_left", "loss_feature", "leave_one_out"):
        if not isinstance(resolved[key], (bool, np.bool_)):
            raise ValueError(f"critic_kwargs['{key}']={short(resolved[key])} is invalid: True or False")
    return resolved


class LocalCritics(nn.Module):
    """V_m(s) for the M learners, ``(..., M, *obs_shape) -> (..., M)``: row m is learner m's state.

    :param n_learners: M.
    :param observation_space: the observation space of one learner (one agent, in the multi-agent setting).
    :param net_arch: hidden widths of every V_m.
    :param activation_fn: activation of the hidden layers.
    :param learning_rate: Adam's stepsize for the critics.
    :param n_epochs: full-batch Adam steps per iteration.
    :param time_feature: also feed the step's position τ in its episode, as τ / ``horizon``: with a finite horizon
        the loss-to-go depends on the time left, and a baseline b(s_τ, τ) keeps the estimator unbiased all the same.
    :param horizon: the scale of the time feature (the episode length cap, when known).
    :param time_left: V_m(s, τ) = H_γ(τ) f_m(s, τ), H_γ(τ) = Σ_{j < horizon − τ} γ^j the discounted number of steps
        left: the network learns the loss per step still to come, which under a finite horizon varies far less
        than the loss-to-go itself (a dense loss makes V roughly (time left) x (loss now), a product an MLP fits
        slowly). Any f_m keeps the baseline a function of (s_τ, τ), so the estimator stays unbiased.
    :param gamma: γ of H_γ.
    :param loss_feature: also feed the loss ℓ_{τ−1} that learner m received on the step into s_τ (in units of its
        target scale; 0 with a flag at an episode's first step). It is known before a_τ is drawn, so a baseline of it
        is still unbiased; where the loss is a function of the state (a dense loss such as a distance), it is the
        one feature V is nearly proportional to, which the network would otherwise have to learn from the raw
        state.
    :param leave_one_out: after subtracting γ^τ V_m(s_τ, τ), also subtract the leave-one-out mean of the residuals at
        each step (the other episodes' residuals only: still unbiased), which removes what V_m still misses on
        average, e.g. while it is young.

    Every V_m regresses its targets divided by a running root-mean-square of learner m's own targets (per step left,
    G_τ / H_γ(τ), with ``time_left``), so one stepsize fits learners of any reward scale; :meth:`values` multiplies
    the scale back.
    """

    def __init__(self, n_learners: int, observation_space: spaces.Space, net_arch: list[int],
                 activation_fn: type[nn.Module] = nn.Tanh, learning_rate: float = 1e-3, n_epochs: int = 10,
                 time_feature: bool = True, horizon: int = 1, leave_one_out: bool = True, time_left: bool = False,
                 gamma: float = 1.0, loss_feature: bool = False) -> None:
        super().__init__()
        self.loss_feature = bool(loss_feature)
        self.time_left = bool(time_left)
        self.gamma = float(gamma)
        self.n_learners = n_learners
        self.observation_space = observation_space
        self.n_epochs = n_epochs
        self.time_feature = bool(time_feature)
        self.leave_one_out = bool(leave_one_out)
        self.horizon = max(1, int(horizon))
        in_features = (sum(get_flattened_obs_dim(s) for s in observation_space.spaces.values())
                       if isinstance(observation_space, spaces.Dict) else get_flattened_obs_dim(observation_space))
        self.net = StackedMLP(n_learners, in_features + self.time_feature + 2 * self.loss_feature, [*net_arch, 1],
                              activation_fn)
        self.net.reset_parameters(hidden_gain=float(np.sqrt(2)), output_gain=1.0)  # SB3's critic initialisation
        # learner m's running RMS of its targets (0: not set yet, so the first baseline is 0)
        self.register_buffer("scale", th.zeros(n_learners))
        self.optimizer = th.optim.Adam(self.net.parameters(), lr=learning_rate)

    def features(self, obs: Any, steps: Any = None, last_loss: Any = None) -> th.Tensor:
        """Preprocessed, flattened observations ``(..., M, in)`` (one-hot, image scaling as SB3 does), the time
        feature from ``steps`` ``(..., M)``, each step's position in its episode, and the loss feature from
        ``last_loss`` ``(..., M)``, the loss received on the step into each state (ignored at τ = 0)."""
        def flat(x: th.Tensor, space: spaces.Space) -> th.Tensor:
            shape = get_obs_shape(space)  # as the rollout buffer stores it: (1,) for Discrete
            lead = x.shape[: x.dim() - len(shape)]
            out = preprocess_obs(x.reshape(-1, *shape), space, normalize_images=True).float()
            return out.reshape(*lead, -1)

        if isinstance(self.observation_space, spaces.Dict):
            out = th.cat([flat(obs[k], s) for k, s in self.observation_space.spaces.items()], dim=-1)
        else:
            out = flat(obs, self.observation_space)
        if self.time_feature:
            if steps is None:
                raise ValueError("these critics use the time feature: pass every step's position in its episode")
            time = th.as_tensor(steps, dtype=out.dtype, device=out.device) / self.horizon
            out = th.cat([out, time.reshape(*out.shape[:-1], 1)], dim=-1)
        if self.loss_feature:
            if steps is None or last_loss is None:
                raise ValueError("these critics use the loss feature: pass every step's position and the loss "
                                 "received on the step into it")
            later = (th.as_tensor(steps, device=out.device) > 0).reshape(*out.shape[:-1]).to(out.dtype)
            scale = th.where(self.scale > 0, self.scale, th.ones_like(self.scale)).to(out.dtype)
            loss = th.as_tensor(last_loss, dtype=out.dtype, device=out.device).reshape(*out.shape[:-1]) * later
            out = th.cat([out, (loss / scale)[..., None], later[..., None]], dim=-1)
        return out

    def steps_left(self, steps: Any, like: th.Tensor) -> th.Tensor:
        """H_γ(τ) = Σ_{j < horizon − τ} γ^j (at least 1), shaped like ``like``; all ones without ``time_left``."""
        if not self.time_left:
            return th.ones_like(like)
        if steps is None:
            raise ValueError("these critics scale by the time left: pass every step's position in its episode")
        left = (self.horizon - th.as_tensor(steps, device=like.device).to(th.float64)).clamp(min=1.0)
        h = left if self.gamma == 1.0 else (1.0 - self.gamma**left) / (1.0 - self.gamma)
        return h.reshape(like.shape).to(like.dtype)

    def forward(self, obs: Any, steps: Any = None, last_loss: Any = None) -> th.Tensor:
        """V_m in units of learner m's target scale."""
        out = self.net(self.features(obs, steps, last_loss)).squeeze(-1)
        return out * self.steps_left(steps, out)

    @th.no_grad()
    def values(self, obs: Any, steps: Any = None, last_loss: Any = None) -> np.ndarray:
        """V_m(s) as a float64 array, detached: the baseline of this iteration, taken BEFORE :meth:`fit`."""
        return (self(obs, steps, last_loss) * self.scale).double().cpu().numpy()

    def fit(self, obs: Any, targets: np.ndarray, mask: np.ndarray, steps: Any = None, last_loss: Any = None) -> float:
        """``n_epochs`` Adam steps on Σ_m mean_τ (V_m(s_τ) − G_τ)² / scale_m² over each learner's own kept steps.

        :param obs: ``(n, M, *obs_shape)``.
        :param targets: ``(n, M)`` loss-to-go G_τ.
        :param mask: ``(n, M)`` which steps count (kept episodes).
        :param steps: ``(n, M)`` each step's position in its episode (for the time feature).
        :param last_loss: ``(n, M)`` the loss received on the step into each state (for the loss feature).
        :return: the mean squared error (in the targets' units) before the first step.
        """
        device = next(self.parameters()).device
        target = th.as_tensor(targets, dtype=th.float32, device=device)
        weight = th.as_tensor(mask, dtype=th.float32, device=device)
        weight = weight / weight.sum(dim=0, keepdim=True).clamp(min=1.0)  # a mean per learner
        left = self.steps_left(steps, target)
        with th.no_grad():  # the scale of what the network outputs: the loss-to-go per step left
            rms = (weight * (target / left) ** 2).sum(dim=0).sqrt()
            if not bool(th.isfinite(rms).all()):  # losses of a huge scale (1e30): their squares overflow float32
                rms = (weight.double() * (target.double() / left) ** 2).sum(dim=0).sqrt().clamp(max=3e38).float()
            fresh = self.scale == 0
            self.scale.copy_(th.where(fresh, rms, (1 - SCALE_MOMENTUM) * self.scale + SCALE_MOMENTUM * rms))
            self.scale.clamp_(min=1e-8)
        scaled = target / self.scale
        features = self.features(obs, steps, last_loss).detach()
        first = float("nan")
        for epoch in range(self.n_epochs):
            error = self.net(features).squeeze(-1) * left - scaled
            loss = (weight * error**2).sum()  # Σ_m of learner m's own mean: members do not share gradients
            if epoch == 0:
                first = float((weight * (error.detach() * self.scale) ** 2).sum()) / self.n_learners
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
        return first

    # ------------------------------------------------------------------------------------------ state vectors
    # One learner's critic state as one flat float64 vector, so it can travel as plain numbers (never a pickle):
    # its parameters, Adam's first and second moments (each in ``net.parameters()`` order, member m's slice), then
    # Adam's step count per parameter tensor. float32 → float64 is exact, so a round trip is bit-identical.
    def _member_sizes(self) -> list[int]:
        return [p.numel() // self.n_learners for p in self.net.parameters()]

    @property
    def member_state_size(self) -> int:
        """S, the length of one learner's :meth:`state_vector`: 3 · (its parameters) + (parameter tensors) + 1."""
        sizes = self._member_sizes()
        return 3 * sum(sizes) + len(sizes) + 1

    def state_vector(self, member: int = 0) -> th.Tensor:
        """Learner ``member``'s V_m and its Adam state as a float64 ``(S,)`` CPU vector (a copy)."""
        values, exp_avgs, exp_avg_sqs, steps = [], [], [], []
        for p in self.net.parameters():
            state = self.optimizer.state.get(p) or {}  # empty before the first fit: Adam's zeros
            zeros = th.zeros_like(p[member])
            for out, value in ((values, p[member]), (exp_avgs, state["exp_avg"][member] if state else zeros),
                               (exp_avg_sqs, state["exp_avg_sq"][member] if state else zeros)):
                out.append(value.detach().reshape(-1).to("cpu", th.float64))
            steps.append(float(state["step"]) if state else 0.0)
        scale = self.scale[member].detach().reshape(1).to("cpu", th.float64)  # the target scale, last
        return th.cat([*values, *exp_avgs, *exp_avg_sqs, th.tensor(steps, dtype=th.float64), scale])

    def check_state_vector(self, vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless ``vector`` can be one learner's :meth:`state_vector`: float64 ``(S,)``, finite,
        second moments ≥ 0, step counts integers in [0, 2**53]."""
        size = self.member_state_size
        if not isinstance(vector, th.Tensor) or vector.dtype != th.float64 or tuple(vector.shape) != (size,):
            shape = tuple(vector.shape) if isinstance(vector, th.Tensor) else type(vector).__name__
            dtype = vector.dtype if isinstance(vector, th.Tensor) else None
            raise ValueError(f"a critic state must be a float64 vector of shape ({size},); got {shape} {dtype}")
        if not bool(th.isfinite(vector).all()):
            raise ValueError(f"the critic state has {int((~th.isfinite(vector)).sum())} non-finite value(s)")
        n = sum(self._member_sizes())
        if bool((vector[2 * n: 3 * n] < 0).any()):
            raise ValueError("the critic state has negative second moments (Adam's exp_avg_sq)")
        steps, scale = vector[3 * n: -1], vector[-1]
        if bool(scale < 0):
            raise ValueError(f"the critic state's target scale {float(scale)} is negative")
        if not bool(((steps == steps.round()) & (steps >= 0) & (steps <= 2.0**53)).all()):
            raise ValueError(f"the critic state's step counts {steps.tolist()} are not integers in [0, 2**53]")

    def load_state_vector(self, vector: th.Tensor, member: int = 0) -> None:
        """Set learner ``member``'s V_m and Adam state from a :meth:`state_vector` (checked first; nothing is changed
        when it fails). A step count of 0 with zero moments is Adam's fresh state, so loading it changes nothing."""
        self.check_state_vector(vector)
        sizes, params = self._member_sizes(), list(self.net.parameters())
        n = sum(sizes)
        chunks = [list(vector[i * n:(i + 1) * n].split(sizes)) for i in range(3)]
        with th.no_grad():
            for i, p in enumerate(params):
                value, exp_avg, exp_avg_sq = (c[i].reshape(p[member].shape).to(p.device, p.dtype) for c in chunks)
                p[member].copy_(value)
                state = self.optimizer.state[p]
                if not state:  # Adam's own initial state, for the whole stacked tensor
                    state["step"] = th.tensor(0.0, dtype=th.float32)
                    state["exp_avg"] = th.zeros_like(p, memory_format=th.preserve_format)
                    state["exp_avg_sq"] = th.zeros_like(p, memory_format=th.preserve_format)
                state["exp_avg"][member].copy_(exp_avg)
                state["exp_avg_sq"][member].copy_(exp_avg_sq)
                # one count per stacked tensor: with several members, every member shares it (they fit together)
                state["step"] = th.tensor(float(vector[3 * n + i]), dtype=state["step"].dtype)
            self.scale[member] = vector[-1].to(self.scale.device, self.scale.dtype)


# ------------------------------------------------------------------------------------ the critics on a rollout
def by_learner(array: Any, layout: LearnerLayout, device: th.device | str) -> Any:
    """``(n_steps, n_envs, ...)`` buffer arrays → ``(rows, M, ...)`` with learner m on axis 1 (multi-agent: every
    copy's agent m)."""

    def one(a: np.ndarray) -> th.Tensor:
        a = np.asarray(a)
        if layout.setting == "multi_agent":
            a = a.reshape(-1, layout.n_agents, *a.shape[2:])
        return th.as_tensor(a, device=device)

    return {k: one(v) for k, v in array.items()} if isinstance(array, dict) else one(array)


def critic_inputs(buffer: Any, layout: LearnerLayout, device: th.device | str) -> tuple[Any, th.Tensor, th.Tensor]:
    """The critics' inputs from a rollout buffer, by learner: observations, every step's position in its episode,
    and the loss received on the step into it (0 at an episode's start)."""
    starts = np.asarray(buffer.episode_starts, dtype=bool)
    last_loss = np.zeros_like(buffer.rewards)
    last_loss[1:] = np.where(starts[1:], 0.0, -buffer.rewards[:-1])
    return (by_learner(buffer.observations, layout, device),
            by_learner(steps_in_episode(buffer.episode_starts), layout, device), by_learner(last_loss, layout, device))


def fit_on_rollout(critics: LocalCritics, buffer: Any, last_dones: np.ndarray, gamma: float, layout: LearnerLayout,
                   device: th.device | str, inputs: tuple[Any, th.Tensor, th.Tensor]) -> float:
    """Each V_m regresses learner m's own discounted loss-to-go on its own kept steps; the mean squared error."""
    ids, _ = episode_ids(buffer.episode_starts, last_dones)
    targets = loss_to_go(-buffer.rewards, ids, gamma)
    obs, steps, last_loss = inputs
    return critics.fit(obs, by_learner(targets, layout, device).cpu().numpy(),
                       by_learner(ids >= 0, layout, device).cpu().numpy(), steps, last_loss)

"""The joint policy of the multi-agent setting: π(a|s; θ) = Π_j π_j(a_j|s_j; θ_j), one actor network per agent.

The N actors are one :class:`~sb3_lapg.common.stacked.StackedMLP`: every step, and every log-probability of the
gradient, is one batched call over all agents. There is no critic (the estimators are critic-free): θ is all of
``policy.parameters()``, in ``named_parameters()`` order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution, make_proba_distribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_lapg.common.plain_file import PlainPolicyFile
from sb3_lapg.common.policies import legacy_net_arch
from sb3_lapg.common.stacked import StackedMLP, member_indices, weighted_layer_gradients
from sb3_lapg.validation import check_bool, check_int, check_real, short

_ACTION_SPACES = (spaces.Discrete, spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)
_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)
_LEGACY_PREFIX = "agents."


class LegacyMultiAgentStateError(ValueError):
    """A MultiAgentPolicy state dict written by sb3-lapg before the stacked actor networks (keys ``agents.{j}.``)."""


class MultiAgentPolicy(PlainPolicyFile, BasePolicy):
    """Product of N local actors over an agent-grouped VecEnv: row i of a batch is agent ``i % N`` of copy ``i // N``.

    Agent j's actor is an MLP (``net_arch`` hidden layers, then the action-distribution head) with its own θ_j;
    the N actors are stacked and run in one batched call. ``share_parameters=True`` is one network for every agent
    (θ_j = θ). Action distributions are SB3's (:func:`~stable_baselines3.common.distributions.make_proba_distribution`)
    for Discrete, Box (diagonal Gaussian with a state-independent ``log_std`` per agent), MultiDiscrete and
    MultiBinary actions.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's action space.
    :param lr_schedule: learning-rate schedule (for the optimizer).
    :param n_agents: N, the number of agents per shared environment (filled in by the algorithm from the env).
    :param share_parameters: one network for all agents instead of one per agent.
    :param net_arch: hidden-layer widths of each actor (a list, or SB3's ``dict(pi=[...])``); default ``[64, 64]``.
    :param activation_fn: activation of the hidden layers.
    :param ortho_init: SB3's orthogonal initialisation (gain √2 on hidden layers, 0.01 on the head, zero biases).
    :param log_std_init: initial log standard deviation of Box actions.
    :param normalize_images: divide image observations by 255.
    :param optimizer_class: optimizer over all agents' parameters.
    :param optimizer_kwargs: its keyword arguments.
    :param use_sde: must be False (gSDE is not supported); accepted because SB3 passes it.
    """

    #: the actors are stacked MLPs only: the MLP-specific gradient paths apply (one backward pass in
    #: :meth:`score_gradients`, :mod:`~sb3_lapg.common.joint_gradients`); a subclass with other layers sets False
    fast_gradients: ClassVar[bool] = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        n_agents: int = 1,
        share_parameters: bool = False,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        log_std_init: float = 0.0,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        use_sde: bool = False,
    ) -> None:
        super().__init__(observation_space, action_space, normalize_images=normalize_images,
                         optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs)
        if not isinstance(observation_space, _OBSERVATION_SPACES):
            raise ValueError(f"MultiAgentPolicy: observation_space={short(observation_space)} is not supported; "
                             f"allowed: {[c.__name__ for c in _OBSERVATION_SPACES]}")
        if not isinstance(action_space, _ACTION_SPACES):
            raise ValueError(f"MultiAgentPolicy: action_space={short(action_space)} is not supported; "
                             f"allowed: {[c.__name__ for c in _ACTION_SPACES]}")
        if check_bool("use_sde", use_sde):
            raise ValueError("use_sde=True is invalid for MultiAgentPolicy: gSDE is not supported")
        self.n_agents = check_int("n_agents", n_agents, 1)
        self.share_parameters = check_bool("share_parameters", share_parameters)
        self.net_arch = _hidden_widths(net_arch)
        self.activation_fn = activation_fn
        self.ortho_init = check_bool("ortho_init", ortho_init)
        self.log_std_init = check_real("log_std_init", log_std_init)
        #: number of actor networks: 1 with shared parameters, else N
        self.n_networks = 1 if self.share_parameters else self.n_agents
        self.obs_dim = _flat_obs_dim(observation_space)
        self.actor = StackedMLP(self.n_networks, self.obs_dim, [*self.net_arch, _head_width(action_space)],
                                activation_fn)
        if self.ortho_init:
            self.actor.reset_parameters(hidden_gain=math.sqrt(2), output_gain=0.01)
        if isinstance(action_space, spaces.Box):
            n_dims = int(np.prod(action_space.shape))
            self.log_std = nn.Parameter(th.full((self.n_networks, n_dims), self.log_std_init))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(lr_schedule=self._dummy_schedule, n_agents=self.n_agents, share_parameters=self.share_parameters,
                    net_arch=self.net_arch, activation_fn=self.activation_fn, ortho_init=self.ortho_init,
                    log_std_init=self.log_std_init, optimizer_class=self.optimizer_class,
                    optimizer_kwargs=self.optimizer_kwargs)
        return data

    # ----------------------------------------------------------------------------------- distributions
    def _features(self, obs: th.Tensor, n_lead: int) -> th.Tensor:
        """Observations with ``n_lead`` batch axes → float features ``(*lead, obs_dim)`` (SB3's preprocessing)."""
        space = self.observation_space
        flat = obs.reshape(*obs.shape[:n_lead], -1)
        if isinstance(space, spaces.Discrete):
            return _one_hot(flat[..., 0] - int(space.start), int(space.n))
        if isinstance(space, spaces.MultiDiscrete):
            nvec = np.asarray(space.nvec).reshape(-1)
            return th.cat([_one_hot(flat[..., i], int(n)) for i, n in enumerate(nvec)], dim=-1)
        flat = flat.float()
        if self.normalize_images and is_image_space(space):
            flat = flat / 255.0
        return flat

    def _distribution(self, features: th.Tensor) -> Distribution:
        """One SB3 distribution over all rows of ``features (rows, N', obs_dim)``, row ``[r, k]`` by network k."""
        params = self.actor(features)  # (rows, N', head)
        dist = make_proba_distribution(self.action_space)
        flat = params.reshape(-1, params.shape[-1])
        if isinstance(dist, DiagGaussianDistribution):
            return dist.proba_distribution(flat, self.log_std.expand_as(params).reshape(flat.shape))
        return dist.proba_distribution(flat)

    def _grouped_features(self, obs: th.Tensor) -> th.Tensor:
        """Interleaved rows ``(copies × N, ...)`` → ``(copies, N', obs_dim)``, network k on column k."""
        if not isinstance(obs, th.Tensor):
            raise ValueError(f"MultiAgentPolicy takes tensor observations, got {type(obs).__name__}")
        if obs.shape[0] % self.n_networks:
            raise ValueError(f"a batch of {obs.shape[0]} rows is not a whole number of {self.n_agents}-agent copies "
                             "(row i is agent i % N of copy i // N)")
        return self._features(obs, 1).reshape(-1, self.n_networks, self.obs_dim)

    def _rows(self, obs: th.Tensor) -> th.Tensor:
        """The distribution parameters of every row of an interleaved batch, ``(rows, head)``."""
        params = self.actor(self._grouped_features(obs))
        return params.reshape(-1, params.shape[-1])

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        """The action distribution of every row of an interleaved batch ``(copies × N, ...)``."""
        return self._distribution(self._grouped_features(obs))

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Sample (or take the mode of) every row's action: ``(actions, log_prob)``, rows as in ``obs``."""
        if isinstance(self.action_space, spaces.Discrete):
            # SB3's Categorical, without torch.distributions' per-call set-up: the same multinomial draw on the
            # same probabilities (so the same samples for the same seed), and the log-probability by a gather.
            log_pi = th.log_softmax(self._rows(obs), dim=-1)
            if deterministic:
                actions = log_pi.argmax(dim=-1)
            else:
                actions = th.multinomial(log_pi.exp(), 1, True)[:, 0]
            return actions, log_pi.gather(-1, actions[:, None])[:, 0]
        dist = self.get_distribution(obs)
        actions = dist.get_actions(deterministic=deterministic)
        log_prob = dist.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), log_prob

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.get_distribution(observation).get_actions(deterministic=deterministic)

    def joint_log_prob(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """log π(a|s) = Σ_j log π_j(a_j|s_j; θ_j) for joint samples ``obs (L, N, ...)``, ``actions (L, N, ...)``.

        Actions as :func:`~sb3_lapg.common.batch.actions_for_log_prob` gives them. One batched call over all agents,
        free of in-place ops and data-dependent control flow: it runs under ``torch.func.vjp``/``vmap``.
        """
        n_samples = obs.shape[0]
        features = self._features(obs, 2)  # (L, N, obs_dim)
        if self.share_parameters:
            features = features.reshape(-1, 1, self.obs_dim)
        flat_actions = actions.reshape(n_samples * self.n_agents, *actions.shape[2:])
        if isinstance(self.action_space, spaces.Discrete):  # Categorical's log-probability, without its set-up
            logits = self.actor(features).reshape(n_samples * self.n_agents, -1)
            log_prob = th.log_softmax(logits, dim=-1).gather(-1, flat_actions.long().unsqueeze(-1))[:, 0]
        else:
            log_prob = self._distribution(features).log_prob(flat_actions)
        return log_prob.reshape(n_samples, self.n_agents).sum(dim=1)

    def agent_entropies(self, obs: th.Tensor) -> th.Tensor:
        """``(L, N)`` H(π_j(· | s_j; θ_j)) of every agent j of joint samples ``obs (L, N, ...)``; the joint policy's
        entropy is their sum (the agents' actions are independent given the observations). Safe under ``torch.func``."""
        n_samples = obs.shape[0]
        features = self._features(obs, 2)  # (L, N, obs_dim)
        if self.share_parameters:
            features = features.reshape(-1, 1, self.obs_dim)
        if isinstance(self.action_space, spaces.Discrete):  # Categorical's entropy, without its set-up
            log_pi = th.log_softmax(self.actor(features).reshape(n_samples * self.n_agents, -1), dim=-1)
            entropy = -(log_pi.exp() * log_pi.clamp(min=th.finfo(log_pi.dtype).min)).sum(-1)
        else:
            entropy = self._distribution(features).entropy()
        return entropy.reshape(n_samples, self.n_agents)

    def score_gradients(self, obs: th.Tensor, actions: th.Tensor, weights: th.Tensor) -> th.Tensor:
        """``G[g, m] = ∇_θ Σ_τ weights[g, m, τ] log π(actions[g, τ] | obs[g, τ]; θ)``, flattened in θ's order.

        The same numbers as :func:`~sb3_lapg.common.estimators.batched_gradients` with :meth:`joint_log_prob`, from
        one forward and one backward pass however many weightings there are: every row's backpropagated signal is
        computed once (:meth:`~sb3_lapg.common.stacked.StackedMLP.backprop_rows`) and each weighting is a
        contraction of it (:func:`~sb3_lapg.common.stacked.weighted_layer_gradients`), instead of one backward
        pass per weighting.

        :param obs: ``(G, L, N, ...)`` joint samples of G groups.
        :param actions: ``(G, L, N, ...)``, as :func:`~sb3_lapg.common.batch.actions_for_log_prob` gives them.
        :param weights: ``(G, W, L)``.
        :return: ``(G, W, P)``.
        """
        n_groups, length = obs.shape[:2]
        n_w = weights.shape[1]
        k = self.n_networks
        features = self._features(obs, 3)  # (G, L, N, obs_dim)
        flat_actions = actions.reshape(n_groups, length, self.n_agents, *actions.shape[3:])
        row_w = weights.transpose(1, 2).unsqueeze(2).expand(n_groups, length, self.n_agents, n_w)
        if self.share_parameters:  # one member; its rows are every agent's: (1, G, L × N, ...)
            length = length * self.n_agents
            features = features.reshape(1, n_groups, length, self.obs_dim)
            flat_actions = flat_actions.reshape(1, n_groups, length, *actions.shape[3:])
            row_w = row_w.reshape(1, n_groups, length, n_w)
        else:  # member k = agent k: (N, G, L, ...)
            features = features.permute(2, 0, 1, 3)
            flat_actions = flat_actions.movedim(2, 0)
            row_w = row_w.permute(2, 0, 1, 3)
        acts = flat_actions.reshape(k, n_groups * length, *actions.shape[3:])
        log_std_grad: list[th.Tensor] = []

        def output_grad(out: th.Tensor) -> th.Tensor:  # ∂ log π(a_r) / ∂(distribution parameters of row r)
            if isinstance(self.action_space, spaces.Discrete):
                return _one_hot(acts, out.shape[-1]) - th.softmax(out, dim=-1)
            if isinstance(self.action_space, spaces.MultiDiscrete):
                nvec = [int(n) for n in np.asarray(self.action_space.nvec).reshape(-1)]
                parts = th.split(out, nvec, dim=-1)
                return th.cat([_one_hot(acts[..., i], n) - th.softmax(part, dim=-1)
                               for i, (part, n) in enumerate(zip(parts, nvec, strict=True))], dim=-1)
            if isinstance(self.action_space, spaces.MultiBinary):
                return acts.float() - th.sigmoid(out)
            inv_var = th.exp(-2.0 * self.log_std.detach()).unsqueeze(1)  # (K, 1, A)
            diff = acts.reshape(out.shape) - out
            log_std_grad.append(diff**2 * inv_var - 1.0)
            return diff * inv_var

        _, inputs, deltas = self.actor.backprop_rows(features.reshape(k, n_groups * length, self.obs_dim),
                                                     output_grad)
        grads = {}
        for i, (x, d) in enumerate(zip(inputs, deltas, strict=True)):
            grads[f"actor.layers.{i}.weight"], grads[f"actor.layers.{i}.bias"] = weighted_layer_gradients(
                x.reshape(k, n_groups, length, -1), d.reshape(k, n_groups, length, -1), row_w)
        if log_std_grad:
            grads["log_std"] = th.einsum("kglw,kgla->gwka", row_w, log_std_grad[0].reshape(k, n_groups, length, -1))
        return th.cat([grads[name].reshape(n_groups, n_w, -1) for name, _ in self.named_parameters()], dim=-1)

    # ----------------------------------------------------------------------------------------- layout of θ
    def agent_parameter_indices(self, agent: int) -> th.Tensor:
        """Positions of θ_j (agent j's own parameters) in the flat θ of ``named_parameters()`` order.

        With ``share_parameters=True`` every agent's θ_j is all of θ.
        """
        agent = check_int("agent", agent, 0, self.n_agents - 1)
        if self.share_parameters:
            return th.arange(sum(p.numel() for p in self.parameters()))
        return member_indices(self.parameters(), agent, self.n_agents)

    # ------------------------------------------------------------------------------------------ state dicts
    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        if any(key.startswith(_LEGACY_PREFIX) for key in state_dict):
            raise LegacyMultiAgentStateError(
                "this MultiAgentPolicy state was saved by an older sb3-lapg (one ActorCriticPolicy per agent, keys "
                "'agents.{j}.…'); this version stacks the agents' actors and has no critics. Convert the weights with "
                "sb3_lapg.common.multi_agent_policy.convert_legacy_state_dict(state_dict) and load them into a new "
                "model's policy (the optimizer state cannot be carried over)"
            )
        return super().load_state_dict(state_dict, strict=strict, assign=assign)


def convert_legacy_state_dict(state_dict: Mapping[str, th.Tensor]) -> dict[str, th.Tensor]:
    """A state dict of the pre-stacking MultiAgentPolicy (``agents.{j}.`` ActorCriticPolicy keys) in today's layout.

    The critics (``value_net``, ``mlp_extractor.value_net``) are dropped; each actor's ``mlp_extractor.policy_net``
    layers and ``action_net`` become the stacked ``actor.layers.{l}`` (weights transposed to ``(in, out)``) and
    ``log_std`` is stacked. Load the result with ``model.policy.load_state_dict(...)`` into a policy built with the
    same ``n_agents``, ``share_parameters`` and ``net_arch``.

    :param state_dict: the old policy's state dict (``params["policy"]`` of
        :func:`stable_baselines3.common.save_util.load_from_zip_file`).
    """
    per_agent: dict[int, dict[str, th.Tensor]] = {}
    for key, value in state_dict.items():
        if not key.startswith(_LEGACY_PREFIX):
            raise ValueError(f"key {short(key)} is not a legacy MultiAgentPolicy key ('agents.{{j}}.…')")
        agent, _, rest = key[len(_LEGACY_PREFIX):].partition(".")
        per_agent.setdefault(int(agent), {})[rest] = value
    if sorted(per_agent) != list(range(len(per_agent))):
        raise ValueError(f"legacy agents {sorted(per_agent)} are not numbered 0..{len(per_agent) - 1}")
    layers: list[list[tuple[th.Tensor, th.Tensor]]] = []
    log_stds = []
    for j in range(len(per_agent)):
        keys = per_agent[j]
        actor = {k: v for k, v in keys.items() if not (k.startswith("value_net.") or ".value_net." in f".{k}")}
        hidden = sorted({int(k.split(".")[2]) for k in actor if k.startswith("mlp_extractor.policy_net.")})
        pairs = [(actor.pop(f"mlp_extractor.policy_net.{i}.weight"), actor.pop(f"mlp_extractor.policy_net.{i}.bias"))
                 for i in hidden]
        pairs.append((actor.pop("action_net.weight"), actor.pop("action_net.bias")))
        if "log_std" in actor:
            log_stds.append(actor.pop("log_std"))
        if actor:
            raise ValueError(f"legacy agent {j} has parameters this layout cannot hold: {short(sorted(actor))}")
        layers.append(pairs)
    out = {}
    for i in range(len(layers[0])):
        out[f"actor.layers.{i}.weight"] = th.stack([pairs[i][0].T for pairs in layers])
        out[f"actor.layers.{i}.bias"] = th.stack([pairs[i][1] for pairs in layers])
    if log_stds:
        out["log_std"] = th.stack(log_stds)
    return out


def _hidden_widths(net_arch: list[int] | dict[str, list[int]] | None) -> list[int]:
    net_arch = legacy_net_arch(net_arch)
    if net_arch is None:
        return [64, 64]
    if isinstance(net_arch, dict):
        if set(net_arch) - {"pi", "vf"}:
            raise ValueError(f"net_arch={short(net_arch)} is invalid: give a list of widths or dict(pi=[...])")
        net_arch = net_arch.get("pi", [])  # actor-only: "vf" (a critic's widths) has nothing to size; no "pi": none
    if not isinstance(net_arch, (list, tuple)):
        raise ValueError(f"net_arch={short(net_arch)} is invalid: it must be a list of layer widths")
    return [check_int(f"net_arch[{i}]", w, 1) for i, w in enumerate(net_arch)]


def _flat_obs_dim(space: spaces.Space) -> int:
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.asarray(space.nvec).sum())
    return int(np.prod(space.shape))


def _head_width(space: spaces.Space) -> int:
    """Width of the layer that parameterises SB3's distribution for ``space``."""
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.asarray(space.nvec).sum())
    if isinstance(space, spaces.MultiBinary):
        if not isinstance(space.n, (int, np.integer)):
            raise ValueError(f"action_space={short(space)}: only a flat MultiBinary(n) is supported")
        return int(space.n)
    return int(np.prod(space.shape))


def _one_hot(index: th.Tensor, n: int) -> th.Tensor:
    """One-hot by comparison (``F.one_hot`` checks its input's range, which ``vmap`` cannot do)."""
    return (index.long().unsqueeze(-1) == th.arange(n, device=index.device)).float()

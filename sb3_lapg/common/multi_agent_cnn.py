"""Image observations per agent for the joint policy: :class:`MultiAgentCnnPolicy`, a small CNN per agent stacked
over the agents (grouped convolutions, ``groups=N``), followed by :class:`~sb3_lapg.common.multi_agent_policy.
MultiAgentPolicy`'s stacked MLP heads.

The MLP policy's fast gradient paths (``score_gradients`` by one backward pass of the stacked MLP, the same-sample
path of :mod:`~sb3_lapg.common.joint_gradients`) know only MLP layers; this policy takes the generic
``torch.func`` path of :mod:`~sb3_lapg.common.gradients` instead (``fast_gradients = False``): the gradients of
eq. (3)'s joint score are those of plain autograd (``tests/test_multi_agent_cnn.py``), at a lower speed.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from torch import nn
from torch.func import functional_call
from torch.nn import functional as F

from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy, _head_width
from sb3_lapg.common.stacked import StackedMLP
from sb3_lapg.validation import check_int, short

#: default convolutions ``[out_channels, kernel, stride]``: small, for small images (8x8 to 32x32)
DEFAULT_CNN_LAYERS = ((16, 3, 1), (32, 3, 2))


class StackedCNN(nn.Module):
    """K convolutional feature extractors (ReLU after each layer, then flattened), one per member, run as one
    grouped convolution per layer. Every parameter is stacked over the members on its first axis (``(K, out, in,
    k, k)`` weights, ``(K, out)`` biases), the layout :func:`~sb3_lapg.common.stacked.member_indices` reads.

    :param n_members: K.
    :param shape: one member's input ``(C, H, W)``.
    :param layers: ``[(out_channels, kernel, stride), ...]``.
    """

    def __init__(self, n_members: int, shape: tuple[int, int, int], layers: Any = DEFAULT_CNN_LAYERS) -> None:
        super().__init__()
        self.n_members = n_members
        self.layers = _check_layers(layers)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        channels = shape[0]
        for out, kernel, _ in self.layers:
            convs = [nn.Conv2d(channels, out, kernel) for _ in range(n_members)]  # torch's own initialisation
            self.weights.append(nn.Parameter(th.stack([c.weight.detach() for c in convs])))
            self.biases.append(nn.Parameter(th.stack([c.bias.detach() for c in convs])))
            channels = out
        with th.no_grad():
            probe = self(th.zeros(1, n_members, *shape))
        #: flattened features of one member
        self.out_dim = int(probe.shape[-1])

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(B, K, C, H, W)`` → ``(B, K, features)``; member k sees only ``x[:, k]``."""
        batch, k = x.shape[:2]
        h = x.reshape(batch, k * x.shape[2], *x.shape[3:])
        for (_, _, stride), w, b in zip(self.layers, self.weights, self.biases, strict=True):
            h = F.relu(F.conv2d(h, w.reshape(-1, *w.shape[2:]), b.reshape(-1), stride=stride, groups=k))
        return h.reshape(batch, k, -1)


class _JointLogProb(nn.Module):
    """``forward(obs, actions) = policy.joint_log_prob(obs, actions)``, for ``functional_call``."""

    def __init__(self, policy: MultiAgentPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.policy.joint_log_prob(obs, actions)


class MultiAgentCnnPolicy(MultiAgentPolicy):
    """:class:`~sb3_lapg.common.multi_agent_policy.MultiAgentPolicy` for image observations: agent j's actor is a
    CNN (:class:`StackedCNN`, its own θ_j unless ``share_parameters``) and then the MLP head (``net_arch``).

    :param observation_space: one agent's observation space: a ``Box`` of shape ``(C, H, W)``, channel-first (SB3's
        ``VecTransposeImage`` makes channel-last images so); uint8 images are divided by 255 (``normalize_images``).
    :param cnn_layers: the convolutions ``[[out_channels, kernel, stride], ...]`` (default ``[[16, 3, 1],
        [32, 3, 2]]``).
    :param kwargs: :class:`~sb3_lapg.common.multi_agent_policy.MultiAgentPolicy`'s other arguments.
    """

    fast_gradients: ClassVar[bool] = False

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Any,
                 cnn_layers: Any = DEFAULT_CNN_LAYERS, **kwargs: Any) -> None:
        _check_image_space(observation_space)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
        self.cnn_layers = [list(layer) for layer in _check_layers(cnn_layers)]
        self.cnn = StackedCNN(self.n_networks, tuple(observation_space.shape), self.cnn_layers)
        self.obs_dim = self.cnn.out_dim
        # the heads read the CNN's features, not the pixels (the same registration slot: θ's order stays actor first)
        self.actor = StackedMLP(self.n_networks, self.obs_dim, [*self.net_arch, _head_width(action_space)],
                                self.activation_fn)
        if self.ortho_init:
            self.actor.reset_parameters(hidden_gain=math.sqrt(2), output_gain=0.01)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(cnn_layers=self.cnn_layers)
        return data

    def _features(self, obs: th.Tensor, n_lead: int) -> th.Tensor:
        """Images with ``n_lead`` batch axes, the agent fastest (rows ``copy × N + agent``, or ``(..., N)``) →
        CNN features ``(*lead, features)``, each agent's by its own CNN."""
        lead = obs.shape[:n_lead]
        x = obs.reshape(-1, self.n_networks, *self.observation_space.shape).float()
        if self.normalize_images and is_image_space(self.observation_space, check_channels=False):
            x = x / 255.0
        return self.cnn(x).reshape(*lead, self.obs_dim)

    def score_gradients(self, obs: th.Tensor, actions: th.Tensor, weights: th.Tensor) -> th.Tensor:
        """``G[g, m] = ∇_θ Σ_τ weights[g, m, τ] log π(actions[g, τ] | obs[g, τ]; θ)`` by ``torch.func`` (one vjp per
        group, vmapped over the weightings), flattened in θ's order."""
        from sb3_lapg.common.estimators import batched_gradients

        module = _JointLogProb(self)
        params = {name: p.detach() for name, p in self.named_parameters()}

        def log_prob(theta: dict[str, th.Tensor], o: th.Tensor, a: th.Tensor) -> th.Tensor:
            return functional_call(module, {f"policy.{n}": p for n, p in theta.items()}, (o, a))

        return batched_gradients(log_prob, params, obs, actions, weights)


def _check_layers(layers: Any) -> tuple[tuple[int, int, int], ...]:
    if not isinstance(layers, (list, tuple)) or not layers:
        raise ValueError(f"cnn_layers={short(layers)} is invalid: a non-empty list of [out_channels, kernel, stride]")
    out = []
    for i, layer in enumerate(layers):
        if not isinstance(layer, (list, tuple)) or len(layer) != 3:
            raise ValueError(f"cnn_layers[{i}]={short(layer)} is invalid: it must be [out_channels, kernel, stride]")
        out.append(tuple(check_int(f"cnn_layers[{i}][{j}]", v, 1, 4096) for j, v in enumerate(layer)))
    return tuple(out)


def _check_image_space(space: spaces.Space) -> None:
    if not (isinstance(space, spaces.Box) and len(space.shape) == 3):
        raise ValueError(f"MultiAgentCnnPolicy needs image observations per agent, a Box of shape (C, H, W); got "
                         f"observation_space={short(space)} (use MultiAgentPolicy for flat observations)")
    if is_image_space(space, check_channels=False) and int(np.argmin(space.shape)) != 0:
        raise ValueError(f"MultiAgentCnnPolicy needs channel-first images (C, H, W); got shape {space.shape}: wrap "
                         "the env in stable_baselines3.common.vec_env.VecTransposeImage")


__all__ = ["DEFAULT_CNN_LAYERS", "MultiAgentCnnPolicy", "StackedCNN"]

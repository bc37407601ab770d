"""Actor-only policies: the critic-free estimators of the paper need π(a|s; θ) and nothing else.

:class:`ActorPolicy` is SB3's ``ActorCriticPolicy`` without its value network: a features extractor, an MLP and
the action distribution head (``make_proba_distribution``), with SB3's orthogonal initialisation. θ is all of its
parameters. ``MlpPolicy``, ``CnnPolicy`` and ``MultiInputPolicy`` differ only in the features extractor, as in SB3.
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import Distribution, make_proba_distribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_lapg.common.plain_file import PlainPolicyFile
from sb3_lapg.validation import short

#: the largest hidden layer accepted (a mistyped width should not exhaust memory)
MAX_LAYER_WIDTH = 65_536
MAX_LAYERS = 64


def legacy_net_arch(net_arch: Any) -> Any:
    """SB3's pre-1.8 ``[dict(pi=..., vf=...)]`` as ``dict(pi=..., vf=...)``, with the deprecation warning SB3's
    ``ActorCriticPolicy`` gives for it (the same words, so that filters written for SB3 apply); else unchanged."""
    if isinstance(net_arch, list) and len(net_arch) > 0 and isinstance(net_arch[0], dict):
        warnings.warn(
            "As shared layers in the mlp_extractor are removed since SB3 v1.8.0, "
            "you should now pass directly a dictionary and not a list "
            "(net_arch=dict(pi=..., vf=...) instead of net_arch=[dict(pi=..., vf=...)])",
            stacklevel=3,
        )
        if len(net_arch) > 1:  # SB3 drops the rest silently; here it would be a misread architecture
            raise ValueError(f"net_arch={short(net_arch)} is invalid: the legacy form is a list of one dict, "
                             "[dict(pi=[...], vf=[...])]")
        return net_arch[0]
    return net_arch


def actor_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> list[int]:
    """The actor's hidden layers from SB3-style ``net_arch`` (a list, or a dict with ``pi``; there is no critic)."""
    net_arch = legacy_net_arch(net_arch)
    if net_arch is None:
        return [64, 64]
    if isinstance(net_arch, dict):
        if set(net_arch) - {"pi", "vf"}:
            raise ValueError(f"net_arch={short(net_arch)} is invalid: give a list of layer widths or dict(pi=[...])")
        net_arch = net_arch.get("pi", [])  # as SB3's MlpExtractor: no "pi", no hidden layer
    if not isinstance(net_arch, (list, tuple)) or len(net_arch) > MAX_LAYERS or not all(
        isinstance(w, (int, np.integer)) and not isinstance(w, bool) and 1 <= w <= MAX_LAYER_WIDTH for w in net_arch
    ):
        raise ValueError(f"net_arch={short(net_arch)} is invalid: it must be a list of at most {MAX_LAYERS} layer "
                         f"widths, each an integer in [1, {MAX_LAYER_WIDTH}]")
    return [int(w) for w in net_arch]


class ActorPolicy(PlainPolicyFile, BasePolicy):
    """π(a|s; θ) with SB3's building blocks and no critic.

    ``forward`` returns ``(actions, log_prob)``; :meth:`distribution_from_preprocessed` is what the estimators
    differentiate with ``torch.func`` (observations are preprocessed once, outside the vectorised gradient, so
    Discrete and MultiDiscrete observations work there too).

    :param observation_space: observation space.
    :param action_space: action space.
    :param lr_schedule: learning-rate schedule (for the optimizer).
    :param net_arch: hidden layers of the actor, a list such as ``[64, 64]`` (``dict(pi=[...])`` is accepted; a
        ``vf`` entry is ignored, since there is no critic; without ``pi`` there is no hidden layer, as in SB3; SB3's
        legacy ``[dict(...)]`` is accepted with SB3's deprecation warning).
    :param activation_fn: activation function.
    :param ortho_init: SB3's orthogonal initialisation (gain √2 for the hidden layers, 0.01 for the action head).
    :param use_sde: must be False (gSDE is not supported by the estimators).
    :param log_std_init: initial log standard deviation of Gaussian actions.
    :param squash_output: not supported (must be False).
    :param features_extractor_class: features extractor class.
    :param features_extractor_kwargs: its keyword arguments.
    :param share_features_extractor: accepted for compatibility with SB3 configs (there is one extractor).
    :param normalize_images: divide image observations by 255.
    :param optimizer_class: the optimizer class.
    :param optimizer_kwargs: its keyword arguments.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        squash_output: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if use_sde:
            raise ValueError("use_sde=True is not supported: the estimators need a state-independent distribution")
        if squash_output:
            raise ValueError("squash_output=True is not supported by the actor-only policies")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=False,
        )
        self.net_arch = actor_net_arch(net_arch)
        self.activation_fn = activation_fn
        self.ortho_init = ortho_init
        self.log_std_init = log_std_init
        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self.policy_net = nn.Sequential(*create_mlp(self.features_dim, -1, self.net_arch, activation_fn))
        latent_dim = self.net_arch[-1] if self.net_arch else self.features_dim
        self.action_dist = make_proba_distribution(action_space)
        if isinstance(action_space, spaces.Box):
            self.action_net, self.log_std = self.action_dist.proba_distribution_net(latent_dim, log_std_init)
        else:
            self.action_net = self.action_dist.proba_distribution_net(latent_dim)
        if ortho_init:
            gains = {self.features_extractor: np.sqrt(2), self.policy_net: np.sqrt(2), self.action_net: 0.01}
            for module, gain in gains.items():
                module.apply(partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        # lr_schedule and the optimizer: what BasePolicy.load needs to call the constructor again (as SB3's
        # ActorCriticPolicy gives them; the schedule is a placeholder, the loaded optimizer is not stepped)
        data.update(
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            ortho_init=self.ortho_init,
            log_std_init=self.log_std_init,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data

    def preprocess(self, obs: PyTorchObs) -> PyTorchObs:
        """SB3's observation preprocessing (one-hot, image scaling, float cast): not differentiable, done once."""
        return preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)

    def distribution_from_preprocessed(self, obs: PyTorchObs) -> Distribution:
        """π(· | s; θ) for preprocessed observations (a pure function of θ, safe under ``torch.func``)."""
        latent = self.policy_net(self.features_extractor(obs))
        mean_actions = self.action_net(latent)
        if isinstance(self.action_space, spaces.Box):
            return self.action_dist.proba_distribution(mean_actions, self.log_std)
        return self.action_dist.proba_distribution(action_logits=mean_actions)

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        """π(· | s; θ) for raw observations."""
        return self.distribution_from_preprocessed(self.preprocess(obs))

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Sample (or take the mode of) an action for each row: ``(actions, log_prob)``."""
        if isinstance(self.action_space, spaces.Discrete):
            # SB3's Categorical without torch.distributions' per-call set-up (a third of a rollout step): the same
            # multinomial draw on the same probabilities, so the same samples for the same seed
            logits = self.action_net(self.policy_net(self.features_extractor(self.preprocess(obs))))
            log_pi = th.log_softmax(logits, dim=-1)
            actions = log_pi.argmax(dim=-1) if deterministic else th.multinomial(log_pi.exp(), 1, True)[:, 0]
            return actions, log_pi.gather(-1, actions[:, None])[:, 0]
        distribution = self.get_distribution(obs)
        actions = distribution.get_actions(deterministic=deterministic)
        return actions.reshape((-1, *self.action_space.shape)), distribution.log_prob(actions)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.get_distribution(observation).get_actions(deterministic=deterministic)

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """``(log_prob, entropy)`` of given actions (entropy ``None`` where the distribution has no closed form)."""
        distribution = self.get_distribution(obs)
        return distribution.log_prob(actions), distribution.entropy()


class ActorCnnPolicy(ActorPolicy):
    """:class:`ActorPolicy` with SB3's NatureCNN features extractor (image observations)."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
                 **kwargs: Any) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputActorPolicy(ActorPolicy):
    """:class:`ActorPolicy` with SB3's CombinedExtractor (Dict observations)."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
                 **kwargs: Any) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)

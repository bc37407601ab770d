"""Training-mode layers (batch normalisation, dropout) in the per-learner gradients.

In training mode a batch-norm layer normalises by the statistics of the batch it is given and updates its running
statistics in place, and a dropout layer draws a random mask. Under ``torch.func`` neither works as it stands: the
in-place update would mutate a tensor captured from outside the transform, and ``vmap`` refuses random draws. The
in-place update would also be wrong, since the vectorised gradient runs one forward pass per learner.

What the gradients use instead (``tests/test_sb3_compatibility.py`` checks it against a plain per-learner loop):

- batch norm: learner m's gradient in training mode normalises by the statistics of **learner m's own rollout** and
  is differentiated through them, as A2C's loss is through its batch's; in evaluation mode the running statistics
  are constants, as in SB3. The running statistics are updated once per iteration, by one training-mode forward pass
  over the whole rollout (:func:`update_running_statistics`): what A2C's one gradient step per rollout does to them.
- dropout is off in the gradients: ∇̂_m is the score of the policy that sampled the actions (the rollout runs in
  evaluation mode, without dropout), a deterministic function of the batch, so a learner's gradient, its innovation
  and its importance weights (ratio exactly 1 at θ̂_m = θ^k) are well defined. A warning says so at construction.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch as th
from torch import nn

_BUFFERS = ("running_mean", "running_var", "num_batches_tracked")
_BatchNorm = nn.modules.batchnorm._BatchNorm
_Dropout = nn.modules.dropout._DropoutNd


def training_batch_norms(module: nn.Module) -> list[nn.Module]:
    """The batch-norm layers of ``module`` that are in training mode and track running statistics."""
    return [m for m in module.modules() if isinstance(m, _BatchNorm) and m.training and m.track_running_stats]


@contextmanager
def gradient_mode(module: nn.Module) -> Iterator[None]:
    """Within the block, ``module``'s training-mode batch-norm layers normalise by their batch's statistics and leave
    their running statistics alone, and its dropout layers are off (safe under ``vmap``/``vjp``); outside it every
    layer is as it was.

    ``torch.func.replace_all_batch_norm_modules_`` does the batch-norm part for good; this is its temporary form, so
    that evaluation mode (predict, the rollout) keeps using the running statistics. Without running statistics a
    layer uses its batch's in either mode (``F.batch_norm``'s rule): that is why only training-mode layers change.
    """
    layers = training_batch_norms(module)
    dropouts = [m for m in module.modules() if isinstance(m, _Dropout) and m.training]
    saved = [{name: getattr(layer, name) for name in _BUFFERS} for layer in layers]
    try:
        for layer in layers:
            for name in _BUFFERS:
                setattr(layer, name, None)
            layer.track_running_stats = False
        for dropout in dropouts:
            dropout.training = False  # not .eval(): only this layer, not its children (it has none)
        yield
    finally:
        for layer, buffers in zip(layers, saved, strict=True):
            layer.track_running_stats = True
            for name, value in buffers.items():
                setattr(layer, name, value)
        for dropout in dropouts:
            dropout.training = True


def update_running_statistics(policy: Any, observations: Any) -> None:
    """Update the running statistics of ``policy``'s training-mode batch-norm layers by one no-grad forward pass over
    ``observations`` (``(G, L, ...)`` groups, or a dict of them, as in a :class:`~sb3_lapg.common.batch.LearnerBatch`),
    all groups as one batch; dropout stays off. Nothing happens without such layers."""
    if not training_batch_norms(policy):
        return

    def rows(obs: th.Tensor) -> th.Tensor:
        return obs.reshape(-1, *obs.shape[2:])

    flat = {k: rows(v) for k, v in observations.items()} if isinstance(observations, dict) else rows(observations)
    dropouts = [m for m in policy.modules() if isinstance(m, _Dropout) and m.training]
    try:
        for dropout in dropouts:
            dropout.training = False
        with th.no_grad():
            policy.get_distribution(flat)
    finally:
        for dropout in dropouts:
            dropout.training = True


def check_per_episode_gradients(policy: nn.Module, per_episode_gradients: bool) -> None:
    """Refuse per-episode gradients (``sigma2="batch"``) with batch-norm layers (see :func:`check_train_mode_layers`);
    also called when the rule's hyper-parameter is set on a built model."""
    if per_episode_gradients and any(isinstance(m, _BatchNorm) for m in policy.modules()):
        raise ValueError("sigma2='batch' is not supported with batch-norm layers in the policy: its per-episode "
                         "gradients would normalise each episode by its own statistics; use a number for sigma2 "
                         "(docs: troubleshooting, Batch normalisation and dropout)")


def check_train_mode_layers(policy: nn.Module, per_episode_gradients: bool) -> None:
    """Refuse batch-norm layers where the per-learner gradient is not the one above, and say that dropout is off.

    The variance estimate (LAPG's ``sigma2="batch"``) takes one gradient per episode, each from a forward pass over
    one padded episode, whose statistics would be the episode's (and its padding's), not the learner's rollout's.
    """
    check_per_episode_gradients(policy, per_episode_gradients)
    if any(isinstance(m, _Dropout) and m.p > 0 for m in policy.modules()):
        warnings.warn("the policy's dropout layers are off in the per-learner gradients (each gradient is the score "
                      "of the policy that sampled the actions, which has no dropout); docs: troubleshooting, Batch "
                      "normalisation and dropout", stacklevel=3)

"""What one iteration exchanges (the learners' step, the uploads the controller receives, what it did) and what it
logs: the same dataclasses and the same log lines in ``train()`` and in every :mod:`sb3_lapg.torchrun` runner."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import obs_as_tensor

from sb3_lapg.common.batch import LearnerBatch
from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.ledger import CommunicationLedger
from sb3_lapg.common.train_mode import gradient_mode
from sb3_lapg.common.user_warnings import find_user_stacklevel
from sb3_lapg.limits import MAX_GRADIENT_NORM

#: iterations with no upload at all after which a warning says the rule's threshold is too high
SILENT_ITERATIONS_WARNING = 20


@dataclass
class LearnerStepResult:
    """The learners' side of one iteration.

    :param batch: the rollout, arranged for the estimators.
    :param fresh: ``(M, P)`` ∇̂_m = ∇̂_{N,T} L_m(θ^k), every learner's mini-batch gradient (eq. (9)).
    :param sigma2: ``(M,)`` σ²_m as the rule uses it.
    :param reference: ``(M, P)`` ∇̂_m^IS(θ̂_m), the importance-weighted gradient of the same batch at each learner's
        last upload point (the same-sample innovation's comparison point); ``None`` unless it was asked for.
    """

    batch: LearnerBatch
    fresh: th.Tensor
    sigma2: np.ndarray
    reference: th.Tensor | None = None


@dataclass
class Uploads:
    """What the controller receives at iteration k, the input of :meth:`AggregatedPolicyGradient.apply_uploads`.

    :param uploaded: ``(M,)`` bool, the set M^k of learners whose innovation is applied.
    :param innovations: ``(M, P)`` δ∇_m^k = ∇̂_m(θ^k) − ∇̂_m(θ̂_m^{k−1}); rows of learners not in M^k are ignored.
    :param innovation_sq: ``(M,)`` ‖δ∇_m^k‖² as the learners computed it (NaN: the learner did not report).
    :param threshold: ``(M,)`` the rule's right-hand side per learner (NaN: the learner did not report).
    :param mean_return: mean over the reporting learners of their rollouts' mean return.
    :param sigma2: ``(M,)`` σ²_m (NaN where unknown), for the logs.
    :param forced: ``(M,)`` uploads forced by the rule's staleness bound, for the logs.
    """

    uploaded: np.ndarray
    innovations: th.Tensor
    innovation_sq: np.ndarray
    threshold: np.ndarray
    mean_return: float
    sigma2: np.ndarray | None = None
    forced: np.ndarray | None = None


@dataclass
class AppliedUploads:
    """What :meth:`AggregatedPolicyGradient.apply_uploads` did.

    :param iteration: k.
    :param uploaded: ``(M,)`` the learners whose innovation was applied.
    :param step_sq_norm: ‖θ^{k+1} − θ^k‖².
    :param grad_norm: ‖∇̂^k‖ of the lagged aggregate.
    """

    iteration: int
    uploaded: np.ndarray
    step_sq_norm: float
    grad_norm: float


def log_round(logger: Logger, ledger: CommunicationLedger, uploads: Uploads, learning_rate: float, grad_norm: float,
              n_updates: int, per_episode_gradients: bool) -> None:
    """Record iteration k's ``train/*`` and ``comm/*`` values (the same in every runner), and warn once a rule has
    kept every learner silent for :data:`SILENT_ITERATIONS_WARNING` iterations."""
    silent = ledger.iterations_since_any_upload()
    reported = ~np.isnan(uploads.innovation_sq)
    innovation_sq = uploads.innovation_sq[reported]
    threshold = uploads.threshold[reported]
    finite_threshold = threshold[np.isfinite(threshold)]
    if silent == SILENT_ITERATIONS_WARNING and len(innovation_sq):
        advice = ("lower sigma2_coef or use a number for sigma2" if per_episode_gradients
                  else "lower xi or D")
        warnings.warn(
            f"No learner has uploaded for {silent} iterations: θ moves along a stale aggregate. The rule's "
            f"threshold (mean {np.mean(finite_threshold) if len(finite_threshold) else np.inf:.3g}) exceeds "
            f"every innovation (max {innovation_sq.max():.3g}); {advice}.",
            stacklevel=find_user_stacklevel(),
        )
    record = logger.record
    record("train/n_updates", n_updates, exclude="tensorboard")
    record("train/learning_rate", learning_rate)
    record("train/grad_norm", grad_norm)
    record("train/innovation_sq_mean", float(innovation_sq.mean()) if len(innovation_sq) else float("nan"))
    record("train/trigger_rhs", float(finite_threshold.mean()) if len(finite_threshold) else 0.0)
    if uploads.sigma2 is not None:
        record("train/sigma2_mean", float(np.nanmean(uploads.sigma2)) if reported.any() else float("nan"))
    record("train/learner_return_mean", uploads.mean_return)
    record("comm/uploads", int(np.sum(uploads.uploaded)))
    record("comm/total_uploads", ledger.total_uploads)
    record("comm/upload_fraction", ledger.upload_fraction)
    record("comm/bytes_uploaded", ledger.bytes_uploaded)
    record("comm/silent_iterations", silent)
    staleness = ledger.staleness
    for m, count in enumerate(ledger.uploads_per_learner):
        record(f"comm/learner_{m}/uploads", int(count))
        if uploads.forced is not None:
            record(f"comm/learner_{m}/forced", int(uploads.forced[m]))
        record(f"comm/learner_{m}/staleness", int(staleness[m]))
        if not np.isnan(uploads.innovation_sq[m]):
            record(f"train/learner_{m}/innovation_sq", float(uploads.innovation_sq[m]))
            if np.isfinite(uploads.threshold[m]):
                record(f"train/learner_{m}/threshold", float(uploads.threshold[m]))


def log_entropy(logger: Logger, policy: BasePolicy, buffer: RolloutBuffer, learner_of: np.ndarray, n_learners: int,
                device: th.device, ent_coef: float = 0.0) -> None:
    """``train/learner_<m>/entropy``: the mean entropy of learner m's action distribution over its rollout (the
    collapse that a stale aggregate can cause shows here first); with ``ent_coef`` ≠ 0 also SB3's
    ``train/entropy_loss``, minus the mean entropy over the rollout's steps (what c multiplies, per step)."""

    def rows(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, *a.shape[2:])

    obs = {k: rows(v) for k, v in buffer.observations.items()} if isinstance(buffer.observations, dict) \
        else rows(buffer.observations)
    with th.no_grad(), gradient_mode(policy):  # a log must not move batch-norm statistics
        entropy = policy.get_distribution(obs_as_tensor(obs, device)).entropy()
    if entropy is None:  # no closed form (e.g. a squashed Gaussian)
        return
    entropy = entropy.reshape(buffer.rewards.shape).cpu().numpy()
    if ent_coef:
        logger.record("train/entropy_loss", -float(entropy.mean()))
    for m in range(n_learners):
        logger.record(f"train/learner_{m}/entropy", float(entropy[:, learner_of == m].mean()))


def clip_direction(direction: th.Tensor, max_norm: float) -> th.Tensor:
    """``direction`` rescaled to norm ``max_norm`` when it is longer (SB3's ``clip_grad_norm_`` on the aggregate
    step direction); the same tensor, untouched, when ``max_norm`` is infinite or it is short enough."""
    if not np.isfinite(max_norm):
        return direction
    norm = float(direction.norm())
    return direction * (max_norm / norm) if norm > max_norm else direction


def bounded_direction(direction: th.Tensor, iteration: int) -> tuple[th.Tensor, float]:
    """``direction`` scaled down to norm :data:`~sb3_lapg.limits.MAX_GRADIENT_NORM` when it is longer, so that the
    optimizer's moments (Adam squares each entry) stay finite under any finite reward or upload; the factor is
    returned (1.0: unchanged, the case of every ordinary run) and a longer one is warned about, never silent."""
    norm = float(direction.double().norm())
    if norm <= MAX_GRADIENT_NORM:
        return direction, 1.0
    factor = MAX_GRADIENT_NORM / norm
    warnings.warn(f"iteration {iteration}: the aggregated gradient has norm {norm:.3g}, above "
                  f"sb3_lapg.limits.MAX_GRADIENT_NORM = {MAX_GRADIENT_NORM:.0e} (rewards of a huge scale?): the step "
                  f"takes it scaled by {factor:.3g}, so that θ and the optimizer's state stay finite",
                  stacklevel=find_user_stacklevel())
    return (direction.double() * factor).to(direction.dtype), factor


def optimizer_step(policy: BasePolicy, direction: th.Tensor, iteration: int) -> float:
    """One optimizer step along ``direction`` (a loss gradient, :func:`bounded_direction` first); ‖θ^{k+1} − θ^k‖².
    A step that is not finite, or that leaves the optimizer's state non-finite (Adam's second moment overflowing),
    is undone (θ and the optimizer's state restored) and raised."""
    params = list(policy.parameters())
    before = th.nn.utils.parameters_to_vector(params).detach().clone()
    saved_state = {id(p): {key: (value.clone() if th.is_tensor(value) else value)
                           for key, value in policy.optimizer.state[p].items()} for p in params}
    policy.optimizer.zero_grad(set_to_none=True)
    direction, _ = bounded_direction(direction, iteration)
    offset = 0
    for p in params:
        p.grad = direction[offset : offset + p.numel()].reshape(p.shape).to(p.dtype).clone()
        offset += p.numel()
    try:
        policy.optimizer.step()
        overflow = False
    except (RuntimeError, OverflowError) as error:
        if "overflow" not in str(error):  # only an overflow is a non-finite step; anything else is a real error
            raise
        overflow = True  # e.g. Adam: "value cannot be converted to type float without overflow"
    policy.optimizer.zero_grad(set_to_none=True)
    after = th.nn.utils.parameters_to_vector(params).detach()
    step_sq_norm = float("inf") if overflow else float(((after - before) ** 2).sum())
    state_finite = all(bool(th.isfinite(value).all()) for p in params for value in policy.optimizer.state[p].values()
                       if th.is_tensor(value) and value.is_floating_point())
    if not np.isfinite(step_sq_norm) or not state_finite:
        with th.no_grad():
            th.nn.utils.vector_to_parameters(before, params)
        for p in params:
            policy.optimizer.state[p] = saved_state[id(p)]
        raise NonFiniteError("step", iteration, detail="θ^{k+1} would not be finite (stepsize too large?)"
                             if not np.isfinite(step_sq_norm) else "the optimizer's state would overflow")
    return step_sq_norm

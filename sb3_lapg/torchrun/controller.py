"""The controller of Algorithms 1 and 2 as a transport-free object around the SB3 algorithm it updates."""

from __future__ import annotations

import ast
import os
import sys
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_lapg.common.base_class import AggregatedPolicyGradient, Uploads
from sb3_lapg.common.ledger import CommunicationLedger
from sb3_lapg.fileio import atomic_save
from sb3_lapg.limits import MAX_UPLOAD_NORM_RATIO
from sb3_lapg.torchrun.config import ConfigError, RunConfig
from sb3_lapg.torchrun.factory import SpacesVecEnv, build_model, probe_spaces
from sb3_lapg.torchrun.protocol import FLAG_CHECKPOINT, FLAG_FORCE_UPLOAD, FLAG_STOP, Header, MessageError, Report

CHECKPOINT = "checkpoint.zip"


@dataclass
class IterationResult:
    """What iteration k did at the controller.

    :param iteration: k.
    :param uploaded: ``(M,)`` learners whose δ∇_m^k was applied (the set M^k).
    :param missed: ``(M,)`` learners that did not answer in time (their lagged gradient was used).
    :param mean_return: mean over the learners that answered of their rollouts' mean return.
    :param step_sq_norm: ‖θ^{k+1} − θ^k‖².
    :param refused: ``(M,)`` learners whose upload was refused as an outlier (:meth:`Controller.refuse_outliers`);
        ``None``: none. They must resync: their own copy of ∇̂_m(θ̂_m) took the refused upload.
    """

    iteration: int
    uploaded: np.ndarray
    missed: np.ndarray
    mean_return: float
    step_sq_norm: float
    refused: np.ndarray | None = None


class Controller:
    """Rank 0: holds θ, the optimizer, the lagged gradients ∇̂_m(θ̂_m), the rule's history and the ledger, all
    inside an ordinary :class:`~sb3_lapg.LAPG` / :class:`~sb3_lapg.DistPG` object, so a checkpoint is an SB3
    ``.zip`` that ``LAPG.load`` opens.

    :meth:`update` is the controller's public round step of the algorithm,
    :meth:`~sb3_lapg.common.base_class.AggregatedPolicyGradient.apply_uploads`, the same call ``train()`` makes:
    it refreshes the lagged gradients of the learners that uploaded, steps θ^{k+1} = θ^k − α Σ_m ∇̂_m(θ̂_m^k),
    feeds the rule, records the ledger and logs.

    :param config: the run configuration.
    :param checkpoint: a checkpoint to resume from (``None``: a fresh θ^1 from ``config.seed``).
    """

    def __init__(self, config: RunConfig, checkpoint: str | None = None) -> None:
        self.config = config
        env = SpacesVecEnv(config.n_learners, *probe_spaces(config))
        if checkpoint is None:
            self.model: AggregatedPolicyGradient = build_model(config, env)
            self.model.run_fingerprint = config.fingerprint()
        else:
            self.model = config.algo_class.load(checkpoint, env=env, device=config.device, trusted=config.trust_file)
            _check_same_run(self.model.run_fingerprint, config.fingerprint(), checkpoint)
        self.n_params = self.model.n_params
        self.theta_dtype = next(self.model.policy.parameters()).dtype
        #: S, one learner's local state (0: the learners keep none); the controller's own model only sizes and
        #: checks it
        self.local_state_size = self.model.local_state_size
        if self.local_state_size and tuple(self.model.learner_local_states.shape) != (config.n_learners,
                                                                                      self.local_state_size):
            # NaN: "not collected yet" (a fresh run, or a checkpoint written before the learners' first LOCAL_STATE)
            self.model.learner_local_states = th.full((config.n_learners, self.local_state_size), float("nan"),
                                                      dtype=th.float64)

    @property
    def ledger(self) -> CommunicationLedger:
        return self.model.communication

    @property
    def iterations_done(self) -> int:
        return self.ledger.n_iterations

    @property
    def done(self) -> bool:
        return self.iterations_done >= self.config.n_iterations

    @property
    def rule_size(self) -> int:
        return self.model.rule.state_size

    def checkpoint_due(self, iteration: int) -> bool:
        """Whether the controller writes a checkpoint after iteration k: every ``checkpoint_every`` and at the end."""
        return iteration >= self.config.n_iterations or iteration % self.config.checkpoint_every == 0

    def header(self, checkpoint: bool = False) -> Header:
        """θ^k and the trigger's controller-side inputs for the next iteration k (α as ``learn()`` would set it).

        :param checkpoint: iteration k will be checkpointed: the learners are asked for their local states.
        """
        model = self.model
        # learn() sets the progress after the iteration's rollout: count the M·N·T samples it will bring
        expected = model.num_timesteps + self.config.n_learners * self.config.n_steps
        alpha = model.set_round_learning_rate(1.0 - expected / self.config.n_timesteps)
        flags = FLAG_FORCE_UPLOAD if self.iterations_done == 0 else 0
        if checkpoint and self.local_state_size:
            flags |= FLAG_CHECKPOINT
        return Header(self.iterations_done + 1, flags, alpha, model.rule.state_vector(),
                      model.parameter_vector().cpu())

    def stop_header(self) -> Header:
        """The HEADER that ends the run (``FLAG_STOP``): no iteration follows, so no learning rate is computed (a
        schedule asked past the end of training could give a negative value)."""
        return Header(self.iterations_done + 1, FLAG_STOP, 0.0, self.model.rule.state_vector(),
                      self.model.parameter_vector().cpu())

    def lagged(self, learner: int) -> th.Tensor:
        """The controller's ∇̂_m(θ̂_m) of learner m (sent on a resync)."""
        return self.model.lagged_gradient(learner)

    def check_local_state(self, state: th.Tensor) -> None:
        """Raise :class:`MessageError` unless ``state`` is a valid local state of one learner of this run."""
        try:
            self.model.check_local_state(state)
        except ValueError as error:
            raise MessageError(f"invalid local state: {error}") from None

    def store_local_state(self, learner: int, state: th.Tensor) -> None:
        """Keep learner m's local state (from its LOCAL_STATE) for the next checkpoint and a resume."""
        self.check_local_state(state)
        self.model.learner_local_states[learner] = state

    def local_state(self, learner: int) -> th.Tensor | None:
        """Learner m's local state of the last checkpoint it answered (sent on resume); ``None``: none collected."""
        if not self.local_state_size:
            return None
        state = self.model.learner_local_states[learner]
        return state.clone() if bool(th.isfinite(state).all()) else None

    @property
    def same_sample(self) -> bool:
        """Whether the rule uses the same-sample innovation: a resync then also sends θ̂_m (an ANCHOR message)."""
        return self.model.rule.uses_anchor

    def anchor(self, learner: int) -> th.Tensor:
        """θ̂_m of learner m, the θ^k of its last applied upload (sent on a resync with the same-sample innovation)."""
        return self.model.anchor_parameter(learner)

    def update(self, header: Header, reports: dict[int, Report], innovations: dict[int, th.Tensor]) -> IterationResult:
        """Iteration k at the controller, given the learners that answered and the innovations of those in M^k."""
        model, n = self.model, self.config.n_learners
        uploaded = np.zeros(n, dtype=bool)
        stacked = th.zeros(n, self.n_params, dtype=self.theta_dtype)
        for learner, innovation in innovations.items():
            stacked[learner] = innovation
            uploaded[learner] = True
        refused = self.refuse_outliers(header.iteration, uploaded, stacked)
        innovation_sq, threshold = np.full(n, np.nan), np.full(n, np.nan)
        for learner, report in reports.items():
            innovation_sq[learner], threshold[learner] = report.innovation_sq, report.threshold
        # in learner order, not arrival order: the same float sum whatever order the answers came in
        mean_return = float(np.mean([reports[m].mean_return for m in sorted(reports)])) if reports else float("nan")
        model.num_timesteps += sum(report.timesteps for report in reports.values())
        # uploads the rule's staleness bound forced (the learners decided with the same broadcast rule state)
        forced = model.rule.forced(np.arange(n)) & uploaded & ~(innovation_sq >= threshold)
        if header.iteration == 1:
            forced[:] = False
        done = model.apply_uploads(Uploads(uploaded, stacked, innovation_sq, threshold, mean_return, forced=forced),
                                   header.learning_rate)
        missed = np.ones(n, dtype=bool)
        missed[list(reports)] = False
        return IterationResult(header.iteration, uploaded, missed, mean_return, done.step_sq_norm, refused)

    def refuse_outliers(self, iteration: int, uploaded: np.ndarray, stacked: th.Tensor) -> np.ndarray:
        """Refuse (in place: not uploaded, innovation zeroed) every upload whose new gradient ∇̂_m(θ^k) would be
        longer than :data:`~sb3_lapg.limits.MAX_UPLOAD_NORM_RATIO` times the median norm of the other learners'
        gradients (those uploaded now, and the lagged ones of the rest): a learner that holds the secret but is
        faulty cannot dominate the aggregate while fewer than half the learners are. Each refusal is named on
        stderr and in the ledger (``refused_uploads``). Returns the mask of refused learners."""
        n = self.config.n_learners
        refused = np.zeros(n, dtype=bool)
        if n < 2 or not uploaded.any():
            return refused
        lagged = self.model.lagged_gradients.to(stacked.dtype)
        candidate = lagged.clone()
        candidate[th.as_tensor(uploaded)] += stacked[th.as_tensor(uploaded)]
        norms = candidate.double().norm(dim=1).cpu().numpy()
        for m in np.flatnonzero(uploaded):
            others = np.delete(norms, m)
            median = float(np.median(others))
            if median > 0 and not norms[m] <= MAX_UPLOAD_NORM_RATIO * median:
                refused[m] = True
        for m in np.flatnonzero(refused):
            uploaded[m] = False
            stacked[m] = 0.0
            median = float(np.median(np.delete(norms, m)))
            self.model.communication.refuse(iteration, int(m), float(norms[m]), median)
            _say(f"learner {m} (rank {m + 1}) uploaded at iteration {iteration} a gradient of norm {norms[m]:.3g}, "
                 f"more than {MAX_UPLOAD_NORM_RATIO:g} x the median {median:.3g} of the others: refused (its last "
                 "accepted gradient stays in the aggregate; it resyncs)")
        if refused.any():
            self.model.logger.record("comm/refused_uploads", int(refused.sum()))
        return refused

    def save(self, logdir: str) -> str:
        """Write ``logdir/checkpoint.zip`` atomically (a crash mid-write leaves the previous one)."""
        return atomic_save(self.model, os.path.join(logdir, CHECKPOINT))


def _say(message: str) -> None:
    print(f"sb3_lapg.torchrun: {message}", file=sys.stderr, flush=True)


def _same_value(saved: str | None, current: str) -> bool:
    """Two fingerprint fields (reprs) agree: equal text, or equal values once read back (``-params`` given in
    another order make dicts of another order, the same hyper-parameters)."""
    if saved == current:
        return True
    if not isinstance(saved, str):
        return False
    try:
        return bool(ast.literal_eval(saved) == ast.literal_eval(current))
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):  # e.g. a class's repr
        return False


def _check_same_run(saved: dict[str, str] | None, current: dict[str, str], path: str) -> None:
    if saved is None:
        raise ConfigError(f"--resume: {path!r} was not written by sb3_lapg.torchrun (no run fingerprint)")
    saved = _with_sampling(saved)
    for key, value in current.items():
        if not _same_value(saved.get(key), value):
            raise ConfigError(f"--resume: {key}={value} differs from the checkpoint's {key}={saved.get(key)}; "
                              "a resumed run needs the same algorithm, env, learners, seed and hyper-parameters")


def _with_sampling(saved: dict[str, str]) -> dict[str, str]:
    """A fingerprint of a release before the whole-episode default, in today's form: its ``n_episodes`` (None, a
    fixed n_steps, unless its hyper-parameters named one) apart from the other hyper-parameters."""
    if "n_episodes" in saved:
        return saved
    upgraded = dict(saved)
    try:  # the repr of a dict of plain values (what the config parser makes); literal_eval never runs code
        hyperparams = ast.literal_eval(saved.get("hyperparams", "{}"))
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return {**upgraded, "n_episodes": repr(None)}
    if isinstance(hyperparams, dict):
        upgraded["n_episodes"] = repr(hyperparams.pop("n_episodes", None))
        upgraded["hyperparams"] = repr(hyperparams)
    return upgraded

"""Learner m of Algorithms 1 and 2 as a transport-free object: the same code runs in its own process (over
torch.distributed) and in the single-process simulation."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.torchrun.config import RunConfig
from sb3_lapg.torchrun.factory import build_model, make_learner_env
from sb3_lapg.torchrun.protocol import FLAG_FORCE_UPLOAD, Header, Report


@dataclass
class Rollout:
    """One iteration's samples of one learner, as SB3's rollout buffer holds them (``(n_steps, 1, ...)``)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    last_dones: np.ndarray


def iteration_seeds(seed: int, learner: int, iteration: int) -> tuple[int, int]:
    """(env seed, torch seed) of learner m at iteration k: independent streams, a pure function of (seed, m, k),
    so a rollout does not depend on which process runs it, or on a restart in between."""
    env_seed, torch_seed = np.random.SeedSequence([seed, learner, iteration]).generate_state(2)
    return int(env_seed), int(torch_seed)


@contextmanager
def _torch_rng(seed: int) -> Iterator[None]:
    """Sample actions from a generator of our own without disturbing the caller's global torch RNG."""
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        yield


class Learner:
    """Learner m: its own environment and policy copy, ∇̂_m(θ̂_m), the last gradient it uploaded, θ̂_m, the
    parameters it uploaded at (used by the same-sample innovation), and its local state: with ``baseline="critic"``
    its own critic V_m (fitted here, after the gradient), with ``upload="window_mean"`` its window of gradients since
    its last upload (both leave only for a checkpoint).

    :meth:`step` is one iteration of Algorithm 2 at the learner: sample N·T steps under θ^k, compute
    ∇̂_m = ∇̂_{N,T} L_m(θ^k) (eq. (9)) with the algorithm's own estimator, evaluate the LAPG condition (eq. (15))
    locally with the broadcast α and ‖θ^{k+1−d} − θ^{k−d}‖², and return δ∇_m^k = ∇̂_m − ∇̂_m(θ̂_m) when it holds.
    With ``innovation="same_sample"`` the test compares ∇̂_m with ∇̂_m^IS(θ̂_m) of the same rollout instead.

    :param config: the run configuration.
    :param learner: m, 0-based (process rank m + 1).
    :param record: keep every iteration's :class:`Rollout` in ``rollouts`` (for tests that replay them).
    """

    def __init__(self, config: RunConfig, learner: int, record: bool = False) -> None:
        self.config = config
        self.learner = learner
        self.env = make_learner_env(config, learner)
        self.model = build_model(config, self.env)  # one learner: its own env
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        # eq. (15)'s right-hand side depends on the run's M, not on this model's one learner; the rule holds this
        # learner's own local state (one row), which the model's local-state vector reads
        self.model.rule = self.model.make_rule(config.n_learners, rows=1)
        self.rule = self.model.rule
        self.n_params = self.model.n_params
        self.lagged = th.zeros(self.n_params, device=self.model.device)
        self.anchor = th.zeros(self.n_params, device=self.model.device)
        self.record = record
        self.rollouts: list[Rollout] = []
        #: the encoded bytes of the last upload (``None``: float32, the innovation's own bytes)
        self.payload: th.Tensor | None = None

    @property
    def rule_size(self) -> int:
        """Size of the rule state in a HEADER."""
        return self.rule.state_size

    @property
    def local_state_size(self) -> int:
        """S, the size of this learner's local state (0: it keeps none)."""
        return self.model.local_state_size

    def local_state(self) -> th.Tensor:
        """What this learner keeps that the controller does not know, as a float64 vector (sent to the controller
        for a checkpoint): its critic V_m with its Adam state, and with ``upload="window_mean"`` its window."""
        if not self.local_state_size:
            raise RuntimeError(f"learner {self.learner} keeps no local state (baseline is not 'critic' and upload is "
                               "not 'window_mean')")
        return self.model.local_state_vector()

    def restore_local_state(self, state: th.Tensor) -> None:
        """Replace this learner's local state by the checkpoint's (on a resume); ``ValueError`` if it is not a valid
        local state of this learner (nothing is changed then)."""
        if not self.local_state_size:
            raise ValueError(f"learner {self.learner} keeps no local state (baseline is not 'critic' and upload is "
                             "not 'window_mean')")
        self.model.load_local_state(state)

    @property
    def same_sample(self) -> bool:
        """Whether the rule uses the same-sample innovation (then a resync also carries θ̂_m)."""
        return self.model.rule.uses_anchor

    def resync(self, lagged: th.Tensor, anchor: th.Tensor | None = None) -> None:
        """Replace ∇̂_m(θ̂_m) (and, for the same-sample innovation, θ̂_m) by the controller's copies (after a restart
        or a missed iteration). Raises ``ValueError`` on a vector of the wrong shape or with non-finite values."""
        received = {"lagged gradient": lagged} if anchor is None else {"lagged gradient": lagged, "θ̂_m": anchor}
        if self.same_sample and anchor is None:
            raise ValueError(f"learner {self.learner}: a resync with innovation='same_sample' needs θ̂_m")
        for what, vector in received.items():
            if tuple(vector.shape) != (self.n_params,) or not bool(th.isfinite(vector).all()):
                raise ValueError(f"learner {self.learner}: the resync's {what} must be a finite vector of shape "
                                 f"({self.n_params},); got shape {tuple(vector.shape)}")
        self.lagged = lagged.to(self.model.device).clone()
        if anchor is not None:
            self.anchor = anchor.to(self.model.device, self.anchor.dtype).clone()

    def step(self, header: Header) -> tuple[Report, th.Tensor | None]:
        """One iteration k: the report, and δ∇_m^k when learner m uploads (else ``None``)."""
        model = self.model
        model.set_parameter_vector(header.theta)
        self.rule.load_state_vector(header.rule_state)
        env_seed, torch_seed = iteration_seeds(self.config.seed, self.learner, header.iteration)
        with _torch_rng(torch_seed):
            self.env.seed(env_seed)
            model.collect_round()  # every rollout starts from a reset, as in learn()
        buffer = model.rollout_buffer
        if self.record:
            self.rollouts.append(Rollout(buffer.observations.copy(), buffer.actions.copy(), buffer.rewards.copy(),
                                         buffer.episode_starts.copy(), model.rollout_last_dones))
        first = bool(header.flags & FLAG_FORCE_UPLOAD)
        try:
            # this learner's ∇̂_m (1, P), and ∇̂_m^IS(θ̂_m) where the rule asks for it: the same code as train()
            anchors = self.anchor[None] if self.rule.needs_anchor_gradient(first) else None
            own = model.learner_step(anchors=anchors)
        except NonFiniteError as error:
            raise NonFiniteError(error.what, header.iteration, self.learner) from None
        # the upload decision and δ∇_m^k: the same code as train()
        decision, innovations = model.decide_uploads(own, self.lagged[None], header.learning_rate, first,
                                                     learners=[self.learner])
        uploaded = bool(decision.uploaded[0])
        innovation = None
        self.payload = None
        if uploaded:
            innovation = innovations[0]
            # with an upload_codec the PAYLOAD carries these bytes, which decode to exactly ``innovation``
            self.payload = None if decision.payload is None else decision.payload[0]
            # the controller adds δ∇_m to its copy; doing the same here keeps both copies bit-identical
            self.lagged = self.lagged + innovation
            self.anchor = model.parameter_vector().to(self.anchor.dtype)  # θ̂_m = θ^k, as the controller records
        report = Report(header.iteration, uploaded, int(model.n_steps), float(own.batch.mean_return),
                        float(decision.innovation_sq[0]), float(decision.threshold[0]))
        return report, innovation

    def close(self) -> None:
        self.env.close()

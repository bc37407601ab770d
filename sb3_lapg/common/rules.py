"""Communication rules: which learners upload their gradient innovation at an iteration, and what they upload.

A rule is the whole of a communication scheme, so that no other code asks which scheme runs:

- its hyper-parameters (:attr:`CommunicationRule.HYPERPARAMETERS`), which the algorithm exposes as attributes
  (``model.xi`` reads and writes ``model.rule.xi``), validated in one place (:meth:`CommunicationRule.configure`);
- what the learners must compute for it: σ²_m (:attr:`~CommunicationRule.per_episode_gradients`,
  :meth:`~CommunicationRule.variance`) and the importance-weighted gradient at θ̂_m
  (:meth:`~CommunicationRule.needs_anchor_gradient`, :attr:`~CommunicationRule.is_clip`);
- the learners' side of an iteration (:meth:`~CommunicationRule.learner_decision`): the candidate upload u_m (the
  fresh gradient, or the mean of a learner's window, :class:`UploadWindow`), the test, and δ∇_m = u_m − ∇̂_m(θ̂_m);
- the controller's memory (:meth:`~CommunicationRule.observe_round`: the movement term, the staleness clocks),
  broadcast with θ^k as plain numbers (:meth:`~CommunicationRule.state_vector`), and the learners' own local state
  (:meth:`~CommunicationRule.local_state`), which never leaves a learner but for a checkpoint.

A rule sees only what a learner knows locally (its gradients, its last upload, σ²_m) and what the controller
broadcasts with θ^k (α and the rule's state). So the same object runs for all M learners at once in ``train()`` and
for one learner's row in its own process (:mod:`sb3_lapg.torchrun`). A new rule is a subclass (docs/api.md).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th

from sb3_lapg.common.codecs import CodecState, UploadCodec, check_codec_options
from sb3_lapg.limits import MAX_HISTORY
from sb3_lapg.validation import check_choice, check_int, check_real, short

#: the movement term of eq. (15): the optimizer's θ differences, or the plain gradient steps α∇̂
MOVEMENTS = ("step", "gradient")
#: the point ∇̂_m(θ^k) is compared with: the stale upload ∇̂_m(θ̂_m) (eq. (15)), or the importance-weighted gradient
#: of the same batch at θ̂_m (LASG's same-sample rule)
INNOVATIONS = ("stale", "same_sample")
#: what a learner uploads relative to: its fresh gradient ∇̂_m(θ^k) (the paper's), or the mean of its fresh gradients
#: over the iterations since its last upload (every sample it drew then counts, not only the last batch's)
UPLOADS = ("fresh", "window_mean")
#: the largest window count a learner's local state may hold (a float64 counts integers exactly up to 2**53)
MAX_WINDOW_COUNT = 2.0**53
#: the hyper-parameters of an encoded upload (:mod:`sb3_lapg.common.codecs`), shared by every rule that lists them
CODEC_HYPERPARAMETERS = ("upload_codec", "codec_rounding", "error_feedback")


@dataclass
class Decision:
    """One iteration's upload decision for some learners (all M, or one learner's row).

    :param uploaded: ``(K,)`` bool, whether each learner uploads δ∇_m^k (the set M^k).
    :param innovation_sq: ``(K,)`` ‖δ∇_m^k‖² = ‖∇̂_m(θ^k) − ∇̂_m(θ̂_m^{k−1})‖².
    :param threshold: ``(K,)`` the right-hand side of the rule's test (``-inf``: always uploads).
    :param forced: ``(K,)`` bool, uploads forced by the rule's bound on staleness although the test failed.
    :param payload: ``(K, nbytes)`` uint8, each row's encoded upload (``None``: float32, the innovation's own bytes).
    """

    uploaded: np.ndarray
    innovation_sq: np.ndarray
    threshold: np.ndarray
    forced: np.ndarray | None = None
    payload: th.Tensor | None = None


def innovation_sq(tested: th.Tensor, compared: th.Tensor) -> np.ndarray:
    """``(K,)`` ‖tested_m − compared_m‖² in float64, the left-hand side of every rule's test."""
    return ((tested - compared) ** 2).sum(dim=1).double().cpu().numpy()


class UploadWindow:
    """Each learner's gradients since its last upload: the running sum Σ_j ∇̂_m(θ^j) (float64) and the count s.

    Learner-local state (``upload="window_mean"``): ``train()`` holds all M rows, a torchrun learner its own row.

    :param rows: the learners whose windows this holds.
    :param n_params: P.
    :param fill: the initial value; NaN marks "not restored yet" when a trained model's file is read.
    """

    def __init__(self, rows: int, n_params: int, device: th.device | str = "cpu", fill: float = 0.0) -> None:
        self.sum = th.full((rows, n_params), fill, dtype=th.float64, device=device)
        self.count = th.full((rows,), fill, dtype=th.float64, device=device)

    def add(self, fresh: th.Tensor) -> th.Tensor:
        """Add this iteration's ``(rows, P)`` gradients; the window means u_m, in ``fresh``'s dtype."""
        self.sum += fresh.to(self.sum.dtype)
        self.count += 1.0
        return (self.sum / self.count[:, None]).to(fresh.dtype)

    def clear(self, uploaded: np.ndarray) -> None:
        """Empty the windows of the learners that uploaded."""
        mask = th.as_tensor(np.asarray(uploaded, dtype=bool), device=self.sum.device)
        self.sum[mask] = 0.0
        self.count[mask] = 0.0

    def snapshot(self) -> tuple[th.Tensor, th.Tensor]:
        return self.sum.clone(), self.count.clone()

    def restore(self, snapshot: tuple[th.Tensor, th.Tensor]) -> None:
        self.sum, self.count = snapshot

    def vector(self, row: int) -> th.Tensor:
        """Row ``row`` as float64 ``(P + 1,)``: the sum, then the count."""
        return th.cat([self.sum[row].detach().cpu().double(), self.count[row].detach().cpu().double().reshape(1)])

    @staticmethod
    def check_vector(vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless ``vector`` (finite, checked by the caller) can be one row's window."""
        count = float(vector[-1])
        if count != round(count) or not 0 <= count <= MAX_WINDOW_COUNT:
            raise ValueError(f"the learner's window count {count} is not an integer in [0, 2**53]")
        if count == 0 and bool((vector[:-1] != 0).any()):
            raise ValueError("the learner's window is empty (count 0) but its sum is not zero")

    def load_vector(self, vector: th.Tensor, row: int) -> None:
        self.sum[row] = vector[:-1].to(self.sum.device, self.sum.dtype)
        self.count[row] = vector[-1].to(self.count.device, self.count.dtype)

    def check_loaded(self, where: str) -> None:
        """After a file was read: ``ValueError`` naming ``where`` if the window is missing or invalid."""
        if th.isnan(self.count).any():
            raise ValueError(f"{where} has trained with upload='window_mean' but lacks the learners' gradient "
                             "windows (pytorch_variables.pth); it cannot be resumed")
        counts = self.count
        if not (bool(th.isfinite(self.sum).all()) and bool(th.isfinite(counts).all())
                and bool(((counts >= 0) & (counts == counts.round())).all())):
            raise ValueError(f"{where} holds invalid gradient windows (a non-finite sum, or a count that is not an "
                             "integer >= 0); it cannot be loaded")


class CommunicationRule(ABC):
    """Decides, at one iteration, which learners upload, and what.

    The defaults are those of plain distributed PG: the fresh gradient is the candidate, compared with the last
    upload, no σ²_m, no anchor gradient, no local state. Subclasses override what their scheme changes.

    :param n_learners: M, the number of learners of the whole run (the threshold may depend on it).
    """

    #: the rule's hyper-parameters: settable attributes of the rule, exposed by the algorithm under the same names,
    #: saved with a model as plain values (what ``custom_objects`` can replace)
    HYPERPARAMETERS: ClassVar[tuple[str, ...]] = ()
    #: the truncation c of the importance weights of the anchor gradient (``None``: none)
    is_clip: float | None = None
    #: how uploads are encoded (:mod:`sb3_lapg.common.codecs`): the defaults of a rule that does not list
    #: :data:`CODEC_HYPERPARAMETERS` (and of a rule pickled before they existed)
    upload_codec: str = "none"
    codec_rounding: str = "stochastic"
    error_feedback: bool = True

    def __init__(self, n_learners: int) -> None:
        self.n_learners = check_int("n_learners", n_learners, minimum=1)
        self.window: UploadWindow | None = None
        self.codec_state: CodecState | None = None

    def __getstate__(self) -> dict[str, Any]:
        # the windows and residuals travel as tensors in the model's pytorch_variables.pth, never in the pickled rule
        return {k: v for k, v in self.__dict__.items() if k not in ("window", "codec_state", "_attached")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.window = None
        self.codec_state = None

    # ------------------------------------------------------------------------------------- hyper-parameters
    def hyperparameters(self) -> dict[str, Any]:
        """The rule's hyper-parameters by name, as plain values (what a model file holds)."""
        return {name: getattr(self, name) for name in self.HYPERPARAMETERS}

    def configure(self, trained: bool = False, **changes: Any) -> None:
        """Set hyper-parameters, all validated together before any is set (``ValueError`` naming the argument).

        :param trained: the rule has made decisions (its memory and windows depend on the current values);
            changes that would invalidate them are refused.
        """
        unknown = set(changes) - set(self.HYPERPARAMETERS)
        if unknown:
            raise ValueError(f"{type(self).__name__} has no hyper-parameter {short(sorted(unknown))}; it has "
                             f"{list(self.HYPERPARAMETERS) or 'none'}")
        values = self.validate({**self.hyperparameters(), **changes})
        if trained:
            self._refuse_changes_after_training({k: v for k, v in values.items() if v != getattr(self, k)})
        for name, value in values.items():
            setattr(self, name, value)
        self._configured()

    @classmethod
    def validate(cls, values: dict[str, Any]) -> dict[str, Any]:
        """Hyper-parameters checked and normalised (``ValueError`` naming the first bad one)."""
        return validate_codec(dict(values))

    def _refuse_changes_after_training(self, changed: dict[str, Any]) -> None:
        """Raise ``ValueError`` for a change that a trained rule cannot take (any, by default: none)."""
        return None

    def _configured(self) -> None:
        """Called after the hyper-parameters changed (resize state, open or drop the window)."""
        return None

    # --------------------------------------------------------------------------- what the learners compute
    @property
    def per_episode_gradients(self) -> bool:
        """Whether the learners must compute every episode's gradient (for the on-the-fly σ²_m)."""
        return False

    def variance(self, estimated: np.ndarray) -> np.ndarray:
        """σ²_m as the rule uses it, given the learners' on-the-fly estimate (zeros without per-episode gradients)."""
        return estimated

    @property
    def uses_anchor(self) -> bool:
        """Whether the test uses θ̂_m, the parameters of a learner's last upload (a resync then also sends it)."""
        return False

    def needs_anchor_gradient(self, first_iteration: bool) -> bool:
        """Whether the learners must compute ∇̂_m^IS(θ̂_m) this iteration (never at k = 1: everyone uploads)."""
        return self.uses_anchor and not first_iteration

    # ----------------------------------------------------------------------- the learners' side of k
    def attach(self, n_params: int, rows: int, device: th.device | str = "cpu", fill: float = 0.0) -> None:
        """Make the learners' local state for ``rows`` learners of ``n_params`` parameters (``fill``: see
        :class:`UploadWindow`)."""
        self._attached = (int(n_params), int(rows), device)
        self.window = UploadWindow(rows, n_params, device, fill) if self.keeps_window else None
        self.codec_state = None if self.codec.exact else CodecState(rows, n_params, device, fill)

    @property
    def codec(self) -> UploadCodec:
        """How uploads are encoded (``upload_codec``, ``codec_rounding``)."""
        return UploadCodec(self.upload_codec, self.codec_rounding)

    def upload_nbytes(self, n_params: int) -> int:
        """Bytes of one learner's upload of ``n_params`` entries, as encoded."""
        return self.codec.nbytes(n_params)

    @property
    def keeps_window(self) -> bool:
        """Whether a learner keeps the window of its gradients since its last upload."""
        return False

    def candidate(self, fresh: th.Tensor) -> th.Tensor:
        """u_m, what each row's learner would upload (relative to ∇̂_m(θ̂_m)): its fresh gradient, or its window's
        mean (this iteration's gradient added to the window)."""
        return fresh if self.window is None else self.window.add(fresh)

    def learner_decision(self, fresh: th.Tensor, reference: th.Tensor | None, lagged: th.Tensor,
                         learning_rate: float, sigma2: np.ndarray, first_iteration: bool,
                         learners: np.ndarray | list[int] | None = None) -> tuple[Decision, th.Tensor]:
        """The learners' side of the communication at iteration k, for the rows given.

        The test is on ‖u_m − ∇̂_m(θ̂_m)‖², or on ‖∇̂_m(θ^k) − ∇̂_m^IS(θ̂_m)‖² when ``reference`` (the anchor
        gradient) was computed. What is uploaded is δ∇_m^k = u_m − ∇̂_m(θ̂_m) either way, so the controller's
        aggregate does not depend on the test. The windows of the learners that upload are emptied.

        :param fresh: ``(K, P)`` ∇̂_m(θ^k).
        :param reference: ``(K, P)`` ∇̂_m^IS(θ̂_m), or ``None``.
        :param lagged: ``(K, P)`` ∇̂_m(θ̂_m), the last upload of each learner (the controller's copy).
        :param learning_rate: α^k, as broadcast.
        :param sigma2: ``(K,)`` σ²_m as the rule uses it.
        :param first_iteration: k = 1 (every learner uploads).
        :param learners: which learners the K rows are (default: all M, in order).
        :return: the decision and ``(K, P)`` δ∇_m^k (rows of silent learners are not sent).
        """
        candidate = self.candidate(fresh)
        if self.codec_state is not None:
            return self._encoded_decision(fresh, reference, candidate, lagged, learning_rate, sigma2,
                                          first_iteration, learners)
        tested, compared = (fresh, reference) if reference is not None else (candidate, lagged)
        decision = self.decide(tested, compared, learning_rate, sigma2, first_iteration, learners)
        if self.window is not None:
            self.window.clear(decision.uploaded)
        return decision, candidate - lagged.to(candidate.device, candidate.dtype)

    def _encoded_decision(self, fresh: th.Tensor, reference: th.Tensor | None, candidate: th.Tensor,
                          lagged: th.Tensor, learning_rate: float, sigma2: np.ndarray, first_iteration: bool,
                          learners: np.ndarray | list[int] | None) -> tuple[Decision, th.Tensor]:
        """:meth:`learner_decision` with an encoded upload: every row's innovation is encoded (with the error
        feedback of :class:`~sb3_lapg.common.codecs.CodecState`), the test is on the decoded innovation p̂, the one
        the controller would receive (the same-sample test is on its own two gradients, as without a codec), and
        p̂ is what is returned: the controller's copy and the learner's stay bit-identical."""
        rows = np.arange(self.n_learners) if learners is None else np.asarray(learners)
        innovation = candidate - lagged.to(candidate.device, candidate.dtype)
        _, payload, sent = self.codec_state.encode(self.codec, innovation, rows, self.error_feedback)
        tested, compared = (fresh, reference) if reference is not None else (sent, th.zeros_like(sent))
        decision = self.decide(tested, compared, learning_rate, sigma2, first_iteration, learners)
        decision.payload = payload
        self.codec_state.commit(decision.uploaded, innovation, sent)
        if self.window is not None:
            self.window.clear(decision.uploaded)
        return decision, sent

    def snapshot(self) -> Any:
        """The learners' local state, to :meth:`restore` when an iteration is undone (a non-finite step)."""
        window = None if self.window is None else self.window.snapshot()
        return window if self.codec_state is None else (window, self.codec_state.snapshot())

    def restore(self, snapshot: Any) -> None:
        if self.codec_state is not None and snapshot is not None:
            snapshot, codec = snapshot
            self.codec_state.restore(codec)
        if self.window is not None and snapshot is not None:
            self.window.restore(snapshot)

    # ----------------------------------------------------------------------------------------------- the test
    @abstractmethod
    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        """Right-hand side of the upload test per learner: learner m uploads iff ‖δ∇_m‖² ≥ it."""

    def decide(
        self,
        fresh: th.Tensor,
        lagged: th.Tensor,
        learning_rate: float,
        sigma2: np.ndarray,
        first_iteration: bool,
        learners: np.ndarray | list[int] | None = None,
    ) -> Decision:
        """The upload decision of the learners whose rows are given.

        :param fresh: ``(K, P)`` the tested vectors (∇̂_m(θ^k), or the window means u_m).
        :param lagged: ``(K, P)`` the point each is compared with: their last uploads ∇̂_m(θ̂_m^{k−1}) (eq. (15)) or,
            for the same-sample innovation, ∇̂_m^IS(θ̂_m) of the current batch.
        :param learning_rate: α^k, as broadcast by the controller.
        :param sigma2: ``(K,)`` σ²_m as the rule uses it.
        :param first_iteration: k = 1 of Algorithm 2, where every learner uploads.
        :param learners: which learners the K rows are (default: all M, in order); a learner process passes its own.
        """
        lhs = innovation_sq(fresh, lagged)
        threshold = np.asarray(self.threshold(learning_rate, np.asarray(sigma2, dtype=np.float64)), np.float64)
        threshold = np.broadcast_to(threshold, lhs.shape).copy()
        if first_iteration:
            return Decision(np.ones(len(lhs), dtype=bool), lhs, threshold, np.zeros(len(lhs), dtype=bool))
        passed = lhs >= threshold
        forced = self.forced(np.arange(self.n_learners) if learners is None else np.asarray(learners)) & ~passed
        return Decision(passed | forced, lhs, threshold, forced)

    def forced(self, learners: np.ndarray) -> np.ndarray:
        """Which of ``learners`` must upload whatever their innovation (none, unless the rule bounds staleness)."""
        return np.zeros(len(learners), dtype=bool)

    # ------------------------------------------------------------------------------------ the controller's side
    def observe_reports(self, innovation_sq: np.ndarray, threshold: np.ndarray) -> None:
        """Record the learners' reports of an iteration, before :meth:`observe_round` (``(M,)`` each, NaN where a
        learner did not report); rules that adapt to them override this."""
        return None

    def observe_round(self, uploaded: np.ndarray, step_sq_norm: float, direction_sq_norm: float) -> None:
        """Record an iteration's outcome at the controller (rules with memory override this).

        :param uploaded: ``(M,)`` the set M^k.
        :param step_sq_norm: ‖θ^{k+1} − θ^k‖² (the optimizer's step, momentum included).
        :param direction_sq_norm: ‖α ∇̂^k‖², the plain gradient step along the lagged aggregate.
        """
        return None

    # ---------------------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, np.ndarray]:
        """The rule's broadcast state as float64 arrays: saved with the model and sent to the learners with θ^k."""
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict`; raises ``ValueError`` on a missing key, a wrong shape or a non-finite value."""
        for key, template in self.state_dict().items():
            if key not in state:
                raise ValueError(f"rule state lacks {key!r}; {type(self).__name__} needs {sorted(self.state_dict())}")
            value = np.asarray(state[key], dtype=np.float64)
            if value.shape != template.shape or not np.isfinite(value).all():
                raise ValueError(f"rule state {key}={short(value)} is invalid: it must be finite of shape "
                                 f"{template.shape}")
            self._set_state(key, value.copy())

    def _set_state(self, key: str, value: np.ndarray) -> None:
        setattr(self, key, value)

    def state_vector(self) -> np.ndarray:
        """:meth:`state_dict` flattened in key order (the wire format of the HEADER)."""
        state = self.state_dict()
        if not state:
            return np.zeros(0)
        return np.concatenate([np.ravel(state[key]) for key in sorted(state)]).astype(np.float64)

    def load_state_vector(self, vector: np.ndarray) -> None:
        """Inverse of :meth:`state_vector`."""
        vector = np.asarray(vector, dtype=np.float64)
        if vector.shape != (self.state_size,):
            raise ValueError(f"rule state vector has shape {vector.shape}, expected ({self.state_size},)")
        state, offset = {}, 0
        for key, template in sorted(self.state_dict().items()):
            state[key] = vector[offset : offset + template.size].reshape(template.shape)
            offset += template.size
        self.load_state_dict(state)

    @property
    def state_size(self) -> int:
        return sum(v.size for v in self.state_dict().values())

    # ------------------------------------------------------------------------------ the learners' local state
    @property
    def local_state_size(self) -> int:
        """Length of one learner's :meth:`local_state` (its window: P + 1, then its codec state: P + 1; 0 without
        either)."""
        window = 0 if self.window is None else self.window.sum.shape[1] + 1
        return window + (0 if self.codec_state is None else self.codec_state.residual.shape[1] + 1)

    def local_state(self, row: int) -> th.Tensor:
        """Learner ``row``'s local state, float64 on the CPU (a copy)."""
        parts = [th.zeros(0, dtype=th.float64) if self.window is None else self.window.vector(row)]
        if self.codec_state is not None:
            parts.append(self.codec_state.vector(row))
        return th.cat(parts)

    def _split_local_state(self, vector: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        cut = 0 if self.window is None else self.window.sum.shape[1] + 1
        return vector[:cut], vector[cut:]

    def check_local_state(self, vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless the (finite, correctly sized) ``vector`` can be one learner's local state."""
        window, codec = self._split_local_state(vector)
        if self.window is not None:
            UploadWindow.check_vector(window)
        if self.codec_state is not None:
            CodecState.check_vector(codec)

    def load_local_state(self, vector: th.Tensor, row: int) -> None:
        window, codec = self._split_local_state(vector)
        if self.window is not None:
            self.window.load_vector(window, row)
        if self.codec_state is not None:
            self.codec_state.load_vector(codec, row)

    def check_loaded(self, where: str) -> None:
        """After a trained model's file was read: ``ValueError`` naming ``where`` if local state is missing."""
        if self.window is not None:
            self.window.check_loaded(where)
        if self.codec_state is not None:
            self.codec_state.check_loaded(where)

    def load_memory_from(self, saved: CommunicationRule) -> None:
        """Take over the broadcast state of ``saved`` (the same rule as read from a file, maybe from an older
        release; this rule has the file's hyper-parameters)."""
        self.load_state_dict(saved.state_dict())


class AlwaysUpload(CommunicationRule):
    """Plain distributed PG (Algorithm 1): every learner uploads at every iteration, encoded by ``upload_codec``
    (with its error feedback, :mod:`sb3_lapg.common.codecs`)."""

    HYPERPARAMETERS = CODEC_HYPERPARAMETERS

    def __init__(self, n_learners: int, upload_codec: str = "none", codec_rounding: str = "stochastic",
                 error_feedback: bool = True) -> None:
        super().__init__(n_learners)
        values = self.validate(dict(upload_codec=upload_codec, codec_rounding=codec_rounding,
                                    error_feedback=error_feedback))
        for name, value in values.items():
            setattr(self, name, value)

    def _refuse_changes_after_training(self, changed: dict[str, Any]) -> None:
        refuse_codec_changes(self, changed)

    def _configured(self) -> None:
        reattach(self)

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        return np.full(np.shape(sigma2), -np.inf)


class LAPGCondition(CommunicationRule):
    """The LAPG condition, eq. (15) of the paper, and its variants:

        ‖δ∇_m^k‖² ≥ ξ / (α² M²) Σ_{d=1..D} ‖θ^{k+1−d} − θ^{k−d}‖² + c_σ σ²_m,

    with documented options beyond the paper: the movement term on the plain gradient steps ‖α ∇̂^{k−d}‖² instead of
    the optimizer's θ differences (which include heavy-ball momentum, while the derivation assumes Δθ = −α∇̂); a
    bound on staleness, the clock rule of LAQ/LASG (a learner silent for D̄ iterations uploads); the same-sample
    test against ∇̂_m^IS(θ̂_m); and the window-mean upload. See :class:`~sb3_lapg.LAPG` for every argument.

    :param n_learners: M.
    :param D: number of recent parameter differences in the sum.
    :param xi: ξ, the weight of the parameter-movement term (``None``: 1/D).
    :param sigma2_coef: c_σ, the weight of the variance term (6 in the paper).
    :param movement: ``"step"`` (‖θ^{k+1−d} − θ^{k−d}‖², the paper's) or ``"gradient"`` (‖α ∇̂^{k−d}‖²).
    :param max_staleness: D̄, or ``None`` (no bound, the paper's rule).
    :param sigma2: σ²_m: a number ≥ 0 for every learner, or ``"batch"`` (on-the-fly per-episode estimate).
    :param innovation: ``"stale"`` (eq. (15)) or ``"same_sample"``.
    :param is_clip: with ``"same_sample"``: the truncation c ≥ 1 of the importance ratios (``None``: none).
    :param upload: ``"fresh"`` (the paper's) or ``"window_mean"``.
    """

    HYPERPARAMETERS = ("D", "xi", "sigma2", "sigma2_coef", "movement", "max_staleness", "innovation", "is_clip",
                       "upload", *CODEC_HYPERPARAMETERS)

    def __init__(self, n_learners: int, D: int, xi: float | None, sigma2_coef: float, movement: str = "step",
                 max_staleness: int | None = None, sigma2: float | str = 0.0, innovation: str = "stale",
                 is_clip: float | None = None, upload: str = "fresh", upload_codec: str = "none",
                 codec_rounding: str = "stochastic", error_feedback: bool = True) -> None:
        super().__init__(n_learners)
        values = self.validate(dict(D=D, xi=xi, sigma2=sigma2, sigma2_coef=sigma2_coef, movement=movement,
                                    max_staleness=max_staleness, innovation=innovation, is_clip=is_clip,
                                    upload=upload, upload_codec=upload_codec, codec_rounding=codec_rounding,
                                    error_feedback=error_feedback))
        for name, value in values.items():
            setattr(self, name, value)
        # the movement term's D recent entries, newest first; zeros before the first update (θ^{1−d} := θ^1)
        self.step_history = np.zeros(self.D, dtype=np.float64)
        # iterations since each learner's last upload (counted by the controller, broadcast with θ^k)
        self.staleness = np.zeros(self.n_learners, dtype=np.float64)

    @classmethod
    def validate(cls, values: dict[str, Any]) -> dict[str, Any]:
        out = dict(values)
        out["D"] = check_int("D", values["D"], minimum=1, maximum=MAX_HISTORY)
        xi = values["xi"]
        out["xi"] = 1.0 / out["D"] if xi is None else check_real("xi", xi, low=0.0)
        out["sigma2"] = check_sigma2(values["sigma2"])
        out["sigma2_coef"] = check_real("sigma2_coef", values["sigma2_coef"], low=0.0)
        out["movement"] = check_choice("movement", values["movement"], MOVEMENTS)
        staleness = values["max_staleness"]
        out["max_staleness"] = None if staleness is None else check_int("max_staleness", staleness, 1)
        out["innovation"], out["is_clip"] = check_innovation(values["innovation"], values["is_clip"])
        out["upload"] = check_choice("upload", values["upload"], UPLOADS)
        return validate_codec(out)

    def _refuse_changes_after_training(self, changed: dict[str, Any]) -> None:
        for name, why in (("D", f"the movement history holds D={self.D} entries"),
                          ("upload", f"the learners' windows were kept for upload={self.upload!r}")):
            if name in changed:
                raise ValueError(f"{name}={short(changed[name])} cannot be set on a trained model: {why}; keep "
                                 f"{name}={getattr(self, name)!r} (or start a new model)")
        refuse_codec_changes(self, changed)

    def _configured(self) -> None:
        if len(self.step_history) != self.D:  # before training only: the history is all zeros
            self.step_history = np.zeros(self.D, dtype=np.float64)
        reattach(self)

    @property
    def per_episode_gradients(self) -> bool:
        return self.sigma2 == "batch"

    def variance(self, estimated: np.ndarray) -> np.ndarray:
        return estimated if self.sigma2 == "batch" else np.full(len(estimated), float(self.sigma2))

    @property
    def uses_anchor(self) -> bool:
        return self.innovation == "same_sample"

    @property
    def keeps_window(self) -> bool:
        return self.upload == "window_mean"

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        moved = float(self.step_history.sum())
        if learning_rate > 0:
            movement = self.xi / (learning_rate**2 * self.n_learners**2) * moved
        else:  # α = 0 (the end of a linear schedule): θ cannot move, so an upload would change nothing
            movement = np.inf if moved > 0 else 0.0
        return movement + self.sigma2_coef * np.asarray(sigma2, dtype=np.float64)

    def forced(self, learners: np.ndarray) -> np.ndarray:
        if self.max_staleness is None:
            return np.zeros(len(learners), dtype=bool)
        return self.staleness[learners] >= self.max_staleness

    def observe_round(self, uploaded: np.ndarray, step_sq_norm: float, direction_sq_norm: float) -> None:
        self.step_history = np.roll(self.step_history, 1)
        self.step_history[0] = step_sq_norm if self.movement == "step" else direction_sq_norm
        self.staleness = np.where(np.asarray(uploaded, dtype=bool), 0.0, self.staleness + 1.0)

    def state_dict(self) -> dict[str, np.ndarray]:
        state = {"step_history": self.step_history.copy()}
        if self.max_staleness is not None:
            state["staleness"] = self.staleness.copy()
        return state

    def load_memory_from(self, saved: CommunicationRule) -> None:
        # the clocks are kept whether or not a bound uses them: take them over too
        history = np.asarray(getattr(saved, "step_history", self.step_history), dtype=np.float64)
        if history.shape != (self.D,) and not history.any():  # an untrained rule: a new D is fine
            history = self.step_history
        if history.shape != (self.D,):
            raise ValueError(f"D={self.D} cannot be set on a trained model: the file's movement history holds "
                             f"D={history.shape[0]} entries; keep D={history.shape[0]}")
        self.load_state_dict({"step_history": history,
                              "staleness": np.asarray(getattr(saved, "staleness", self.staleness), np.float64)})
        self.staleness = np.asarray(getattr(saved, "staleness", self.staleness), dtype=np.float64).copy()


def validate_codec(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` with its codec hyper-parameters (those present) checked."""
    if any(name in values for name in CODEC_HYPERPARAMETERS):
        defaults = {"upload_codec": "none", "codec_rounding": "stochastic", "error_feedback": True}
        merged = {name: values.get(name, default) for name, default in defaults.items()}
        checked = dict(zip(CODEC_HYPERPARAMETERS, check_codec_options(*merged.values()), strict=True))
        values.update({name: checked[name] for name in CODEC_HYPERPARAMETERS if name in values})
    return values


def refuse_codec_changes(rule: CommunicationRule, changed: dict[str, Any]) -> None:
    """``ValueError`` for a codec change a trained rule cannot take (its learners' residuals were kept for it)."""
    for name in ("upload_codec", "error_feedback"):
        if name in changed:
            raise ValueError(f"{name}={short(changed[name])} cannot be set on a trained model: the learners' "
                             f"quantisation residuals were kept for {name}={getattr(rule, name)!r}; keep it (or start "
                             "a new model)")


def reattach(rule: CommunicationRule) -> None:
    """After the hyper-parameters changed (before training): make the local state the new values need."""
    attached = getattr(rule, "_attached", None)
    if attached is not None and (rule.keeps_window != (rule.window is not None)
                                 or rule.codec.exact != (rule.codec_state is None)):
        rule.attach(*attached)


def check_sigma2(sigma2: Any) -> float | str:
    """σ²: ``"batch"`` or a finite number ≥ 0."""
    message = f"sigma2={short(sigma2)} is invalid: it must be 'batch' or a finite number >= 0"
    if isinstance(sigma2, str):
        if sigma2 != "batch":
            raise ValueError(message)
        return sigma2
    try:
        return check_real("sigma2", sigma2, low=0.0)
    except ValueError:
        raise ValueError(message) from None


def check_innovation(innovation: Any, is_clip: Any) -> tuple[str, float | None]:
    """``(innovation, is_clip)`` checked: ``innovation`` one of :data:`INNOVATIONS`; ``is_clip`` ``None`` or a
    number ≥ 1 (``inf``: no truncation), and only with ``innovation="same_sample"``."""
    check_choice("innovation", innovation, INNOVATIONS)
    if is_clip is None:
        return innovation, None
    if isinstance(is_clip, (bool, np.bool_)) or not isinstance(is_clip, (int, float, np.integer, np.floating)) or (
            math.isnan(is_clip) or is_clip < 1):
        raise ValueError(f"is_clip={short(is_clip)} is invalid: it must be None or a number >= 1 (inf: no "
                         "truncation), the bound c of the importance ratios min(ρ, c)")
    if innovation != "same_sample":
        raise ValueError(f"is_clip={short(is_clip)} applies only with innovation='same_sample' (got "
                         f"innovation={innovation!r}); drop is_clip")
    return innovation, float(is_clip)

"""Communication rules: which learners upload their gradient innovation at an iteration.

A rule sees only what a learner knows locally (its fresh gradient ∇̂_m, its last upload ∇̂_m(θ̂_m), its variance
estimate σ²_m) and what the controller broadcasts with θ^k (the stepsize α and the rule's state, e.g. the recent
parameter movement). So the same :meth:`CommunicationRule.decide` runs for all M learners at once in
``train()`` and for one learner's row in its own process (:mod:`sb3_lapg.torchrun`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_lapg.validation import check_choice, check_int, check_real, short

#: the movement term of eq. (15): the optimizer's θ differences, or the plain gradient steps α∇̂
MOVEMENTS = ("step", "gradient")
#: the point ∇̂_m(θ^k) is compared with: the stale upload ∇̂_m(θ̂_m) (eq. (15)), or the importance-weighted gradient
#: of the same batch at θ̂_m (LASG's same-sample rule)
INNOVATIONS = ("stale", "same_sample")
#: what a learner uploads relative to: its fresh gradient ∇̂_m(θ^k) (the paper's), or the mean of its fresh gradients
#: over the iterations since its last upload (every sample it drew then counts, not only the last batch's)
UPLOADS = ("fresh", "window_mean")


@dataclass
class Decision:
    """One iteration's upload decision for some learners (all M, or one learner's row).

    :param uploaded: ``(K,)`` bool, whether each learner uploads δ∇_m^k (the set M^k).
    :param innovation_sq: ``(K,)`` ‖δ∇_m^k‖² = ‖∇̂_m(θ^k) − ∇̂_m(θ̂_m^{k−1})‖².
    :param threshold: ``(K,)`` the right-hand side of the rule's test (``-inf``: always uploads).
    :param forced: ``(K,)`` bool, uploads forced by the rule's bound on staleness although the test failed.
    """

    uploaded: np.ndarray
    innovation_sq: np.ndarray
    threshold: np.ndarray
    forced: np.ndarray | None = None


class CommunicationRule(ABC):
    """Decides, at one iteration, which learners upload.

    :param n_learners: M, the number of learners of the whole run (the threshold may depend on it).
    """

    def __init__(self, n_learners: int) -> None:
        self.n_learners = check_int("n_learners", n_learners, minimum=1)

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

        :param fresh: ``(K, P)`` ∇̂_m(θ^k) of K learners.
        :param lagged: ``(K, P)`` the point each fresh gradient is compared with: their last uploads ∇̂_m(θ̂_m^{k−1})
            (eq. (15)) or, for the same-sample innovation, ∇̂_m^IS(θ̂_m) of the current batch. It is not what is
            uploaded: that stays ∇̂_m(θ^k) − ∇̂_m(θ̂_m), so the controller's aggregate is the same.
        :param learning_rate: α^k, as broadcast by the controller.
        :param sigma2: ``(K,)`` σ²_m as the rule uses it.
        :param first_iteration: k = 1 of Algorithm 2, where every learner uploads.
        :param learners: which learners the K rows are (default: all M, in order); a learner process passes its own.
        """
        innovation_sq = ((fresh - lagged) ** 2).sum(dim=1).double().cpu().numpy()
        threshold = np.asarray(self.threshold(learning_rate, np.asarray(sigma2, dtype=np.float64)), np.float64)
        threshold = np.broadcast_to(threshold, innovation_sq.shape).copy()
        if first_iteration:
            return Decision(np.ones(len(innovation_sq), dtype=bool), innovation_sq, threshold,
                            np.zeros(len(innovation_sq), dtype=bool))
        passed = innovation_sq >= threshold
        forced = self.forced(np.arange(self.n_learners) if learners is None else np.asarray(learners)) & ~passed
        return Decision(passed | forced, innovation_sq, threshold, forced)

    def forced(self, learners: np.ndarray) -> np.ndarray:
        """Which of ``learners`` must upload whatever their innovation (none, unless the rule bounds staleness)."""
        return np.zeros(len(learners), dtype=bool)

    def observe_round(self, uploaded: np.ndarray, step_sq_norm: float, direction_sq_norm: float) -> None:
        """Record an iteration's outcome at the controller (rules with memory override this).

        :param uploaded: ``(M,)`` the set M^k.
        :param step_sq_norm: ‖θ^{k+1} − θ^k‖² (the optimizer's step, momentum included).
        :param direction_sq_norm: ‖α ∇̂^k‖², the plain gradient step along the lagged aggregate.
        """
        return None

    def state_dict(self) -> dict[str, np.ndarray]:
        """The rule's state as float64 arrays: saved with the model and broadcast to the learners with θ^k."""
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


class AlwaysUpload(CommunicationRule):
    """Plain distributed PG (Algorithm 1): every learner uploads at every iteration."""

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        return np.full(np.shape(sigma2), -np.inf)


class LAPGCondition(CommunicationRule):
    """The LAPG condition, eq. (15) of the paper:

        ‖δ∇_m^k‖² ≥ ξ / (α² M²) Σ_{d=1..D} ‖θ^{k+1−d} − θ^{k−d}‖² + c_σ σ²_m,

    with two documented options beyond the paper: the movement term on the plain gradient steps ‖α ∇̂^{k−d}‖²
    instead of the optimizer's θ differences (which include heavy-ball momentum, while the derivation assumes
    Δθ = −α∇̂), and a bound on staleness, the clock rule of LAQ/LASG: a learner silent for D̄ iterations uploads.

    :param n_learners: M.
    :param D: number of recent parameter differences in the sum.
    :param xi: ξ, the weight of the parameter-movement term.
    :param sigma2_coef: c_σ, the weight of the variance term (6 in the paper).
    :param movement: ``"step"`` (‖θ^{k+1−d} − θ^{k−d}‖², the paper's) or ``"gradient"`` (‖α ∇̂^{k−d}‖²).
    :param max_staleness: D̄, or ``None`` (no bound, the paper's rule).
    """

    def __init__(self, n_learners: int, D: int, xi: float, sigma2_coef: float, movement: str = "step",
                 max_staleness: int | None = None) -> None:
        super().__init__(n_learners)
        self.D = check_int("D", D, minimum=1)
        self.xi = check_real("xi", xi, low=0.0)
        self.sigma2_coef = check_real("sigma2_coef", sigma2_coef, low=0.0)
        self.movement = check_choice("movement", movement, MOVEMENTS)
        self.max_staleness = None if max_staleness is None else check_int("max_staleness", max_staleness, 1)
        # the movement term's D recent entries, newest first; zeros before the first update (θ^{1−d} := θ^1)
        self.step_history = np.zeros(self.D, dtype=np.float64)
        # iterations since each learner's last upload (counted by the controller, broadcast with θ^k)
        self.staleness = np.zeros(self.n_learners, dtype=np.float64)

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        moved = float(self.step_history.sum())
        if learning_rate > 0:
            movement = self.xi / (learning_rate**2 * self.n_learners**2) * moved
        else:  # α = 0 (the end of a linear schedule): θ cannot move, so an upload would change nothing
            movement = np.inf if moved > 0 else 0.0
        return movement + self.sigma2_coef * np.asarray(sigma2, dtype=np.float64)

    def __setstate__(self, state: dict) -> None:  # rules pickled before the options existed
        self.__dict__.update(state)
        self.__dict__.setdefault("movement", "step")
        self.__dict__.setdefault("max_staleness", None)
        self.__dict__.setdefault("staleness", np.zeros(self.n_learners, dtype=np.float64))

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


def validate_rule_args(D: int, xi: float | None, sigma2: float | str, sigma2_coef: float) -> None:
    """Raise ``ValueError`` naming the argument for LAPG condition hyper-parameters out of range."""
    check_int("D", D, minimum=1)
    if xi is not None:
        check_real("xi", xi, low=0.0)
    if isinstance(sigma2, str):
        if sigma2 != "batch":
            raise ValueError(f"sigma2={short(sigma2)} is invalid: it must be 'batch' or a finite number >= 0")
    else:
        try:
            check_real("sigma2", sigma2, low=0.0)
        except ValueError:
            raise ValueError(f"sigma2={short(sigma2)} is invalid: it must be 'batch' or a finite number >= 0") from None
    check_real("sigma2_coef", sigma2_coef, low=0.0)


def validate_upload(upload: str) -> str:
    """``upload`` checked: one of :data:`UPLOADS`."""
    return check_choice("upload", upload, UPLOADS)


def validate_innovation(innovation: str, is_clip: float | None) -> tuple[str, float | None]:
    """``(innovation, is_clip)`` checked: ``innovation`` one of :data:`INNOVATIONS`; ``is_clip`` ``None`` or a
    number ≥ 1 (``inf``: no truncation), and only with ``innovation="same_sample"``."""
    check_choice("innovation", innovation, INNOVATIONS)
    if is_clip is None:
        return innovation, None
    if isinstance(is_clip, (bool, np.bool_)) or not isinstance(is_clip, (int, float, np.integer, np.floating)) or (
            np.isnan(is_clip) or is_clip < 1):
        raise ValueError(f"is_clip={short(is_clip)} is invalid: it must be None or a number >= 1 (inf: no "
                         "truncation), the bound c of the importance ratios min(ρ, c)")
    if innovation != "same_sample":
        raise ValueError(f"is_clip={short(is_clip)} applies only with innovation='same_sample' (got "
                         f"innovation={innovation!r}); drop is_clip")
    return innovation, float(is_clip)

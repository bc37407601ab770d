"""Communication rules: which learners upload their gradient innovation at an iteration.

A rule sees only what a learner knows locally (its innovation ‖δ∇_m^k‖², its variance estimate σ²_m) and what the
controller broadcasts with θ^k (the recent parameter movement, the stepsize α and the number of learners M).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class CommunicationRule(ABC):
    """Decides, at one iteration, which learners upload."""

    def __init__(self, n_learners: int) -> None:
        self.n_learners = n_learners

    @abstractmethod
    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        """Right-hand side of the upload test per learner, ``(M,)``: learner m uploads iff ‖δ∇_m‖² ≥ it."""

    def observe_step(self, step_sq_norm: float) -> None:
        """Record ‖θ^{k+1} − θ^k‖² after the controller's update (rules with memory override this)."""
        return None


class AlwaysUpload(CommunicationRule):
    """Plain distributed PG (Algorithm 1): every learner uploads at every iteration."""

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        return np.full(self.n_learners, -np.inf)


class LAPGCondition(CommunicationRule):
    """The LAPG condition, eq. (15) of the paper:

        ‖δ∇_m^k‖² ≥ ξ / (α² M²) Σ_{d=1..D} ‖θ^{k+1−d} − θ^{k−d}‖² + c_σ σ²_m.

    :param n_learners: M.
    :param D: number of recent parameter differences in the sum.
    :param xi: ξ, the weight of the parameter-movement term.
    :param sigma2_coef: c_σ, the weight of the variance term (6 in the paper).
    """

    def __init__(self, n_learners: int, D: int, xi: float, sigma2_coef: float) -> None:
        super().__init__(n_learners)
        self.D = D
        self.xi = xi
        self.sigma2_coef = sigma2_coef
        # ‖θ^{k+1−d} − θ^{k−d}‖² for d = 1..D, newest first; zeros before the first update (θ^{1−d} := θ^1)
        self.step_history = np.zeros(D, dtype=np.float64)

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        moved = float(self.step_history.sum())
        if learning_rate > 0:
            movement = self.xi / (learning_rate**2 * self.n_learners**2) * moved
        else:  # α = 0 (the end of a linear schedule): θ cannot move, so an upload would change nothing
            movement = np.inf if moved > 0 else 0.0
        return movement + self.sigma2_coef * np.asarray(sigma2, dtype=np.float64)

    def observe_step(self, step_sq_norm: float) -> None:
        self.step_history = np.roll(self.step_history, 1)
        self.step_history[0] = step_sq_norm


def validate_rule_args(D: int, xi: float, sigma2: float | str, sigma2_coef: float) -> None:
    """Raise ``ValueError`` naming the argument for LAPG condition hyper-parameters out of range."""
    if isinstance(D, bool) or not isinstance(D, (int, np.integer)) or D < 1:
        raise ValueError(f"D={D!r} is invalid: it must be an integer >= 1")
    if not np.isfinite(xi) or xi < 0:
        raise ValueError(f"xi={xi!r} is invalid: it must be a finite number >= 0")
    if isinstance(sigma2, str):
        if sigma2 != "batch":
            raise ValueError(f"sigma2={sigma2!r} is invalid: it must be 'batch' or a finite number >= 0")
    elif not np.isfinite(sigma2) or sigma2 < 0:
        raise ValueError(f"sigma2={sigma2!r} is invalid: it must be 'batch' or a finite number >= 0")
    if not np.isfinite(sigma2_coef) or sigma2_coef < 0:
        raise ValueError(f"sigma2_coef={sigma2_coef!r} is invalid: it must be a finite number >= 0")


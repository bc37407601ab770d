"""The adaptive trigger (``trigger="adaptive"``): the LAPG condition with ξ chosen online by an upload budget.

The LAPG condition (eq. (15)) uploads learner m iff ‖δ∇_m^k‖² ≥ ξ A^k + c_σ σ²_m, with the movement term
A^k = (1/(α²M²)) Σ_{d=1..D} ‖θ^{k+1−d} − θ^{k−d}‖². The Pareto sweep of ``docs/benchmarks.md`` shows the best ξ
differing by 10× between set-ups, because A^k measures the aggregate's movement while ‖δ∇_m‖² measures one learner's
change, and their ratio depends on M, on how alike the learners are and on the noise. The adaptive rule keeps the
condition's form and its movement term, and sets ξ^k from what the learners have reported:

- every learner's REPORT carries its ‖δ∇_m^j‖² and its threshold; their ratio times ξ^j is the ξ at which its test
  would have been exactly at the border, r_m^j = ξ^j ‖δ∇_m^j‖² / (ξ^j A^j + c_σ σ²_m) (exact with the default
  σ² = 0);
- the controller keeps the last D·M finite r (a ring), and its upload budget: a fraction ρ of the uploads plain PG
  makes, counted from iteration 2 (iteration 1 is Algorithm 2's everyone-uploads). With U uploads so far in
  iterations 2..k, the next iteration may spend n = ρ M (k − 1 + 1) − U uploads;
- ξ^{k+1} is the (1 − n/M)-quantile of the ring (∞ when the budget is spent, the ring's median before it holds M
  entries: ``xi`` until then), capped at ``xi_max``: about n learners' innovations would have passed.

So the learners with the largest innovation relative to the movement upload, as many as the budget allows, with no
ξ to choose per task. Staleness stays bounded: a learner silent for D̄ iterations uploads (D̄ = ``max_staleness``,
default 4M, where the budget's mean silence is 1/ρ = 2M), and the forced uploads are paid from the budget.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_lapg.common.rules import LAPGCondition
from sb3_lapg.validation import check_real, short


class AdaptiveLAPG(LAPGCondition):
    """The LAPG condition with ξ^k set online by an upload budget (see the module, and ``docs/algorithms.md``).

    Takes every argument of :class:`~sb3_lapg.common.rules.LAPGCondition` (``xi`` is the first iterations' ξ, until
    the ring holds M ratios), and:

    :param upload_budget: ρ, the fraction of plain PG's uploads to spend after iteration 1, in (0, 1] (``None``:
        1/(2M)).
    :param xi_max: the largest ξ^k (``None``: no cap). ``xi_max`` ≤ 1/(3D) keeps Theorem 1's condition on ξ
        (α ≤ (1 − 3Dξ)/L for every ξ^k) at the price of the budget.
    """

    HYPERPARAMETERS = (*LAPGCondition.HYPERPARAMETERS, "upload_budget", "xi_max")

    def __init__(self, n_learners: int, D: int, xi: float | None, sigma2_coef: float,
                 upload_budget: float | None = None, xi_max: float | None = None, **kwargs: Any) -> None:
        self.upload_budget, self.xi_max = upload_budget, xi_max
        super().__init__(n_learners, D, xi, sigma2_coef, **kwargs)
        extra = self.validate({**self.hyperparameters(), "upload_budget": upload_budget, "xi_max": xi_max})
        self.upload_budget, self.xi_max = extra["upload_budget"], extra["xi_max"]
        self.ring = np.full(self.D * self.n_learners, np.nan, dtype=np.float64)
        # [ξ^k, uploads spent since iteration 2, iterations since iteration 1, the ring's next slot]
        first_xi = self.xi if self.xi_max is None else min(self.xi, self.xi_max)
        self.budget_state = np.array([first_xi, 0.0, 0.0, 0.0], dtype=np.float64)
        self.observed = np.zeros(1, dtype=np.float64)  # iterations observed (the budget starts after the first)

    @classmethod
    def validate(cls, values: dict[str, Any]) -> dict[str, Any]:
        out = super().validate(values)
        budget = values.get("upload_budget")
        if budget is not None:
            budget = check_real("upload_budget", budget, low=0.0)
            if not 0 < budget <= 1:
                raise ValueError(f"upload_budget={short(budget)} is invalid: it must be None (1/(2M)) or a fraction "
                                 "in (0, 1] of plain PG's uploads")
        out["upload_budget"] = budget
        xi_max = values.get("xi_max")
        out["xi_max"] = None if xi_max is None else check_real("xi_max", xi_max, low=0.0)
        return out

    @property
    def budget(self) -> float:
        """ρ as used: ``upload_budget``, or 1/(2M)."""
        return self.upload_budget if self.upload_budget is not None else 1.0 / (2 * self.n_learners)

    @property
    def bound(self) -> int:
        """D̄ as used: ``max_staleness``, or 4M."""
        return self.max_staleness if self.max_staleness is not None else 4 * self.n_learners

    # ------------------------------------------------------------------------------------ the learners' side
    @property
    def current_xi(self) -> float:
        """ξ^k, as the controller set it (broadcast with θ^k)."""
        return float(self.budget_state[0])

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        # eq. (15) with the broadcast ξ^k in ξ's place
        moved = float(self.step_history.sum())
        if learning_rate > 0:
            with np.errstate(over="ignore"):
                movement = self.current_xi / (learning_rate**2 * self.n_learners**2) * moved
        else:
            movement = np.inf if moved > 0 else 0.0
        return movement + self.sigma2_coef * np.asarray(sigma2, dtype=np.float64)

    def forced(self, learners: np.ndarray) -> np.ndarray:
        return self.staleness[learners] >= self.bound

    # ------------------------------------------------------------------------------------ the controller's side
    def observe_reports(self, innovation_sq: np.ndarray, threshold: np.ndarray) -> None:
        xi = float(self.budget_state[0])
        threshold = np.asarray(threshold, np.float64)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ratios = np.asarray(innovation_sq, np.float64) * (xi / threshold)  # ξ/threshold = 1/A: no overflow
        slot = int(self.budget_state[3])
        for ratio in ratios[np.isfinite(ratios) & np.isfinite(threshold) & (threshold > 0)]:
            self.ring[slot % len(self.ring)] = ratio
            slot += 1
        self.budget_state[3] = slot % len(self.ring)

    def observe_round(self, uploaded: np.ndarray, step_sq_norm: float, direction_sq_norm: float) -> None:
        first = self.observed[0] == 0
        self.observed = self.observed + 1.0
        super().observe_round(uploaded, step_sq_norm, direction_sq_norm)
        if not first:  # the budget counts from iteration 2
            self.budget_state[1] += float(np.count_nonzero(uploaded))
            self.budget_state[2] += 1.0
        spend = self.budget * self.n_learners * (self.budget_state[2] + 1.0) - self.budget_state[1]
        filled = self.ring[np.isfinite(self.ring)]
        if len(filled) < self.n_learners:
            xi = self.xi
        elif spend <= 0:
            xi = np.inf
        else:
            xi = float(np.quantile(filled, 1.0 - min(spend, self.n_learners) / self.n_learners))
        if self.xi_max is not None:
            xi = min(xi, self.xi_max)
        # ∞ is not a finite state value: the largest float stands for "nobody passes"
        self.budget_state[0] = min(xi, np.finfo(np.float64).max)

    def state_dict(self) -> dict[str, np.ndarray]:
        ring = np.where(np.isfinite(self.ring), self.ring, -1.0)  # −1: an empty slot (ratios are ≥ 0)
        return {**super().state_dict(), "staleness": self.staleness.copy(), "ring": ring,
                "budget_state": self.budget_state.copy(), "observed": self.observed.copy()}

    def _set_state(self, key: str, value: np.ndarray) -> None:
        if key == "ring":
            value = np.where(value < 0, np.nan, value)
        super()._set_state(key, value)

    def load_memory_from(self, saved: Any) -> None:
        if not isinstance(saved, AdaptiveLAPG):
            raise ValueError(f"the file's rule is a {type(saved).__name__}, not an AdaptiveLAPG: its ξ budget "
                             "cannot be taken over (load it with trigger='fixed')")
        if saved.ring.shape != self.ring.shape or saved.step_history.shape != self.step_history.shape:
            if saved.observed.any():
                raise ValueError(f"D={self.D} cannot be set on a trained model: the file's rule remembers "
                                 f"D={saved.D} ({saved.n_learners} learners); keep D={saved.D}")
            return  # an untrained rule: nothing to take over
        self.load_state_dict(saved.state_dict())


#: the rule kinds of :class:`~sb3_lapg.LAPG`'s ``trigger``, by name
TRIGGERS: dict[str, type[LAPGCondition]] = {"fixed": LAPGCondition, "adaptive": AdaptiveLAPG}
#: the hyper-parameters only the adaptive trigger has
ADAPTIVE_HYPERPARAMETERS = ("upload_budget", "xi_max")


def trigger_rule(trigger: Any) -> type[LAPGCondition]:
    """The rule class of ``trigger`` (``ValueError`` naming the argument and what is allowed)."""
    if not isinstance(trigger, str) or trigger not in TRIGGERS:
        raise ValueError(f"trigger={short(trigger)} is invalid: it must be one of {list(TRIGGERS)}")
    return TRIGGERS[trigger]

"""Two pieces of SB3 glue of the algorithms: when the logs are dumped, and SB3's on-policy arguments.

SB3's ``OnPolicyAlgorithm.learn`` dumps the logger *before* ``train()``, so an iteration's ``train/*`` and
``comm/*`` values would reach TensorBoard at the next iteration's step, one row off ``communication.csv``.
:class:`DeferredDump` moves the dump to the end of the iteration's update.
"""

from __future__ import annotations

import math

from sb3_lapg.validation import check_real


class DeferredDump:
    """Mixin: SB3's ``dump_logs`` runs after the iteration's update (the algorithm's ``train()`` ends with
    :meth:`_dump_pending_logs`), so every scalar of iteration k is at iteration k's step."""

    def _excluded_save_params(self) -> list[str]:
        # last_uploads: the last iteration's Uploads, for callbacks; neither is model state
        return [*super()._excluded_save_params(), "last_uploads", "_pending_dump"]  # type: ignore[misc]

    def dump_logs(self, iteration: int = 0) -> None:
        """Remember the dump SB3 asks for before ``train()``; :meth:`_dump_pending_logs` does it."""
        self._pending_dump = iteration

    def _dump_pending_logs(self) -> None:
        iteration = getattr(self, "_pending_dump", None)
        if iteration is not None:
            self._pending_dump = None
            super().dump_logs(iteration)  # type: ignore[misc]


def check_on_policy_arguments(max_grad_norm: float, ent_coef: float) -> None:
    """SB3's on-policy arguments, checked by name: ``max_grad_norm`` > 0 (``inf``: no clipping) and ``ent_coef``
    (:func:`check_ent_coef`)."""
    if not (isinstance(max_grad_norm, (int, float)) and math.isinf(max_grad_norm) and max_grad_norm > 0):
        check_real("max_grad_norm", max_grad_norm, low=0.0, low_open=True)
    check_ent_coef(ent_coef)


def check_ent_coef(ent_coef: float) -> float:
    """``ent_coef``, the entropy bonus's coefficient c (learner m's loss is L_m − c·H_m, docs/algorithms.md): a
    finite real ≥ 0 (a negative c would reward determinism, which no SB3 algorithm means by it)."""
    return check_real("ent_coef", ent_coef, low=0.0)


__all__ = ["DeferredDump", "check_ent_coef", "check_on_policy_arguments"]

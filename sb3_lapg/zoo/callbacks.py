"""RL Zoo's Optuna callback, firing after whole iterations of LAPG/DistPG; the evaluation and checkpoint callbacks
the shim uses are the core package's (:mod:`sb3_lapg.callbacks`, re-exported here), so that nothing here but Optuna's
needs rl_zoo3.

RL Zoo's frequencies (``--eval-freq``, ``--save-freq``, the Optuna evaluations ``n_timesteps / --n-evaluations``)
are environment steps; an LAPG/DistPG iteration is ``n_steps`` calls of ``num_envs`` sub-envs, and the policy changes
only between iterations: see :class:`sb3_lapg.callbacks.EveryIterations`.
"""

from __future__ import annotations

from typing import Any

from rl_zoo3.callbacks import TrialEvalCallback

from sb3_lapg.callbacks import (
    EveryIterations,
    IterationCheckpointCallback,
    IterationEvalCallback,
    IterationFrequencyWarning,
    iteration_size,
    iterations_between,
    warn_below_iteration,
)


class IterationTrialEvalCallback(EveryIterations, TrialEvalCallback):
    """RL Zoo's Optuna :class:`~rl_zoo3.callbacks.TrialEvalCallback` (reports to the trial, prunes) every
    ``round(every_steps / iteration)`` iterations; the ``eval_freq`` RL Zoo computes is replaced."""

    flag = "n_timesteps / --n-evaluations"

    def __init__(self, eval_env: Any, trial: Any, every_steps: int, eval_freq: int | None = None,
                 **kwargs: Any) -> None:
        del eval_freq  # RL Zoo's value counts VecEnv calls; every_steps counts environment steps
        super().__init__(eval_env, trial, eval_freq=1, **kwargs)
        self._setup_iterations(every_steps)


__all__ = ["IterationCheckpointCallback", "IterationEvalCallback", "IterationFrequencyWarning",
           "IterationTrialEvalCallback", "iteration_size", "iterations_between", "warn_below_iteration"]

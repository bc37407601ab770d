"""RL Zoo's ``ExperimentManager`` adapted to LAPG/DistPG iterations and upload counts.

:class:`LAPGExperimentManager` changes, for ``--algo lapg``/``distpg`` only:

* ``--eval-freq`` and ``--save-freq`` (and the Optuna evaluations of ``-optimize``) fire after whole iterations
  (:mod:`sb3_lapg.zoo.callbacks`), with a warning when smaller than one iteration;
* ``-n`` smaller than one iteration warns that one whole iteration runs;
* without pandas, the ``-optimize`` report CSV is written with :mod:`csv` (:class:`TrialsCsv`) instead of
  failing after the study has run;
* a :class:`~sb3_lapg.callbacks.CommunicationCallback` logs the ``comm/*`` scalars (stdout, TensorBoard) and writes
  ``communication.csv`` into the run folder; the saved model's ledger is printed at the end.

Other algorithms run RL Zoo's behaviour unchanged.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import importlib.util
import os
from typing import Any

import optuna
from rl_zoo3 import exp_manager
from rl_zoo3.callbacks import SaveVecNormalizeCallback
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import ProgressBarCallback

from sb3_lapg.callbacks import CommunicationCallback
from sb3_lapg.config import ALGOS
from sb3_lapg.zoo.callbacks import (
    IterationCheckpointCallback,
    IterationEvalCallback,
    IterationTrialEvalCallback,
    warn_below_iteration,
)
from sb3_lapg.zoo.parsing import patched

#: the per-iteration record written into RL Zoo's run folder
CSV_NAME = "communication.csv"


class TrialsCsv:
    """What RL Zoo uses of ``study.trials_dataframe()`` (its ``to_csv``), for when pandas is not installed: one row
    per trial with its number, state, value and parameters (``params_<name>``), as optuna's own columns."""

    def __init__(self, study: optuna.Study) -> None:
        self.study = study

    def to_csv(self, path: str) -> None:
        trials = self.study.trials
        names = sorted({name for trial in trials for name in trial.params})
        with open(path, "w", newline="") as file:
            writer = csv.writer(file)
            writer.writerow(["number", "state", "value", *(f"params_{name}" for name in names)])
            for trial in trials:
                writer.writerow([trial.number, trial.state.name, trial.value,
                                 *(trial.params.get(name, "") for name in names)])


def _trials_csv(study: optuna.Study, *args: Any, **kwargs: Any) -> TrialsCsv:
    return TrialsCsv(study)


class LAPGExperimentManager(exp_manager.ExperimentManager):
    """``ExperimentManager`` whose frequencies count whole iterations and whose runs log upload counts."""

    @property
    def ours(self) -> bool:
        return self.algo in ALGOS

    def create_callbacks(self) -> None:
        if not self.ours:
            super().create_callbacks()
            return
        if self.show_progress:
            self.callbacks.append(ProgressBarCallback())
        if self.save_freq > 0:
            self.callbacks.append(IterationCheckpointCallback(self.save_freq, save_path=self.save_path,
                                                              name_prefix="rl_model", verbose=1))
        if self.eval_freq > 0 and not self.optimize_hyperparameters:
            if self.verbose > 0:
                print("Creating test environment")
            self.callbacks.append(IterationEvalCallback(
                self.create_envs(self.n_eval_envs, eval_env=True), self.eval_freq,
                callback_on_new_best=SaveVecNormalizeCallback(save_freq=1, save_path=self.params_path),
                best_model_save_path=self.save_path, n_eval_episodes=self.n_eval_episodes, log_path=self.save_path,
                deterministic=self.deterministic_eval))
        if not self.optimize_hyperparameters:
            self.callbacks.append(CommunicationCallback(csv_path=os.path.join(self.save_path, CSV_NAME)))

    def learn(self, model: BaseAlgorithm) -> None:
        if self.ours:
            warn_below_iteration("-n", self.n_timesteps, model, "one whole iteration runs")
        super().learn(model)

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        super().save_trained_model(model)
        if self.ours:
            print(f"Communication: {model.communication}")

    def hyperparameters_optimization(self) -> None:
        if not self.ours:
            super().hyperparameters_optimization()
            return
        every_steps = max(1, int(self.n_timesteps / max(1, self.n_evaluations)))
        factory = functools.partial(IterationTrialEvalCallback, every_steps=every_steps)
        with contextlib.ExitStack() as stack:
            stack.enter_context(patched(exp_manager, "TrialEvalCallback", factory))
            if importlib.util.find_spec("pandas") is None:  # optuna's trials_dataframe() needs it
                stack.enter_context(patched(optuna.study.Study, "trials_dataframe", _trials_csv))
            super().hyperparameters_optimization()


__all__ = ["LAPGExperimentManager", "TrialsCsv", "patched"]

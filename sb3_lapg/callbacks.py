"""The package's callbacks, in one home (no rl_zoo3 needed; the RL Zoo shim and the CLI use these):

- :class:`CommunicationCallback`: the communication ledger as ``communication.csv``, one row per iteration (the
  algorithms log the ``comm/*`` scalars themselves; this adds the per-iteration CSV that ``sb3-lapg report`` and
  ``plot`` read);
- :class:`IterationEvalCallback`, :class:`IterationCheckpointCallback`: SB3's ``EvalCallback`` and
  ``CheckpointCallback`` firing after whole iterations (:class:`EveryIterations`): their frequencies are environment
  steps, an LAPG/DistPG iteration is ``n_steps`` calls of ``num_envs`` sub-envs, and the policy changes only between
  iterations, so a firing inside a rollout would repeat the last one; a frequency of F environment steps becomes
  "after every ``max(1, round(F / (num_envs · n_steps)))`` iterations" (a frequency below one iteration warns once);
- SB3's :class:`~stable_baselines3.common.callbacks.StopTrainingOnRewardThreshold` (re-exported), as the
  ``callback_on_new_best`` of :class:`IterationEvalCallback`, stops training after a whole iteration;
- plain SB3 ``CheckpointCallback``, ``EvalCallback`` and ``EveryNTimesteps`` that would act inside an iteration
  warn once, by name (:class:`MidIterationWarning`, :func:`mid_iteration_problem`);
- :class:`IterationCheckpoint`: the CLI's resumable checkpoint, saved atomically under one name at iteration
  boundaries; :class:`ProgressLine`: a progress line every few iterations.
"""

from __future__ import annotations

import csv
import io
import os
import sys
import time
import warnings
from typing import Any, TextIO

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnRewardThreshold,
)

from sb3_lapg.common.alignment import MidIterationWarning, mid_iteration_problem
from sb3_lapg.common.ledger import CSV_FIELDS
from sb3_lapg.fileio import atomic_save, atomic_write


class CommunicationCallback(BaseCallback):
    """Append every iteration's row of the ledger (:data:`~sb3_lapg.common.ledger.CSV_FIELDS`) to a CSV file.

    An iteration's update happens in ``train()`` after its rollout, so each rollout end writes the iteration before
    it, and the end of training writes the last one. The file is flushed after each row and appended to when
    training resumes.

    :param csv_path: where to write the rows (None: write nothing; the ``comm/*`` scalars are logged anyway).
    :param trigger_csv_path: also write the trigger's two sides, one row per iteration and learner
        (:data:`TRIGGER_FIELDS`: ‖δ∇_m^k‖², the rule's threshold, whether m uploaded); ``sb3-lapg plot`` draws the
        upload raster and the trigger from it. None: not written.
    :param verbose: verbosity level.
    """

    def __init__(self, csv_path: str | None = None, verbose: int = 0, trigger_csv_path: str | None = None) -> None:
        super().__init__(verbose)
        self.csv_path = csv_path
        self.trigger_csv_path = trigger_csv_path
        self._recorded = 0
        self._file: TextIO | None = None
        self._writer: Any = None
        self._trigger_file: TextIO | None = None
        self._trigger_writer: Any = None

    def _on_training_start(self) -> None:
        ledger = getattr(self.model, "communication", None)
        if ledger is None:
            raise ValueError(f"CommunicationCallback needs an LAPG or DistPG model; got {type(self.model).__name__}")
        self._recorded = ledger.n_iterations  # resumed runs: earlier iterations were written by the earlier run
        if self.csv_path is not None:
            directory = os.path.dirname(self.csv_path)
            if directory:
                os.makedirs(directory, exist_ok=True)
            new_file = not os.path.exists(self.csv_path) or os.path.getsize(self.csv_path) == 0
            self._file = open(self.csv_path, "a", newline="")  # kept open for the run
            self._writer = csv.writer(self._file)
            if new_file:
                self._writer.writerow(CSV_FIELDS)
                self._file.flush()
        if self.trigger_csv_path is not None:
            _drop_rows_after(self.trigger_csv_path, ledger.n_iterations)  # a resumed run redoes those iterations
            self._trigger_file, self._trigger_writer = _open_csv(self.trigger_csv_path, TRIGGER_FIELDS)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._write_new()

    def _on_training_end(self) -> None:
        self._write_new()
        for file in (self._file, self._trigger_file):
            if file is not None:
                file.close()
        self._file = self._trigger_file = None

    def _write_new(self) -> None:
        ledger = self.model.communication
        if self._writer is not None and ledger.n_iterations > self._recorded:
            self._writer.writerows(ledger.csv_rows(self._recorded))
            self._file.flush()
        last = getattr(self.model, "last_uploads", None)
        if self._trigger_writer is not None and last is not None and ledger.n_iterations > self._recorded:
            k = ledger.n_iterations  # one update per rollout: the new iteration is the last one
            self._trigger_writer.writerows(
                (k, m, int(bool(last.uploaded[m])), f"{float(last.innovation_sq[m]):.10g}",
                 f"{float(last.threshold[m]):.10g}") for m in range(len(last.uploaded)))
            self._trigger_file.flush()
        self._recorded = ledger.n_iterations


#: columns of :class:`CommunicationCallback`'s ``trigger_csv_path``: per iteration k and learner m, ‖δ∇_m^k‖² (the
#: rule's left-hand side), its threshold (right-hand side; inf: the learner could not upload, nan: did not report)
TRIGGER_FIELDS = ("iteration", "learner", "uploaded", "innovation_sq", "threshold")


def _drop_rows_after(path: str, iteration: int) -> None:
    """Keep the rows of ``path`` up to ``iteration`` (rewritten atomically; nothing if there is no file)."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as file:
        rows = list(csv.reader(file))
    kept = rows[:1] + [row for row in rows[1:] if row and row[0].isdigit() and int(row[0]) <= iteration]
    if len(kept) < len(rows):
        text = io.StringIO()
        csv.writer(text).writerows(kept)
        atomic_write(path, lambda out: out.write(text.getvalue().encode()))


def _open_csv(path: str, fields: tuple[str, ...]) -> tuple[TextIO, Any]:
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    new_file = not os.path.exists(path) or os.path.getsize(path) == 0
    file = open(path, "a", newline="")  # kept open for the run
    writer = csv.writer(file)
    if new_file:
        writer.writerow(fields)
        file.flush()
    return file, writer


class IterationFrequencyWarning(UserWarning):
    """A budget or frequency given in environment steps is smaller than one LAPG/DistPG iteration."""


def iteration_size(model: BaseAlgorithm) -> int:
    """Environment steps of one iteration: ``num_envs`` sub-envs × ``n_steps`` calls."""
    return int(model.n_envs) * int(model.n_steps)


def warn_below_iteration(flag: str, steps: int, model: BaseAlgorithm, consequence: str) -> None:
    """Warn when ``steps`` (the value of ``flag``) is smaller than one iteration of ``model``."""
    size = iteration_size(model)
    if 0 < steps < size:
        warnings.warn(f"{flag} {steps} is smaller than one iteration ({model.n_envs} sub-envs x n_steps "
                      f"{model.n_steps} = {size} environment steps): {consequence}", IterationFrequencyWarning,
                      stacklevel=2)


def iterations_between(model: BaseAlgorithm, steps: int, flag: str) -> int:
    """Whole iterations closest to ``steps`` environment steps (at least 1; warns below one iteration)."""
    warn_below_iteration(flag, steps, model, "it fires once per iteration")
    return max(1, round(steps / iteration_size(model)))


class EveryIterations:
    """Mixin for an SB3 callback whose ``_on_step`` acts when ``n_calls % <freq> == 0``: run that check after every
    ``every_iterations`` completed iterations instead (the wrapped callback's frequency is set to 1 call)."""

    flag = "frequency"

    def _setup_iterations(self, every_steps: int) -> None:
        self.every_steps = int(every_steps)
        self.every_iterations = 1
        self._rollouts = 0  # rollouts collected
        self._fired_for = 0  # the iteration count of the last firing
        self._continue = True

    def _init_callback(self) -> None:
        super()._init_callback()  # type: ignore[misc]
        self.every_iterations = iterations_between(self.model, self.every_steps, self.flag)  # type: ignore[attr-defined]

    def _on_step(self) -> bool:  # every VecEnv call: only propagate a stop request of the last firing
        return self._continue

    def _on_rollout_end(self) -> None:
        self._rollouts += 1

    def _on_rollout_start(self) -> None:  # the previous iteration's update is done
        self._fire_if_due()

    def _on_training_end(self) -> None:
        self._fire_if_due()
        super()._on_training_end()  # type: ignore[misc]

    def _fire_if_due(self) -> None:
        done = self._rollouts
        if self._continue and done > self._fired_for and done % self.every_iterations == 0:
            self._fired_for = done
            self.num_timesteps = self.model.num_timesteps  # type: ignore[attr-defined]
            self._continue = bool(super()._on_step())  # type: ignore[misc]


class IterationEvalCallback(EveryIterations, EvalCallback):
    """:class:`~stable_baselines3.common.callbacks.EvalCallback` every ``round(every_steps / iteration)``
    iterations (``every_steps``: RL Zoo's ``--eval-freq``), after the iteration's update: it evaluates θ^{k+1} and
    records it at the steps of k iterations, as SB3's ``EvalCallback`` with an ``eval_freq`` that is a multiple of
    ``n_steps`` records θ^k there. SB3's arguments otherwise (``callback_on_new_best``, e.g.
    :class:`~stable_baselines3.common.callbacks.StopTrainingOnRewardThreshold`, ``log_path``, ...).

    :param eval_env: the evaluation env.
    :param every_steps: environment steps between evaluations (rounded to whole iterations).
    :param eval_freq: the same under SB3's name, used when ``every_steps`` is None.
    :param kwargs: :class:`~stable_baselines3.common.callbacks.EvalCallback`'s other arguments.
    """

    flag = "--eval-freq"

    def __init__(self, eval_env: Any, every_steps: int | None = None, *, eval_freq: int = 10000,
                 **kwargs: Any) -> None:
        super().__init__(eval_env, eval_freq=1, **kwargs)
        self._setup_iterations(eval_freq if every_steps is None else every_steps)


class IterationCheckpointCallback(EveryIterations, CheckpointCallback):
    """:class:`~stable_baselines3.common.callbacks.CheckpointCallback` every ``round(every_steps / iteration)``
    iterations (``every_steps``: RL Zoo's ``--save-freq``), after the iteration's update: ``<name_prefix>_<steps>
    _steps.zip`` holds θ, the optimizer and the ledger after exactly the iterations its name counts (SB3's, with the
    same name, holds θ and the ledger of one iteration less).

    :param every_steps: environment steps between checkpoints (rounded to whole iterations).
    :param save_path: the folder of the files.
    :param save_freq: the same as ``every_steps`` under SB3's name, used when ``every_steps`` is None.
    :param kwargs: :class:`~stable_baselines3.common.callbacks.CheckpointCallback`'s other arguments.
    """

    flag = "--save-freq"

    def __init__(self, every_steps: int | None = None, save_path: str = "./logs/", *, save_freq: int = 10000,
                 **kwargs: Any) -> None:
        super().__init__(save_freq=1, save_path=save_path, **kwargs)
        self._setup_iterations(save_freq if every_steps is None else every_steps)


class IterationCheckpoint(BaseCallback):
    """Save the model to ``path`` every ``every`` iterations, atomically (:func:`sb3_lapg.fileio.atomic_save`), at
    the start of the next rollout, so the file holds θ^{k+1}, the optimizer and the LAPG state after exactly k
    iterations.

    Not SB3's ``CheckpointCallback``: that one counts calls of ``_on_step`` (VecEnv steps) and so saves during the
    last step of iteration k's rollout, before ``train()``: its file pairs ``num_timesteps`` of k iterations with
    θ and a ledger of k − 1, and a run resumed from it would be one iteration off. It also writes a new
    ``<prefix>_<steps>_steps.zip`` each time (a resume needs one known name) and saves in place, not atomically.
    """

    def __init__(self, path: str, every: int) -> None:
        super().__init__()
        self.path, self.every, self.saved_at = path, every, -1

    def _on_rollout_start(self) -> None:
        k = self.model.communication.n_iterations
        if k and k % self.every == 0 and k != self.saved_at:
            atomic_save(self.model, self.path)
            self.saved_at = k

    def _on_step(self) -> bool:
        return True


class ProgressLine(BaseCallback):
    """One line on stderr every ``every`` iterations: iteration, return ("scaled return" when the learners' rewards
    are scaled), uploads, elapsed time. With ``stop=True`` training stops after ``total`` iterations (a budget in
    env steps gives more iterations than ``total // (n_steps·M)`` when whole episodes end early)."""

    def __init__(self, label: str, total: int, every: int, return_label: str = "return", stop: bool = False) -> None:
        super().__init__()
        self.label, self.total, self.every, self.return_label = label, total, every, return_label
        self.stop = stop
        self._start = time.time()

    def _on_rollout_end(self) -> None:
        self._line(final=False)

    def _on_training_end(self) -> None:
        self._line(final=True)

    def _line(self, final: bool) -> None:
        ledger = self.model.communication
        k = ledger.n_iterations
        if k and (final or k % self.every == 0):
            print(f"{self.label}: iteration {k}/{self.total}, {self.return_label} {ledger.mean_returns[-1]:.2f}, "
                  f"uploads {ledger.total_uploads}, {time.time() - self._start:.0f} s", file=sys.stderr, flush=True)

    def _on_step(self) -> bool:
        # the first step of iteration total + 1 ends learn() before that iteration's update
        return not (self.stop and self.model.communication.n_iterations >= self.total)


__all__ = ["CallbackError", "CommunicationCallback", "EveryIterations", "GuardedCallback", "IterationCheckpoint",
           "IterationCheckpointCallback",
           "IterationEvalCallback", "IterationFrequencyWarning", "MidIterationWarning", "ProgressLine",
           "StopTrainingOnRewardThreshold", "TRIGGER_FIELDS", "iteration_size", "iterations_between",
           "mid_iteration_problem", "warn_below_iteration"]


class CallbackError(ValueError):
    """A callback named by a config failed (wrong keyword arguments surface only once it runs): one line."""


class GuardedCallback(BaseCallback):
    """Runs a config's callback ``inner``; an exception it raises becomes one :class:`CallbackError` line naming
    ``where`` (the entry and the callback), not a traceback in the middle of training.

    :param inner: the callback.
    :param where: how messages name it (``"conf.yml: callback CheckpointCallback"``).
    """

    def __init__(self, inner: BaseCallback, where: str) -> None:
        super().__init__(verbose=inner.verbose)
        self.inner, self.where = inner, where

    def _guard(self, hook: str, *args: Any) -> Any:
        try:
            return getattr(self.inner, hook)(*args)
        except CallbackError:
            raise
        except Exception as error:  # noqa: BLE001 - whatever a user's callback raises, the run names it
            text = " ".join(str(error).split())[:200] or type(error).__name__
            raise CallbackError(f"{self.where} failed in {hook}: {type(error).__name__}: {text}") from None

    def init_callback(self, model: BaseAlgorithm) -> None:
        super().init_callback(model)
        self._guard("init_callback", model)

    def on_training_start(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        self._guard("on_training_start", locals_, globals_)

    def on_rollout_start(self) -> None:
        self._guard("on_rollout_start")

    def on_step(self) -> bool:
        return bool(self._guard("on_step"))

    def on_rollout_end(self) -> None:
        self._guard("on_rollout_end")

    def on_training_end(self) -> None:
        self._guard("on_training_end")

    def update_locals(self, locals_: dict[str, Any]) -> None:
        self._guard("update_locals", locals_)

    def _on_step(self) -> bool:  # never called: on_step forwards to the inner callback
        return True

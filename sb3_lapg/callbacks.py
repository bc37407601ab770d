"""``CommunicationCallback``: the communication ledger, through SB3's logger (TensorBoard, CSV, stdout)."""

from __future__ import annotations

import csv
import os
from typing import Any, TextIO

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

CSV_FIELDS = ("iteration", "timesteps", "mean_return", "uploads", "cumulative_uploads")


class CommunicationCallback(BaseCallback):
    """Record every iteration's uploads to SB3's logger and, optionally, a CSV for plotting.

    Scalars (under ``comm/``): ``uploads`` (this iteration), ``total_uploads`` (cumulative), ``upload_fraction``
    (cumulative uploads over M per iteration; 1 for DistPG), ``bytes_uploaded``, ``broadcasts`` and
    ``learner_<m>/uploads`` (cumulative, per learner). An iteration's update happens in ``train()`` after its
    rollout, so each rollout end records the iteration before it, and the end of training records the last one.
    Values reach the writers when SB3 dumps its logs (every ``log_interval`` iterations; the algorithms of this
    package default to 1); the CSV holds every iteration.

    :param csv_path: where to write rows of (iteration, timesteps, mean_return, uploads, cumulative_uploads); the
        file is appended to when training resumes and flushed after each row.
    :param per_learner: also record ``comm/learner_<m>/uploads``.
    :param verbose: verbosity level.
    """

    def __init__(self, csv_path: str | None = None, per_learner: bool = True, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.csv_path = csv_path
        self.per_learner = per_learner
        self._recorded = 0
        self._file: TextIO | None = None
        self._writer: Any = None

    def _on_training_start(self) -> None:
        ledger = getattr(self.model, "communication", None)
        if ledger is None:
            raise ValueError(f"CommunicationCallback needs an LAPG or DistPG model; got {type(self.model).__name__}")
        self._recorded = ledger.n_iterations  # resumed runs: earlier iterations were recorded by the earlier run
        if self.csv_path is not None:
            directory = os.path.dirname(self.csv_path)
            if directory:
                os.makedirs(directory, exist_ok=True)
            new_file = not os.path.exists(self.csv_path) or os.path.getsize(self.csv_path) == 0
            self._file = open(self.csv_path, "a", newline="")  # noqa: SIM115 (kept open for the run)
            self._writer = csv.writer(self._file)
            if new_file:
                self._writer.writerow(CSV_FIELDS)
                self._file.flush()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._record_new()

    def _on_training_end(self) -> None:
        if self._record_new():
            self.logger.dump(self.num_timesteps)
        if self._file is not None:
            self._file.close()
            self._file = None

    def _record_new(self) -> bool:
        ledger = self.model.communication
        if ledger.n_iterations <= self._recorded:
            return False
        uploads = ledger.uploads
        cumulative = uploads.sum()
        for k in range(self._recorded, ledger.n_iterations):
            if self._writer is not None:
                self._writer.writerow(
                    (k + 1, ledger.timesteps[k], ledger.mean_returns[k], int(uploads[k].sum()),
                     int(uploads[: k + 1].sum()))
                )
        if self._file is not None:
            self._file.flush()
        last = ledger.n_iterations - 1
        self.logger.record("comm/uploads", int(uploads[last].sum()))
        self.logger.record("comm/total_uploads", int(cumulative))
        self.logger.record("comm/upload_fraction", ledger.upload_fraction)
        self.logger.record("comm/bytes_uploaded", ledger.bytes_uploaded)
        self.logger.record("comm/broadcasts", ledger.broadcasts)
        if self.per_learner:
            for m, count in enumerate(np.asarray(ledger.uploads_per_learner)):
                self.logger.record(f"comm/learner_{m}/uploads", int(count))
        self._recorded = ledger.n_iterations
        return True

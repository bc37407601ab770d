"""The communication ledger: who uploaded at each iteration, and what that cost."""

from __future__ import annotations

import csv
import os
from collections.abc import Iterator

import numpy as np

FLOAT32_BYTES = 4
#: columns of ``communication.csv``, one row per iteration
CSV_FIELDS = ("iteration", "timesteps", "mean_return", "uploads", "cumulative_uploads")


class CommunicationLedger:
    """Per-iteration record of the learner-to-controller uploads.

    The controller broadcasts θ^k once per iteration; an upload is one learner's innovation δ∇_m^k, a float32
    vector of ``n_params`` entries. Running totals make :meth:`record` and the totals O(M) per iteration whatever
    the run's length; the per-iteration masks take M bytes each (8 MB for a million iterations of 8 learners).
    Persisted with the model (``save``/``load``), so a resumed run keeps counting.

    :param n_learners: M.
    :param n_params: size of θ (the policy parameters the gradients live in).
    """

    def __init__(self, n_learners: int, n_params: int) -> None:
        self.n_learners = n_learners
        self.n_params = n_params
        self._uploads: list[np.ndarray] = []
        self.timesteps: list[int] = []
        self.mean_returns: list[float] = []
        self._per_learner = np.zeros(n_learners, dtype=np.int64)
        self._cumulative: list[int] = []  # total uploads after each iteration
        self._silent = 0
        self._staleness = np.zeros(n_learners, dtype=np.int64)  # iterations since each learner's last upload

    def refuse(self, iteration: int, learner: int, norm: float, median: float) -> None:
        """Note that learner ``learner``'s upload at ``iteration`` was refused: its gradient's norm ``norm`` was
        far outside the other learners' (median ``median``); it is not counted as an upload."""
        self.__dict__.setdefault("refused", []).append((int(iteration), int(learner), float(norm), float(median)))

    @property
    def refused_uploads(self) -> list[tuple[int, int, float, float]]:
        """``(iteration, learner, norm, median of the others)`` of every refused upload (:meth:`refuse`)."""
        return list(self.__dict__.get("refused", []))

    def record(self, uploaded: np.ndarray, timesteps: int, mean_return: float = float("nan"),
               upload_nbytes: int | None = None) -> None:
        """Append one iteration: ``uploaded`` is the boolean mask ``(M,)`` of learners that uploaded, each upload
        ``upload_nbytes`` bytes as encoded (default: float32, 4 bytes per parameter)."""
        uploaded = np.asarray(uploaded, dtype=bool)
        if uploaded.shape != (self.n_learners,):
            raise ValueError(f"uploaded has shape {uploaded.shape}, expected ({self.n_learners},)")
        nbytes = FLOAT32_BYTES * self.n_params if upload_nbytes is None else int(upload_nbytes)
        # the running byte count (a ledger of an earlier release counted float32 uploads only)
        self._bytes = self.bytes_uploaded + int(uploaded.sum()) * nbytes
        self._upload_nbytes = nbytes
        self._uploads.append(uploaded.copy())
        self.timesteps.append(int(timesteps))
        self.mean_returns.append(float(mean_return))
        self._per_learner += uploaded
        self._cumulative.append(int(self._per_learner.sum()))
        self._silent = 0 if uploaded.any() else self._silent + 1
        self._staleness = np.where(uploaded, 0, self._staleness + 1)

    @property
    def n_iterations(self) -> int:
        return len(self._uploads)

    @property
    def iterations(self) -> int:
        """The same as :attr:`n_iterations` (the name ``repr`` shows)."""
        return self.n_iterations

    @property
    def uploads(self) -> np.ndarray:
        """Boolean array ``(iterations, M)``: entry ``[k, m]`` is whether learner m uploaded at iteration k+1."""
        if not self._uploads:
            return np.zeros((0, self.n_learners), dtype=bool)
        return np.stack(self._uploads)

    def uploads_at(self, iteration: int) -> np.ndarray:
        """The mask ``(M,)`` of iteration k (1-based)."""
        return self._uploads[iteration - 1].copy()

    @property
    def uploads_per_iteration(self) -> np.ndarray:
        return self.uploads.sum(axis=1)

    @property
    def total_uploads(self) -> int:
        return int(self._per_learner.sum())

    @property
    def uploads_per_learner(self) -> np.ndarray:
        return self._per_learner.copy()

    @property
    def upload_fraction(self) -> float:
        """Uploads over the M uploads per iteration that plain distributed PG makes (1.0 for DistPG)."""
        return self.total_uploads / max(1, self.n_iterations * self.n_learners)

    @property
    def bytes_per_upload(self) -> int:
        """Bytes of one upload as the last iteration encoded it (float32: 4 per parameter)."""
        return int(self.__dict__.get("_upload_nbytes", FLOAT32_BYTES * self.n_params))

    @property
    def bytes_uploaded(self) -> int:
        """Bytes of every upload so far, as encoded (the learners' uplink payloads; reports not included)."""
        return int(self.__dict__.get("_bytes", self.total_uploads * FLOAT32_BYTES * self.n_params))

    @property
    def broadcasts(self) -> int:
        """Broadcasts of θ^k by the controller: one per iteration."""
        return self.n_iterations

    @property
    def staleness(self) -> np.ndarray:
        """``(M,)`` iterations since each learner's last upload (0: it uploaded at the last iteration); the age of
        the gradient the controller holds for it."""
        return self._staleness.copy()

    def iterations_since_any_upload(self) -> int:
        """Number of most recent iterations in which no learner uploaded."""
        return self._silent

    def csv_rows(self, start: int = 0) -> Iterator[tuple[int, int, float, int, int]]:
        """Rows of ``communication.csv`` (:data:`CSV_FIELDS`) for iterations ``start + 1, ...``."""
        for k in range(start, self.n_iterations):
            yield (k + 1, self.timesteps[k], self.mean_returns[k], int(self._uploads[k].sum()),
                   self._cumulative[k])

    def write_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the whole ledger as ``communication.csv`` (header and one row per iteration)."""
        with open(path, "w", newline="") as file:
            writer = csv.writer(file)
            writer.writerow(CSV_FIELDS)
            writer.writerows(self.csv_rows())

    def __repr__(self) -> str:
        return (
            f"CommunicationLedger(iterations={self.n_iterations}, learners={self.n_learners}, "
            f"total_uploads={self.total_uploads}, upload_fraction={self.upload_fraction:.3f})"
        )

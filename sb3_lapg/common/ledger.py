"""The communication ledger: who uploaded at each iteration, and what that cost."""

from __future__ import annotations

import numpy as np

FLOAT32_BYTES = 4


class CommunicationLedger:
    """Per-iteration record of the learner-to-controller uploads and controller broadcasts.

    The controller broadcasts θ^k once per iteration; an upload is one learner's innovation δ∇_m^k, a float32
    vector of ``n_params`` entries. Persisted with the model (``save``/``load``), so a resumed run keeps counting.

    :param n_learners: M.
    :param n_params: size of θ (the policy parameters the gradients live in).
    """

    def __init__(self, n_learners: int, n_params: int) -> None:
        self.n_learners = n_learners
        self.n_params = n_params
        self._uploads: list[np.ndarray] = []
        self.timesteps: list[int] = []
        self.mean_returns: list[float] = []

    def record(self, uploaded: np.ndarray, timesteps: int, mean_return: float = float("nan")) -> None:
        """Append one iteration: ``uploaded`` is the boolean mask ``(M,)`` of learners that uploaded."""
        uploaded = np.asarray(uploaded, dtype=bool)
        if uploaded.shape != (self.n_learners,):
            raise ValueError(f"uploaded has shape {uploaded.shape}, expected ({self.n_learners},)")
        self._uploads.append(uploaded.copy())
        self.timesteps.append(int(timesteps))
        self.mean_returns.append(float(mean_return))

    @property
    def n_iterations(self) -> int:
        return len(self._uploads)

    @property
    def uploads(self) -> np.ndarray:
        """Boolean array ``(iterations, M)``: entry ``[k, m]`` is whether learner m uploaded at iteration k+1."""
        if not self._uploads:
            return np.zeros((0, self.n_learners), dtype=bool)
        return np.stack(self._uploads)

    @property
    def uploads_per_iteration(self) -> np.ndarray:
        return self.uploads.sum(axis=1)

    @property
    def total_uploads(self) -> int:
        return int(self.uploads.sum())

    @property
    def uploads_per_learner(self) -> np.ndarray:
        return self.uploads.sum(axis=0)

    @property
    def upload_fraction(self) -> float:
        """Uploads over the M uploads per iteration that plain distributed PG makes (1.0 for DistPG)."""
        return self.total_uploads / max(1, self.n_iterations * self.n_learners)

    @property
    def bytes_per_upload(self) -> int:
        return FLOAT32_BYTES * self.n_params

    @property
    def bytes_uploaded(self) -> int:
        return self.total_uploads * self.bytes_per_upload

    @property
    def broadcasts(self) -> int:
        """Broadcasts of θ^k by the controller: one per iteration."""
        return self.n_iterations

    @property
    def bytes_broadcast(self) -> int:
        return self.broadcasts * self.bytes_per_upload

    def iterations_since_any_upload(self) -> int:
        """Number of most recent iterations in which no learner uploaded."""
        count = 0
        for row in reversed(self._uploads):
            if row.any():
                break
            count += 1
        return count

    def summary(self) -> dict[str, float]:
        return {
            "iterations": self.n_iterations,
            "total_uploads": self.total_uploads,
            "upload_fraction": self.upload_fraction,
            "bytes_uploaded": self.bytes_uploaded,
            "broadcasts": self.broadcasts,
        }

    def __repr__(self) -> str:
        return (
            f"CommunicationLedger(iterations={self.n_iterations}, learners={self.n_learners}, "
            f"total_uploads={self.total_uploads}, upload_fraction={self.upload_fraction:.3f})"
        )

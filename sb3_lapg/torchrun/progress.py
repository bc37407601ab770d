"""The controller's progress bar (``--progress``): the run's iterations, drawn as SB3's ``progress_bar=True`` draws
timesteps (tqdm's rich bar). Only the controller draws it; the learners print nothing of it."""

from __future__ import annotations

import warnings
from typing import Any

#: SB3's message when tqdm or rich is missing (``ProgressBarCallback``), so that every entry point says the same
MISSING = ("--progress needs tqdm and rich: pip install tqdm rich (both come with stable-baselines3[extra] and "
           "sb3-lapg[extra])")


def rich_tqdm() -> Any:
    """``tqdm.rich.tqdm``, the class SB3's progress bar uses; :class:`ImportError` (one line) if tqdm or rich is
    missing, raised before the run starts."""
    try:
        from tqdm import TqdmExperimentalWarning
        from tqdm.rich import tqdm
    except ImportError:
        raise ImportError(MISSING) from None
    warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)  # as SB3 does
    return tqdm


class IterationBar:
    """A bar of ``total`` iterations that starts at ``done`` (a resumed run starts at its checkpoint's count).

    :param total: K, the run's iterations.
    :param done: iterations done already.
    """

    def __init__(self, total: int, done: int) -> None:
        self.bar = rich_tqdm()(total=total, initial=done, unit="it")
        self.closed = False

    @property
    def count(self) -> int:
        """The iterations the bar shows as done."""
        return int(self.bar.n)

    def update(self) -> None:
        """One more iteration done."""
        self.bar.update(1)

    def close(self) -> None:
        """Draw the final count and release the terminal (once)."""
        if not self.closed:
            self.closed = True
            self.bar.refresh()
            self.bar.close()


__all__ = ["MISSING", "IterationBar", "rich_tqdm"]

"""torchrun's ``--progress``: one bar on the controller (tqdm's rich bar, as SB3's ``progress_bar=True``) whose
final count is the iterations the run made, starting at the checkpoint's count on a resume; off by default."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from tqdm.rich import tqdm

from sb3_lapg.torchrun import progress
from sb3_lapg.torchrun.cli import main, make_parser
from sb3_lapg.torchrun.runlog import TRAFFIC_CSV, read_rows

M, N_STEPS, ITERATIONS = 2, 32, 4
# short fixed rollouts cut CartPole episodes: the sampling warnings are expected here
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


class SpyBar(tqdm):
    """The real rich bar, recording what it was created with and what it showed when closed."""

    made: list[SpyBar] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.initial_count, self.final_count = self.n, None
        SpyBar.made.append(self)

    def close(self) -> None:
        if self.final_count is None:
            self.final_count = self.n
        super().close()


@pytest.fixture
def spy(monkeypatch: pytest.MonkeyPatch) -> type[SpyBar]:
    SpyBar.made = []
    monkeypatch.setattr(progress, "rich_tqdm", lambda: SpyBar)
    return SpyBar


def args(logdir: Path, *extra: str, budget: int = M * N_STEPS * ITERATIONS) -> list[str]:
    return ["--simulate", "--algo", "lapg", "--env", "CartPole-v1", "--n-timesteps", str(budget), "--n-learners",
            str(M), "-f", str(logdir), "--hp", f"n_steps={N_STEPS}", "n_episodes=null", "--checkpoint-freq", "2",
            *extra]


def test_the_bar_counts_the_iterations_run(tmp_path: Path, spy: type[SpyBar]) -> None:
    assert main(args(tmp_path / "run", "--progress")) == 0
    assert len(spy.made) == 1  # the controller's; the learners (threads here, ranks 1..M in a real run) make none
    bar = spy.made[0]
    rows = read_rows(str(tmp_path / "run" / TRAFFIC_CSV))
    assert len(rows) == ITERATIONS
    assert (bar.total, bar.initial_count, bar.final_count) == (ITERATIONS, 0, ITERATIONS)


def test_a_resumed_run_starts_at_the_checkpoint(tmp_path: Path, spy: type[SpyBar]) -> None:
    """The first run (half the budget) checkpoints at its end; the resumed one's bar starts there."""
    half = M * N_STEPS * ITERATIONS // 2
    assert main(args(tmp_path, "--progress", budget=half)) == 0
    # same fingerprint, a larger budget is not a new run: n_timesteps is not part of it
    assert main(args(tmp_path, "--progress", "--resume")) == 0
    first, resumed = spy.made
    assert (first.total, first.initial_count, first.final_count) == (ITERATIONS // 2, 0, ITERATIONS // 2)
    assert (resumed.total, resumed.initial_count, resumed.final_count) == (ITERATIONS, ITERATIONS // 2, ITERATIONS)
    assert len(read_rows(str(tmp_path / TRAFFIC_CSV))) == ITERATIONS


def test_off_by_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse() -> None:
        raise AssertionError("a bar was made without --progress")

    monkeypatch.setattr(progress, "rich_tqdm", refuse)
    assert make_parser().parse_args(["--algo", "lapg", "--env", "CartPole-v1"]).progress is False
    assert main(args(tmp_path)) == 0


def test_progress_bar_is_an_alias(tmp_path: Path, spy: type[SpyBar]) -> None:
    assert make_parser().parse_args(["--algo", "lapg", "--env", "CartPole-v1", "--progress-bar"]).progress is True


def test_missing_tqdm_or_rich_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    def missing() -> None:
        raise ImportError(progress.MISSING)

    monkeypatch.setattr(progress, "rich_tqdm", missing)
    assert main(args(tmp_path / "run", "--progress")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--progress needs tqdm and rich" in err, err
    assert not (tmp_path / "run").exists()  # refused before the run started

"""Read the per-iteration CSVs of a log folder and summarise them (final return, uploads, upload ratio).

Layout written by ``sb3-lapg train``/``compare``: ``<log folder>/<entry>/<algo>-<estimator>/seed<k>/communication.csv``
with the columns of :data:`sb3_lapg.callbacks.CSV_FIELDS`.
"""

from __future__ import annotations

import csv
import glob
import math
import os
import re
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from sb3_lapg.callbacks import CSV_FIELDS

CSV_NAME = "communication.csv"
#: optional file of a log folder: ``entry,random_return`` rows (the uniform-random policy's return per set-up)
RANDOM_RETURNS = "random_returns.csv"
_RUN_DIR = re.compile(r"^(?P<algo>[a-z0-9_]+)-(?P<estimator>[a-z0-9_]+)$")
_SEED_DIR = re.compile(r"^seed(?P<seed>\d+)$")
#: algorithm display names and order
ALGO_NAMES = {"distpg": "PG (DistPG)", "lapg": "LAPG"}


@dataclass
class RunData:
    """One run's per-iteration record.

    :param entry: the config entry (set-up) name, as its folder is named.
    :param algo: ``"lapg"`` or ``"distpg"``.
    :param estimator: ``"gpomdp"`` or ``"reinforce"``.
    :param seed: the seed.
    :param returns: ``(K,)`` mean over learners of the mean episode return (of the learners' scaled rewards).
    :param uploads: ``(K,)`` uploads per iteration.
    :param cumulative: ``(K,)`` cumulative uploads.
    :param timesteps: ``(K,)`` environment steps so far.
    """

    entry: str
    algo: str
    estimator: str
    seed: int
    returns: np.ndarray
    uploads: np.ndarray
    cumulative: np.ndarray
    timesteps: np.ndarray

    @property
    def n_iterations(self) -> int:
        return len(self.returns)


def read_run_csv(path: str, entry: str, algo: str, estimator: str, seed: int) -> RunData:
    """Parse one ``communication.csv``; ``ValueError`` naming the file when it is not one."""
    with open(path, newline="") as file:
        reader = csv.DictReader(file)
        if reader.fieldnames is None or tuple(reader.fieldnames) != CSV_FIELDS:
            raise ValueError(f"{path}: expected the columns {list(CSV_FIELDS)}, got {reader.fieldnames}")
        rows = list(reader)
    def column(name: str, kind: type) -> np.ndarray:
        return np.array([kind(float(r[name])) for r in rows], dtype=float if kind is float else np.int64)
    return RunData(entry, algo, estimator, seed, column("mean_return", float), column("uploads", int),
                   column("cumulative_uploads", int), column("timesteps", int))


def find_runs(log_folder: str, entries: list[str] | None = None) -> list[RunData]:
    """Every run under ``log_folder`` (optionally only the given entries), sorted by entry, algo, estimator, seed."""
    if not os.path.isdir(log_folder):
        raise FileNotFoundError(f"log folder {log_folder!r} does not exist")
    runs = []
    for path in glob.glob(os.path.join(log_folder, "*", "*", "seed*", CSV_NAME)):
        seed_dir = os.path.dirname(path)
        run_dir = os.path.dirname(seed_dir)
        entry = os.path.basename(os.path.dirname(run_dir))
        name, seed = _RUN_DIR.match(os.path.basename(run_dir)), _SEED_DIR.match(os.path.basename(seed_dir))
        if name is None or seed is None or (entries and entry not in entries):
            continue
        run = read_run_csv(path, entry, name["algo"], name["estimator"], int(seed["seed"]))
        if run.n_iterations:
            runs.append(run)
    return sorted(runs, key=lambda r: (r.entry, r.estimator, r.algo, r.seed))


def read_random_returns(path: str) -> dict[str, float]:
    """``{entry: return of the uniform-random policy}`` from :data:`RANDOM_RETURNS` (empty if there is none)."""
    if not os.path.exists(path):
        return {}
    with open(path, newline="") as file:
        return {row["entry"]: float(row["random_return"]) for row in csv.DictReader(file)}


GroupKey = tuple[str, str, str]  # (entry, algo, estimator)


def group_runs(runs: list[RunData]) -> dict[GroupKey, list[RunData]]:
    groups: dict[GroupKey, list[RunData]] = defaultdict(list)
    for run in runs:
        groups[(run.entry, run.algo, run.estimator)].append(run)
    return dict(groups)


def stack(runs: list[RunData], field: str) -> np.ndarray:
    """``(seeds, K)`` of a field, truncated to the shortest run."""
    length = min(r.n_iterations for r in runs)
    return np.stack([getattr(r, field)[:length] for r in runs]).astype(float)


def smooth(curve: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first values average what exists so far)."""
    if window <= 1:
        return curve.copy()
    cumsum = np.cumsum(np.insert(curve, 0, 0.0))
    out = np.empty_like(curve, dtype=float)
    for k in range(len(curve)):
        lo = max(0, k + 1 - window)
        out[k] = (cumsum[k + 1] - cumsum[lo]) / (k + 1 - lo)
    return out


@dataclass
class Summary:
    """One (entry, algo, estimator) row of the report."""

    entry: str
    algo: str
    estimator: str
    n_seeds: int
    iterations: int
    initial_mean: float
    final_mean: float
    final_std: float
    uploads_mean: float
    uploads_std: float
    upload_fraction: float
    ratio: float = math.nan
    iters_to_target: float = math.nan
    uploads_to_target: float = math.nan


def summarize(runs: list[RunData], last: int = 10, target_fraction: float = 0.9, window: int = 10) -> list[Summary]:
    """Per (entry, algo, estimator): final return (mean over the last ``last`` iterations of each seed, then mean ±
    std over seeds), total uploads, upload fraction, the upload ratio against DistPG with the same estimator, and
    the iterations/uploads until the seed-mean return (trailing ``window`` average) first reaches
    ``initial + target_fraction · (final − initial)`` of DistPG (initial = DistPG's first ``last`` iterations;
    only where DistPG clearly improved: by more than twice its final std over seeds and 5 % of ``|initial|``)."""
    groups = group_runs(runs)
    rows = []
    for (entry, algo, estimator), members in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][2], kv[0][1])):
        returns, cumulative = stack(members, "returns"), stack(members, "cumulative")
        k = returns.shape[1]
        final = returns[:, -min(last, k):].mean(axis=1)
        total = cumulative[:, -1]
        n_learners = max(1, round(float(stack(members, "uploads")[:, 0].mean())))  # everyone uploads at k = 1
        rows.append(Summary(entry, algo, estimator, len(members), k, float(returns[:, :last].mean()),
                            float(final.mean()), float(final.std()), float(total.mean()), float(total.std()),
                            float(total.mean() / (k * n_learners))))
    by_key = {(r.entry, r.algo, r.estimator): r for r in rows}
    for row in rows:
        base = by_key.get((row.entry, "distpg", row.estimator))
        if base is None:
            continue
        row.ratio = row.uploads_mean / base.uploads_mean if base.uploads_mean else math.nan
        improvement = base.final_mean - base.initial_mean
        if improvement > max(2 * base.final_std, 0.05 * abs(base.initial_mean)):  # PG clearly learned
            target = base.initial_mean + target_fraction * (base.final_mean - base.initial_mean)
            members = groups[(row.entry, row.algo, row.estimator)]
            curve = smooth(stack(members, "returns").mean(axis=0), window)
            hit = np.flatnonzero(curve >= target)
            if hit.size:
                row.iters_to_target = float(hit[0] + 1)
                row.uploads_to_target = float(stack(members, "cumulative").mean(axis=0)[hit[0]])
    return rows


def _fmt(value: float, digits: int = 1) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(rows: list[Summary], target: float = 0.9) -> str:
    """The report as a Markdown table (``target``: the fraction named in the last two column headers)."""
    pct = f"{100 * target:g} %"
    header = ("| set-up | estimator | algorithm | seeds | iterations | initial return | final return (mean ± std) | "
              f"total uploads (mean ± std) | uploads / (K·M) | uploads LAPG / PG | iterations to {pct} | "
              f"uploads to {pct} |")
    lines = [header, "|" + "---|" * 4 + "---:|" * 8]
    for r in rows:
        lines.append(
            f"| {r.entry} | {r.estimator} | {ALGO_NAMES.get(r.algo, r.algo)} | {r.n_seeds} | {r.iterations} | "
            f"{_fmt(r.initial_mean, 2)} | {_fmt(r.final_mean, 2)} ± {_fmt(r.final_std, 2)} | "
            f"{_fmt(r.uploads_mean, 0)} ± {_fmt(r.uploads_std, 0)} | {_fmt(r.upload_fraction, 3)} | "
            f"{_fmt(r.ratio, 3)} | {_fmt(r.iters_to_target, 0)} | {_fmt(r.uploads_to_target, 0)} |"
        )
    return "\n".join(lines) + "\n"


__all__ = ["RunData", "Summary", "find_runs", "group_runs", "markdown_table", "read_run_csv", "smooth", "summarize"]

"""Read the per-iteration CSVs of a log folder and summarise them (final return, uploads, upload ratio).

Layout written by ``sb3-lapg train``/``compare``: ``<log folder>/<entry>/<algo>-<estimator>/seed<k>/communication.csv``
with the columns of :data:`sb3_lapg.callbacks.CSV_FIELDS`, and the run's ``config.yml`` beside it (read for the
reward scales: a return of scaled rewards is labelled "scaled return").

"Initial" and "final" returns are the means over the first and the last ``w`` iterations, ``w = min(last, K // 2)``
for K iterations, so the two windows never overlap; with one iteration there is no initial return (n/a).
"""

from __future__ import annotations

import csv
import glob
import io
import math
import os
import re
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import yaml

from sb3_lapg.callbacks import CSV_FIELDS
from sb3_lapg.fileio import atomic_write

CSV_NAME = "communication.csv"
#: written beside :data:`CSV_NAME` by ``sb3-lapg train``: the trigger's two sides per iteration and learner
TRIGGER_NAME = "trigger.csv"
#: the run's record written beside :data:`CSV_NAME` by ``sb3-lapg train``
CONFIG_NAME = "config.yml"
#: columns of :func:`write_curves_csv`
CURVE_FIELDS = ("entry", "algo", "estimator", "seeds", "iteration", "timesteps_mean", "uploads_mean", "uploads_std",
                "return_mean", "return_std", "smoothed_return_mean", "smoothed_return_std", "return_is_scaled")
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
    :param scaled: the learners' rewards were scaled (reward scales or coefficients c_m other than 1), so
        ``returns`` are returns of scaled rewards.
    :param source: what wrote it (:data:`sb3_lapg.results.SOURCES`).
    :param bytes_up: ``(K,)`` cumulative bytes the learners sent (torchrun's ``traffic.csv``); None: unknown.
    :param wall_s: ``(K,)`` seconds since the start; None: unknown.
    :param masks: ``(K, M)`` bool, learner m uploaded at iteration k; None: unknown.
    :param innovation_sq: ``(K, M)`` ‖δ∇_m^k‖², the trigger's left-hand side (NaN: not reported); None: unknown.
    :param threshold: ``(K, M)`` the trigger's right-hand side; None: unknown.
    """

    entry: str
    algo: str
    estimator: str
    seed: int
    returns: np.ndarray
    uploads: np.ndarray
    cumulative: np.ndarray
    timesteps: np.ndarray
    scaled: bool = False
    source: str = "sb3-lapg"
    bytes_up: np.ndarray | None = None
    wall_s: np.ndarray | None = None
    masks: np.ndarray | None = None
    innovation_sq: np.ndarray | None = None
    threshold: np.ndarray | None = None

    @property
    def n_iterations(self) -> int:
        return len(self.returns)


class RunFileError(ValueError):
    """A ``communication.csv`` (or ``config.yml``, ``random_returns.csv``) that cannot be read; names the file."""


def read_run_csv(path: str, entry: str, algo: str, estimator: str, seed: int, scaled: bool = False) -> RunData:
    """Parse one ``communication.csv``; :class:`RunFileError` naming the file (and the line) when it is not one."""
    try:
        with open(path, newline="", encoding="utf-8") as file:
            reader = csv.DictReader(file)
            if reader.fieldnames is None or tuple(reader.fieldnames) != CSV_FIELDS:
                raise RunFileError(f"{path}: expected the columns {list(CSV_FIELDS)}, got {reader.fieldnames}")
            columns: dict[str, list[float]] = {name: [] for name in CSV_FIELDS}
            for row in reader:
                for name in CSV_FIELDS:
                    columns[name].append(_number(row.get(name), path, reader.line_num, name))
    except UnicodeDecodeError:
        raise RunFileError(f"{path}: not a text CSV file (not UTF-8)") from None
    except csv.Error as error:
        raise RunFileError(f"{path}: malformed CSV: {error}") from None

    def integers(name: str) -> np.ndarray:
        values = np.array(columns[name], dtype=float)
        if not np.all(np.isfinite(values) & (values == np.round(values))):
            raise RunFileError(f"{path}: column {name!r} must hold whole numbers")
        return values.astype(np.int64)

    return RunData(entry, algo, estimator, seed, np.array(columns["mean_return"], dtype=float), integers("uploads"),
                   integers("cumulative_uploads"), integers("timesteps"), scaled)


def _number(text: str | None, path: str, line: int, name: str) -> float:
    if text is None:
        raise RunFileError(f"{path}:{line}: the row has no {name!r} value")
    try:
        return float(text)
    except ValueError:
        raise RunFileError(f"{path}:{line}: {name} {text[:40]!r} is not a number") from None


def reward_scales(config: dict) -> list[float]:
    """The learners' reward scales or coefficients c_m recorded in a run's ``config.yml`` (empty: none)."""
    entry = config.get("entry_as_read") if isinstance(config, dict) else None
    if not isinstance(entry, dict):
        return []
    scales: list[float] = []
    wrappers = entry.get("vec_env_wrapper")
    for wrapper in wrappers if isinstance(wrappers, list) else [wrappers]:
        if isinstance(wrapper, dict):
            for name, kwargs in wrapper.items():
                if str(name).endswith("learner_reward_scales") and isinstance(kwargs, dict):
                    scales += list(kwargs.get("reward_scales") or [])
    env_kwargs = entry.get("env_kwargs")
    if isinstance(env_kwargs, dict):
        scales += list(env_kwargs.get("reward_coefs") or [])
    return [float(c) for c in scales if isinstance(c, (int, float)) and not isinstance(c, bool)]


def read_scaled(path: str) -> bool:
    """Whether the run whose ``config.yml`` is ``path`` scaled its learners' rewards (False if there is none)."""
    if not os.path.exists(path):
        return False
    try:
        with open(path, encoding="utf-8") as file:
            config = yaml.safe_load(file)
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise RunFileError(f"{path}: not a readable run config: {' '.join(str(error).split())[:200]}") from None
    return any(c != 1.0 for c in reward_scales(config or {}))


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
        scaled = read_scaled(os.path.join(seed_dir, CONFIG_NAME))
        run = read_run_csv(path, entry, name["algo"], name["estimator"], int(seed["seed"]), scaled)
        if run.n_iterations:
            runs.append(run)
    return sorted(runs, key=lambda r: (r.entry, r.estimator, r.algo, r.seed))


def read_random_returns(path: str) -> dict[str, float]:
    """``{entry: return of the uniform-random policy}`` from :data:`RANDOM_RETURNS` (empty if there is none)."""
    if not os.path.exists(path):
        return {}
    try:
        with open(path, newline="", encoding="utf-8") as file:
            reader = csv.DictReader(file)
            return {str(row["entry"]): _number(row.get("random_return"), path, reader.line_num, "random_return")
                    for row in reader}
    except (KeyError, UnicodeDecodeError, csv.Error):
        raise RunFileError(f"{path}: expected the columns ['entry', 'random_return']") from None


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
    scaled: bool = False
    ratio: float = math.nan
    iters_to_target: float = math.nan
    uploads_to_target: float = math.nan


def windows(n_iterations: int, last: int) -> int:
    """Iterations in each of the initial and final windows: ``min(last, K // 2)`` (1 when K = 1, then the initial
    return is n/a), so the two never overlap."""
    return max(1, min(last, n_iterations // 2))


def summarize(runs: list[RunData], last: int = 10, target_fraction: float = 0.9, window: int = 10) -> list[Summary]:
    """Per (entry, algo, estimator): final return (mean over the last ``w`` iterations of each seed, then mean ±
    std over seeds; ``w`` = :func:`windows`; initial: the first ``w``), total uploads, upload fraction, the upload
    ratio against DistPG with the same estimator, and the iterations/uploads until the seed-mean return (trailing
    ``window`` average) first reaches ``initial + target_fraction · (final − initial)`` of DistPG (only where
    DistPG clearly improved: by more than twice its final std over seeds and 5 % of ``|initial|``)."""
    groups = group_runs(runs)
    rows = []
    for (entry, algo, estimator), members in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][2], kv[0][1])):
        returns, cumulative = stack(members, "returns"), stack(members, "cumulative")
        k = returns.shape[1]
        w = windows(k, last)
        final = returns[:, -w:].mean(axis=1)
        initial = float(returns[:, :w].mean()) if k >= 2 else math.nan
        total = cumulative[:, -1]
        first = float(stack(members, "uploads")[:, 0].mean())  # everyone uploads at k = 1 (NaN: not known)
        n_learners = max(1, round(first)) if math.isfinite(first) else 1
        rows.append(Summary(entry, algo, estimator, len(members), k, initial, float(final.mean()),
                            float(final.std()), float(total.mean()), float(total.std()),
                            float(total.mean() / (k * n_learners)), scaled=all(r.scaled for r in members)))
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


def _fmt(value: float, digits: int = 1, missing: str = "—") -> str:
    return missing if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _mean_std(mean: float, std: float, n_seeds: int, digits: int) -> str:
    """``mean ± std`` over seeds; the mean alone for one seed (a std of one value says nothing), "—" if unknown."""
    if not math.isfinite(mean):
        return "—"
    return _fmt(mean, digits) if n_seeds == 1 else f"{_fmt(mean, digits)} ± {_fmt(std, digits)}"


def markdown_table(rows: list[Summary], target: float = 0.9) -> str:
    """The report as a Markdown table (``target``: the fraction named in the last two column headers).

    Returns of scaled rewards are labelled: the headers say "scaled return" when every row's are, otherwise such
    rows are marked † with a note under the table."""
    pct = f"{100 * target:g} %"
    all_scaled = bool(rows) and all(r.scaled for r in rows)
    ret = "scaled return" if all_scaled else "return"
    header = (f"| set-up | estimator | algorithm | seeds | iterations | initial {ret} | final {ret} (mean ± std) | "
              f"total uploads (mean ± std) | uploads / (K·M) | uploads LAPG / PG | iterations to {pct} | "
              f"uploads to {pct} |")
    lines = [header, "|" + "---|" * 4 + "---:|" * 8]
    for r in rows:
        mark = " †" if r.scaled and not all_scaled else ""
        lines.append(
            f"| {r.entry}{mark} | {r.estimator} | {ALGO_NAMES.get(r.algo, r.algo)} | {r.n_seeds} | {r.iterations} | "
            f"{_fmt(r.initial_mean, 2, 'n/a')} | {_mean_std(r.final_mean, r.final_std, r.n_seeds, 2)} | "
            f"{_mean_std(r.uploads_mean, r.uploads_std, r.n_seeds, 0)} | {_fmt(r.upload_fraction, 3)} | "
            f"{_fmt(r.ratio, 3)} | {_fmt(r.iters_to_target, 0)} | {_fmt(r.uploads_to_target, 0)} |"
        )
    if any(r.scaled for r in rows) and not all_scaled:
        lines.append("")
        lines.append("† returns of the learners' scaled rewards (reward scales c_m ≠ 1), averaged over learners.")
    return "\n".join(lines) + "\n"


@dataclass
class Curve:
    """One (entry, algo, estimator)'s seed-mean curves, per iteration k = 1..K.

    :param returns: ``(2, K)``: mean and std over seeds of the return.
    :param smoothed: ``(2, K)``: the same of each seed's trailing ``window`` average.
    :param uploads: ``(2, K)``: mean and std over seeds of the cumulative uploads (the x axis "vs uploads").
    :param timesteps: ``(K,)``: mean environment steps so far.
    """

    entry: str
    algo: str
    estimator: str
    n_seeds: int
    returns: np.ndarray
    smoothed: np.ndarray
    uploads: np.ndarray
    timesteps: np.ndarray
    scaled: bool


def curves(runs: list[RunData], window: int = 10) -> list[Curve]:
    """The mean ± std curves of every (entry, algo, estimator), truncated to its shortest seed."""
    result = []
    for (entry, algo, estimator), members in sorted(group_runs(runs).items()):
        returns, cumulative = stack(members, "returns"), stack(members, "cumulative")
        smoothed = np.stack([smooth(r, window) for r in returns])
        result.append(Curve(entry, algo, estimator, len(members), np.stack([returns.mean(0), returns.std(0)]),
                            np.stack([smoothed.mean(0), smoothed.std(0)]),
                            np.stack([cumulative.mean(0), cumulative.std(0)]), stack(members, "timesteps").mean(0),
                            all(r.scaled for r in members)))
    return result


def write_curves_csv(path: str, runs: list[RunData], window: int = 10) -> str:
    """Write :func:`curves` to ``path`` (columns :data:`CURVE_FIELDS`, one row per group and iteration)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CURVE_FIELDS)
    for c in curves(runs, window):
        for k in range(c.returns.shape[1]):
            values = (c.timesteps[k], c.uploads[0, k], c.uploads[1, k], c.returns[0, k], c.returns[1, k],
                      c.smoothed[0, k], c.smoothed[1, k])
            writer.writerow((c.entry, c.algo, c.estimator, c.n_seeds, k + 1, *(f"{v:.10g}" for v in values),
                             int(c.scaled)))
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    return atomic_write(path, lambda file: file.write(buffer.getvalue().encode("utf-8")))


__all__ = ["Curve", "RunData", "RunFileError", "Summary", "curves", "find_runs", "group_runs", "markdown_table",
           "read_run_csv", "reward_scales", "smooth", "summarize", "windows", "write_curves_csv"]

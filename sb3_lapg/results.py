"""One reader of training results for ``sb3-lapg report``, ``plot`` and ``compare``, whatever wrote them.

:func:`read_results` walks a folder (or reads one file) and returns one :class:`~sb3_lapg.report.RunData` per run
it recognises, from four sources:

``sb3-lapg``
    the runs of ``sb3-lapg train``/``compare``:
    ``<folder>/<entry>/<algo>-<estimator>/seed<k>/communication.csv`` with the run's ``config.yml`` and
    ``trigger.csv`` (upload masks, the trigger's two sides) beside it.
``communication-csv``
    any CSV written by :class:`~sb3_lapg.callbacks.CommunicationCallback` (columns
    :data:`~sb3_lapg.common.ledger.CSV_FIELDS`) elsewhere: the run is named after its folder (or the file, when it
    is not called ``communication.csv``).
``rl-zoo``
    an RL Zoo log folder ``<folder>/<algo>/<env>_<exp id>/``: its ``communication.csv`` when the algorithm is
    LAPG/DistPG (the shim writes one), else the ``evaluations.npz`` of SB3's ``EvalCallback`` (one point per
    evaluation), else the ``*.monitor.csv`` of SB3's ``Monitor`` (one point per episode). The seed comes from
    ``<env>/args.yml`` when it can be read, else the experiment id.
``torchrun``
    a run folder of ``python -m sb3_lapg.torchrun``: ``traffic.csv``, with the bytes really sent, the upload
    masks and the controller's wall-clock.

Runs without uploads (an SB3 algorithm's RL Zoo folder) have NaN uploads: the report shows "—" for them. Every
file is parsed as data (CSV, JSON, ``numpy.load(allow_pickle=False)``, YAML through ``yaml.SafeLoader``): nothing
read here is executed or unpickled.
"""

from __future__ import annotations

import csv
import json
import os
import re
from collections.abc import Iterable

import numpy as np
import yaml

from sb3_lapg.callbacks import TRIGGER_FIELDS
from sb3_lapg.common.ledger import CSV_FIELDS
from sb3_lapg.report import CONFIG_NAME, CSV_NAME, TRIGGER_NAME, RunData, RunFileError, read_run_csv, read_scaled

SOURCES = ("sb3-lapg", "communication-csv", "rl-zoo", "torchrun")
TRAFFIC_CSV = "traffic.csv"  # sb3_lapg.torchrun.runlog.TRAFFIC_CSV (not imported: the reader needs no torchrun)
EVALUATIONS = "evaluations.npz"
MONITOR_SUFFIX = "monitor.csv"
_RUN_DIR = re.compile(r"^(?P<algo>[a-z0-9_]+)-(?P<estimator>[a-z0-9_]+)$")
_SEED_DIR = re.compile(r"^seed(?P<seed>\d+)$")
_ZOO_DIR = re.compile(r"^(?P<env>.+)_(?P<exp>\d+)$")
#: folders never walked into: TensorBoard events, SB3 logger output, figures
_SKIP_DIRS = {"figures", "sb3", "pids", "__pycache__"}


def read_results(path: str, entries: Iterable[str] | None = None) -> list[RunData]:
    """Every run found under ``path`` (a folder, or one CSV / ``traffic.csv`` / ``evaluations.npz`` file).

    :param path: what to read.
    :param entries: keep only these entries (set-ups); None: all.
    :return: the runs, sorted by entry, estimator, algorithm and seed.
    """
    if not os.path.exists(path):
        raise FileNotFoundError(f"log folder {path!r} does not exist")
    wanted = set(entries) if entries else None
    found = [_read_file(path)] if os.path.isfile(path) else _walk(path)
    runs = [run for run in found if run is not None]
    runs = [r for r in runs if r.n_iterations and (wanted is None or r.entry in wanted)]
    return sorted(runs, key=lambda r: (r.entry, r.estimator, r.algo, r.seed, r.source))


def _walk(root: str) -> Iterable[RunData | None]:
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and not d.startswith((".", "sb3_resumed_at_")))
        names = set(files)
        zoo = _zoo_names(folder)
        if zoo is not None and (EVALUATIONS in names or CSV_NAME in names
                                or any(f.endswith(MONITOR_SUFFIX) for f in names)):
            yield read_zoo_folder(folder, *zoo)
            dirs[:] = []  # <env>/ holds RL Zoo's args.yml and config.yml
            continue
        if TRAFFIC_CSV in names:
            yield read_traffic_csv(os.path.join(folder, TRAFFIC_CSV), _relative(root, folder))
        for name in sorted(names):
            if name.endswith(".csv") and name != TRAFFIC_CSV and not name.endswith(MONITOR_SUFFIX):
                yield _read_csv(root, os.path.join(folder, name))


def _read_file(path: str) -> RunData | None:
    folder, name = os.path.split(os.path.abspath(path))
    if name == TRAFFIC_CSV:
        return read_traffic_csv(path, os.path.basename(folder))
    if name == EVALUATIONS:
        return read_zoo_folder(folder, *(_zoo_names(folder) or ("zoo", os.path.basename(folder), 0)))
    return _read_csv(os.path.dirname(folder), path, strict=True)


def _relative(root: str, folder: str) -> str:
    rel = os.path.relpath(folder, root)
    return os.path.basename(os.path.abspath(root)) if rel == "." else rel.replace(os.sep, "/")


def _zoo_names(folder: str) -> tuple[str, str, int] | None:
    """``(algo, env, exp id)`` when ``folder`` is ``<root>/.../<algo>/<env>_<exp id>`` (RL Zoo's layout)."""
    folder = os.path.abspath(folder)  # the run folder itself may be the root the user named
    match = _ZOO_DIR.match(os.path.basename(folder))
    if match is None:
        return None
    algo = os.path.basename(os.path.dirname(folder))
    if not re.fullmatch(r"[a-z0-9_]+", algo) or _SEED_DIR.match(os.path.basename(folder)):
        return None
    return algo, match["env"], int(match["exp"])


def _header(path: str) -> list[str] | None:
    try:
        with open(path, newline="", encoding="utf-8") as file:
            return next(csv.reader(file), None)
    except (UnicodeDecodeError, csv.Error):
        return None


def _read_csv(root: str, path: str, strict: bool = False) -> RunData | None:
    """A ``communication.csv`` of the package's layout, or any other CommunicationCallback CSV; None for another
    CSV (:class:`RunFileError` instead when ``strict``: the user named the file)."""
    header = _header(path)
    named = os.path.basename(path) == CSV_NAME  # meant to be one: read_run_csv says what is wrong with it
    if not named and (header is None or tuple(header) != CSV_FIELDS):
        if strict:
            raise RunFileError(f"{path}: not a CommunicationCallback CSV (columns {list(CSV_FIELDS)}) nor a "
                               f"torchrun {TRAFFIC_CSV}")
        return None
    seed_dir = os.path.dirname(path)
    run_dir = os.path.dirname(seed_dir)
    name, seed = _RUN_DIR.match(os.path.basename(run_dir)), _SEED_DIR.match(os.path.basename(seed_dir))
    if named and name is not None and seed is not None:
        entry = os.path.basename(os.path.dirname(run_dir))
        scaled = read_scaled(os.path.join(seed_dir, CONFIG_NAME))
        run = read_run_csv(path, entry, name["algo"], name["estimator"], int(seed["seed"]), scaled)
        return attach_trigger(run, os.path.join(seed_dir, TRIGGER_NAME))
    stem = os.path.splitext(os.path.basename(path))[0]
    entry = _relative(root, seed_dir) if stem == "communication" else stem
    run = read_run_csv(path, entry, "run", "-", 0)
    run.source = "communication-csv"
    return attach_trigger(run, os.path.join(seed_dir, TRIGGER_NAME)) if named else run


def attach_trigger(run: RunData, path: str) -> RunData:
    """Add the masks and the trigger's two sides from a ``trigger.csv`` (:data:`~sb3_lapg.callbacks.TRIGGER_FIELDS`)
    to ``run`` (its first ``K`` iterations; nothing when the file does not exist)."""
    if not os.path.exists(path):
        return run
    try:
        with open(path, newline="", encoding="utf-8") as file:
            reader = csv.DictReader(file)
            if tuple(reader.fieldnames or ()) != TRIGGER_FIELDS:
                raise RunFileError(f"{path}: expected the columns {list(TRIGGER_FIELDS)}, got {reader.fieldnames}")
            rows = [(int(r["iteration"]), int(r["learner"]), r["uploaded"] == "1", float(r["innovation_sq"]),
                     float(r["threshold"])) for r in reader]
    except (UnicodeDecodeError, csv.Error, TypeError, ValueError) as error:
        raise RunFileError(f"{path}: not a readable trigger CSV: {' '.join(str(error).split())[:200]}") from None
    k_max, n_learners = run.n_iterations, 1 + max((r[1] for r in rows), default=-1)
    if not rows or n_learners > 100_000 or min(r[1] for r in rows) < 0:
        return run
    masks = np.zeros((k_max, n_learners), dtype=bool)
    lhs, rhs = np.full((k_max, n_learners), np.nan), np.full((k_max, n_learners), np.nan)
    for k, m, uploaded, innovation_sq, threshold in rows:
        if 1 <= k <= k_max:
            masks[k - 1, m], lhs[k - 1, m], rhs[k - 1, m] = uploaded, innovation_sq, threshold
    run.masks, run.innovation_sq, run.threshold = masks, lhs, rhs
    return run


def read_traffic_csv(path: str, entry: str) -> RunData:
    """A torchrun run's ``traffic.csv``: returns, uploads, bytes up, the controller's wall-clock and the masks."""
    try:
        with open(path, newline="", encoding="utf-8") as file:
            rows = list(csv.DictReader(file))
    except (UnicodeDecodeError, csv.Error) as error:
        raise RunFileError(f"{path}: not a readable {TRAFFIC_CSV}: {error}") from None
    needed = ("iteration", "timesteps", "mean_return", "uploads", "upload_mask", "wall_s", "cumulative_uploads",
              "cumulative_bytes_up")
    complete = [row for row in rows if all(row.get(k) not in (None, "") for k in needed)]  # a crash's last row
    if rows and not complete:
        raise RunFileError(f"{path}: expected the columns {list(needed)}")

    def column(name: str, kind: type = float) -> np.ndarray:
        try:
            return np.array([kind(row[name]) for row in complete], dtype=float if kind is float else np.int64)
        except ValueError:
            raise RunFileError(f"{path}: column {name!r} holds a value that is not a number") from None

    masks = [row["upload_mask"] for row in complete]
    if masks and (len(set(map(len, masks))) != 1 or any(set(m) - {"0", "1"} for m in masks)):
        raise RunFileError(f"{path}: column 'upload_mask' must hold strings of 0 and 1 of one length")
    return RunData(entry, "torchrun", "-", 0, column("mean_return"), column("uploads", int),
                   column("cumulative_uploads", int), column("timesteps", int), source="torchrun",
                   bytes_up=column("cumulative_bytes_up"), wall_s=np.cumsum(column("wall_s")),
                   masks=np.array([[c == "1" for c in m] for m in masks], dtype=bool) if masks else None)


def read_zoo_folder(folder: str, algo: str, env: str, exp_id: int) -> RunData:
    """An RL Zoo run folder (see the module's docstring for what is read, in which order)."""
    seed = _zoo_seed(folder, env, exp_id)
    csv_path = os.path.join(folder, CSV_NAME)
    if os.path.exists(csv_path) and tuple(_header(csv_path) or ()) == CSV_FIELDS:
        run = attach_trigger(read_run_csv(csv_path, env, algo, "-", seed), os.path.join(folder, TRIGGER_NAME))
    elif os.path.exists(os.path.join(folder, EVALUATIONS)):
        timesteps, returns = _read_evaluations(os.path.join(folder, EVALUATIONS))
        run = _without_uploads(env, algo, seed, returns, timesteps)
    else:
        timesteps, returns, wall = _read_monitors(folder)
        run = _without_uploads(env, algo, seed, returns, timesteps)
        run.wall_s = wall
    run.source = "rl-zoo"
    return run


def _without_uploads(entry: str, algo: str, seed: int, returns: np.ndarray, timesteps: np.ndarray) -> RunData:
    nan = np.full(len(returns), np.nan)
    return RunData(entry, algo, "-", seed, returns, nan, nan.copy(), timesteps)


def _read_evaluations(path: str) -> tuple[np.ndarray, np.ndarray]:
    """SB3's ``EvalCallback`` file: ``timesteps`` (E,) and ``results`` (E, episodes): the mean per evaluation."""
    try:
        with np.load(path, allow_pickle=False) as data:
            timesteps, results = np.asarray(data["timesteps"]), np.asarray(data["results"], dtype=float)
    except (OSError, ValueError, KeyError) as error:
        raise RunFileError(f"{path}: not an EvalCallback evaluations.npz: {' '.join(str(error).split())[:200]}"
                           ) from None
    if results.ndim != 2 or timesteps.shape != results.shape[:1]:
        raise RunFileError(f"{path}: 'results' must be (evaluations, episodes) and 'timesteps' (evaluations,)")
    return timesteps.astype(np.int64), results.mean(axis=1)


def _read_monitors(folder: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every ``*.monitor.csv`` of ``folder`` merged by episode end time (as SB3's ``load_results``): the
    timesteps so far, the episode's return and the seconds since the first start."""
    episodes: list[tuple[float, float, float]] = []  # (absolute end time, return, length)
    starts = []
    for name in sorted(os.listdir(folder)):
        if not name.endswith(MONITOR_SUFFIX):
            continue
        path = os.path.join(folder, name)
        try:
            with open(path, encoding="utf-8") as file:
                first = file.readline()
                if not first.startswith("#"):
                    raise RunFileError(f"{path}: not an SB3 Monitor file (no '#{{...}}' first line)")
                t_start = float(json.loads(first[1:])["t_start"])
                starts.append(t_start)
                for row in csv.DictReader(file):
                    episodes.append((t_start + float(row["t"]), float(row["r"]), float(row["l"])))
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError, csv.Error) as error:
            if isinstance(error, RunFileError):
                raise
            raise RunFileError(f"{path}: not an SB3 Monitor file: {' '.join(str(error).split())[:200]}") from None
    episodes.sort()
    ends = np.array([e[0] for e in episodes])
    return (np.cumsum([e[2] for e in episodes]).astype(np.int64), np.array([e[1] for e in episodes]),
            ends - min(starts) if starts else ends)


class _ZooArgsLoader(yaml.SafeLoader):
    """RL Zoo writes ``args.yml`` with ``yaml.dump`` of an ``OrderedDict``: read that tag as a plain mapping (a
    list of pairs), and nothing else beyond safe YAML."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    pairs = loader.construct_sequence(node.value[0], deep=True) if isinstance(node, yaml.SequenceNode) else []
    return {str(pair[0]): pair[1] for pair in pairs if isinstance(pair, list) and len(pair) == 2}


_ZooArgsLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def _zoo_seed(folder: str, env: str, exp_id: int) -> int:
    path = os.path.join(folder, env, "args.yml")
    try:
        with open(path, encoding="utf-8") as file:
            args = yaml.load(file, Loader=_ZooArgsLoader)  # noqa: S506 - a SafeLoader with one more data tag
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return exp_id
    seed = args.get("seed") if isinstance(args, dict) else None
    return seed if isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0 else exp_id


__all__ = ["SOURCES", "attach_trigger", "read_results", "read_traffic_csv", "read_zoo_folder"]

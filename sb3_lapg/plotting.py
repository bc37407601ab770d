"""Figures in the style of the paper's Figs. 3–6: return vs iterations and return vs communication rounds, and
beside them the return vs environment steps, vs bytes and vs wall-clock (where the runs recorded them), the
learner × iteration upload raster, and the trigger's two sides over time.

Each set-up (config entry) gets one figure with a panel per x axis, one curve per (algorithm, estimator): the mean
over seeds with a band of ± one standard deviation. The communication panel puts each curve at the seed-mean
cumulative number of uploads after each iteration. Returns of scaled rewards (reward scales c_m ≠ 1) are labelled
"scaled return"; :func:`sb3_lapg.report.write_curves_csv` writes the same curves as numbers. matplotlib is an optional
dependency (``pip install "sb3-lapg[plot]"``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_lapg.report import ALGO_NAMES, RunData, group_runs, smooth, stack

#: line colour per algorithm, line style per estimator
COLORS = {"distpg": "tab:blue", "lapg": "tab:red"}
STYLES = {"gpomdp": "-", "reinforce": "--"}
ESTIMATOR_NAMES = {"gpomdp": "G(PO)MDP", "reinforce": "REINFORCE"}


class PlottingUnavailable(RuntimeError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlottingUnavailable(
            "plotting needs matplotlib, which is not installed: pip install 'sb3-lapg[plot]' (or matplotlib)"
        ) from None
    return plt


def plural(count: int, noun: str) -> str:
    """``"1 seed"``, ``"2 seeds"``."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def y_label(runs: list[RunData], window: int) -> str:
    """The return axis' label: "scaled return" when every run's learners had scaled rewards (c_m ≠ 1)."""
    what = "scaled return" if runs and all(r.scaled for r in runs) else "return"
    return f"mean {what} over learners" + (f" ({window}-iteration average)" if window > 1 else "")


#: the x axes a set-up's figure can have: (name, x label); a panel is drawn when every run knows its x
PANELS = (("iterations", "iteration k"), ("steps", "environment steps"),
          ("uploads", "communication rounds (cumulative uploads)"), ("bytes", "bytes uploaded (cumulative)"),
          ("wall", "wall-clock (s)"))


def _x(run: RunData, panel: str) -> np.ndarray | None:
    """The run's x values of ``panel`` (None: not known for this run)."""
    if panel == "iterations":
        return np.arange(1, run.n_iterations + 1, dtype=float) if np.isfinite(run.uploads).all() else None
    if panel == "steps":
        return run.timesteps.astype(float)
    if panel == "uploads":
        return run.cumulative.astype(float) if np.isfinite(run.cumulative).all() else None
    values = run.bytes_up if panel == "bytes" else run.wall_s
    return None if values is None else np.asarray(values, dtype=float)


def entry_figure(runs: list[RunData], title: str | None = None, window: int = 10,
                 random_return: float | None = None) -> Any:
    """One set-up's figure: the return against every x axis of :data:`PANELS` that all its runs know
    (iterations, environment steps, uploads, bytes, wall-clock), mean ± one std over seeds per (algorithm,
    estimator). Returns the matplotlib figure (not saved)."""
    if not runs:
        raise ValueError("no runs to plot")
    plt = _pyplot()
    panels = [(name, label) for name, label in PANELS if all(_x(r, name) is not None for r in runs)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels) + 0.8, 3.8), sharey=True,
                             layout="constrained", squeeze=False)
    axes = axes[0]
    groups = group_runs(runs)
    order = sorted(groups, key=lambda key: (key[2] != "gpomdp", key[1] != "distpg", key))
    for key in order:
        _, algo, estimator = key
        members = groups[key]
        returns = np.stack([smooth(r, window) for r in stack(members, "returns")])
        mean, std = returns.mean(axis=0), returns.std(axis=0)
        length = len(mean)
        label = (f"{ALGO_NAMES.get(algo, algo)}, {ESTIMATOR_NAMES.get(estimator, estimator)} "
                 f"({plural(len(members), 'seed')})") if estimator != "-" else \
            f"{ALGO_NAMES.get(algo, algo)} ({plural(len(members), 'seed')})"
        style = dict(color=COLORS.get(algo), linestyle=STYLES.get(estimator, "-"), linewidth=1.5)
        for ax, (name, _) in zip(axes, panels, strict=True):
            x = np.mean([_x(r, name)[:length] for r in members], axis=0)
            ax.plot(x, mean, label=label, **style)
            if len(members) > 1:
                ax.fill_between(x, mean - std, mean + std, color=ax.lines[-1].get_color(), alpha=0.15, linewidth=0)
    for ax, (_, xlabel) in zip(axes, panels, strict=True):
        if random_return is not None:
            ax.axhline(random_return, color="gray", linestyle=":", linewidth=1, label="uniform random policy")
        ax.grid(alpha=0.3)
        ax.set_xlabel(xlabel)
    axes[0].set_ylabel(y_label(runs, window))
    axes[-1].legend(fontsize=8, loc="lower right")
    fig.suptitle(title or runs[0].entry)
    return fig


def raster_figure(run: RunData, title: str | None = None) -> Any:
    """Learner × iteration upload raster of one run (black: learner m uploaded at iteration k)."""
    if run.masks is None:
        raise ValueError(f"{run.entry}: the run has no upload masks (trigger.csv or traffic.csv)")
    plt = _pyplot()
    masks = np.asarray(run.masks, dtype=float).T  # (M, K)
    fig, ax = plt.subplots(figsize=(max(6.0, min(12.0, 3 + 0.05 * masks.shape[1])), 1.6 + 0.3 * masks.shape[0]),
                           layout="constrained")
    ax.imshow(masks, aspect="auto", cmap="Greys", vmin=0, vmax=1, interpolation="nearest",
              extent=(0.5, masks.shape[1] + 0.5, masks.shape[0] - 0.5, -0.5))
    ax.set_xlabel("iteration k")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("learner m")
    ax.set_yticks(range(masks.shape[0]))
    share = masks.mean() if masks.size else 0.0
    ax.set_title(title or f"{run.entry} {ALGO_NAMES.get(run.algo, run.algo)} seed {run.seed}\nuploads: "
                 f"{100 * share:.0f} % of K·M", fontsize=9)
    return fig


def trigger_figure(run: RunData, title: str | None = None, max_learners: int = 6) -> Any:
    """The trigger's left-hand side ‖δ∇_m^k‖² against its threshold over the iterations, one panel per learner
    (the first ``max_learners``); dots mark the iterations where m uploaded."""
    if run.innovation_sq is None or run.threshold is None:
        raise ValueError(f"{run.entry}: the run has no trigger record (trigger.csv)")
    plt = _pyplot()
    n = min(max_learners, run.innovation_sq.shape[1])
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.2 + 1.5 * n), sharex=True, layout="constrained", squeeze=False)
    k = np.arange(1, run.innovation_sq.shape[0] + 1)
    for m, ax in enumerate(axes[:, 0]):
        lhs, rhs = run.innovation_sq[:, m], run.threshold[:, m]
        ax.semilogy(k, np.where(lhs > 0, lhs, np.nan), color="tab:red", linewidth=1.2, label="‖δ∇_m‖² (LHS)")
        ax.semilogy(k, np.where((rhs > 0) & np.isfinite(rhs), rhs, np.nan), color="tab:blue", linewidth=1.2,
                    linestyle="--", label="threshold (RHS)")
        up = run.masks[:, m] if run.masks is not None else np.zeros(len(k), bool)
        ax.plot(k[up], np.where(lhs[up] > 0, lhs[up], np.nan), "o", color="black", markersize=2.5, label="upload")
        ax.set_ylabel(f"learner {m}")
        ax.grid(alpha=0.3)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), fontsize=8, loc="outside lower center", ncol=3)
    axes[-1, 0].set_xlabel("iteration k")
    axes[-1, 0].xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(title or f"{run.entry} {ALGO_NAMES.get(run.algo, run.algo)} seed {run.seed}: the trigger")
    return fig


def save_figure(fig: Any, out_paths: Sequence[str]) -> list[str]:
    """Save ``fig`` to every path (format from the suffix; the tight bounding box, so no label is cut off) and
    close it; return the paths."""
    plt = _pyplot()
    written = []
    for path in out_paths:
        directory = os.path.dirname(path)
        if directory:
            os.makedirs(directory, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight", pad_inches=0.05)
        written.append(path)
    plt.close(fig)
    return written


def file_stem(*parts: object) -> str:
    """A file name from an entry, an algorithm, ...: ``/`` and spaces become ``_``."""
    return "_".join(str(p) for p in parts if str(p) not in ("", "-")).replace("/", "_").replace(" ", "_")


def plot_details(runs: list[RunData], out: str, formats: Sequence[str]) -> list[str]:
    """The upload raster and the trigger figure of the lowest seed of every (entry, algorithm, estimator) that
    recorded them, as ``<entry>_<algo>-<estimator>_seed<k>_uploads.<fmt>`` and ``..._trigger.<fmt>``."""
    written: list[str] = []
    for (entry, algo, estimator), members in sorted(group_runs(runs).items()):
        run = min(members, key=lambda r: r.seed)
        stem = file_stem(entry, f"{algo}-{estimator}" if estimator != "-" else algo, f"seed{run.seed}")
        if run.masks is not None:
            written += save_figure(raster_figure(run), [os.path.join(out, f"{stem}_uploads.{f}") for f in formats])
        lazy = run.masks is not None and not run.masks.all()  # PG's trigger is "always"
        if lazy and run.innovation_sq is not None and np.isfinite(run.innovation_sq).any():
            written += save_figure(trigger_figure(run), [os.path.join(out, f"{stem}_trigger.{f}") for f in formats])
    return written


def plot_entry(runs: list[RunData], out_paths: Sequence[str], title: str | None = None, window: int = 10,
               random_return: float | None = None) -> list[str]:
    """Draw one set-up's panels (:func:`entry_figure`) and save them to every path in ``out_paths``.

    :param runs: the runs of one entry (any algorithms, estimators and seeds).
    :param out_paths: files to write (``.png``, ``.svg``, ``.pdf``).
    :param title: figure title (default: the entry name).
    :param window: trailing moving-average window applied to every seed's curve before averaging (1: none).
    :param random_return: draw a dotted line at the uniform-random policy's return.
    :return: the paths written.
    """
    return save_figure(entry_figure(runs, title, window, random_return), out_paths)


__all__ = ["PANELS", "PlottingUnavailable", "entry_figure", "file_stem", "plot_details", "plot_entry", "plural",
           "raster_figure", "save_figure", "trigger_figure", "y_label"]

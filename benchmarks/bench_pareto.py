"""Benchmark (issue 13): final return vs total uploads of LAPG's communication rules against PG, on heterogeneous
and homogeneous learners — a Pareto plot per set-up.

Rules: PG (DistPG, every learner every iteration); LAPG with the paper's stale innovation (eq. (15)), with a
staleness bound D̄ = D, with the same-sample innovation (``innovation="same_sample"``) and both; ξ ∈ {1/D, 1/(3D)}.
Set-ups: ``coopnav-multiagent-M2-critic`` (heterogeneous: c = (1, 0.2)), CartPole-v1 with 5 equal learners and
the package defaults (homogeneous), and the same with reward scales c = (1, 0.5, 0.2, 0.1, 0.05). The final
return is the mean over a run's last 10 iterations of the learners' mean return (scaled by c_m where there are
scales), then mean ± std over seeds.

    python benchmarks/bench_pareto.py [--seeds 0 1 2] [--jobs 2] [--out docs/results/pareto]
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import time
import warnings

import numpy as np

D = 10
#: every rule names its innovation and its upload: the package defaults (same_sample, window_mean) are one of them
RULES: dict[str, dict] = {
    "PG": {},
    "stale ξ=1/D": dict(xi=1 / D, innovation="stale", upload="fresh"),
    "stale ξ=1/(3D)": dict(xi=1 / (3 * D), innovation="stale", upload="fresh"),
    "stale ξ=1/(6D)": dict(xi=1 / (6 * D), innovation="stale", upload="fresh"),
    "stale+D̄ ξ=1/D": dict(xi=1 / D, max_staleness=D, innovation="stale", upload="fresh"),
    "same-sample ξ=1/D": dict(xi=1 / D, innovation="same_sample", upload="fresh"),
    "same-sample ξ=1/(3D)": dict(xi=1 / (3 * D), innovation="same_sample", upload="fresh"),
    "same-sample ξ=1/(6D)": dict(xi=1 / (6 * D), innovation="same_sample", upload="fresh"),
    "same-sample ξ=1/(10D)": dict(xi=1 / (10 * D), innovation="same_sample", upload="fresh"),
    "same-sample ξ=1/(30D)": dict(xi=1 / (30 * D), innovation="same_sample", upload="fresh"),
    "same-sample+D̄ ξ=1/D": dict(xi=1 / D, innovation="same_sample", max_staleness=D, upload="fresh"),
    # the movement term: the optimizer's θ differences (the paper's literal ‖θ^{k+1−d} − θ^{k−d}‖²) instead of the
    # default plain gradient steps ‖α ∇̂^{k−d}‖²
    "stale ξ=1/D step": dict(xi=1 / D, movement="step", innovation="stale", upload="fresh"),
    "same-sample ξ=1/D step": dict(xi=1 / D, innovation="same_sample", movement="step", upload="fresh"),
    "same-sample ξ=1/(10D) step": dict(xi=1 / (10 * D), innovation="same_sample", movement="step", upload="fresh"),
    # upload="window_mean": a learner uploads the mean of its gradients since its last upload
    "window stale ξ=1/D": dict(xi=1 / D, upload="window_mean", innovation="stale"),
    "window same-sample ξ=1/D": dict(xi=1 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=1/D step": dict(xi=1 / D, innovation="same_sample", upload="window_mean", movement="step"),
    "window same-sample ξ=1/(6D)": dict(xi=1 / (6 * D), innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=1/(3D)": dict(xi=1 / (3 * D), innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=3/D": dict(xi=3 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=5/D": dict(xi=5 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=7/D": dict(xi=7 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=10/D": dict(xi=10 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=1/(10D)": dict(xi=1 / (10 * D), innovation="same_sample", upload="window_mean"),
    "window same-sample+D̄ ξ=1/D": dict(xi=1 / D, innovation="same_sample", upload="window_mean", max_staleness=D),
    # a clock of D̄ = 1: every learner uploads at least every other iteration (at most half the uploads are saved)
    "window same-sample+D̄=1 ξ=1/D": dict(xi=1 / D, innovation="same_sample", upload="window_mean", max_staleness=1),
    "window same-sample+D̄=1 ξ=10/D": dict(xi=10 / D, innovation="same_sample", upload="window_mean",
                                          max_staleness=1),
    "stale+D̄=1 ξ=10/D": dict(xi=10 / D, innovation="stale", upload="fresh", max_staleness=1),
    # issue 24: the adaptive trigger (an upload budget sets ξ^k online) and encoded uploads (LAQ-style, with error
    # feedback); "PG int8" is DistPG with int8 uploads
    "adaptive": dict(trigger="adaptive"),
    "adaptive int8": dict(trigger="adaptive", upload_codec="int8"),
    "adaptive int4": dict(trigger="adaptive", upload_codec="int4"),
    "window same-sample ξ=1/D int8": dict(xi=1 / D, innovation="same_sample", upload="window_mean",
                                          upload_codec="int8"),
    "PG int8": dict(upload_codec="int8"),
    # issue 24, labelled extra rows: how far a fixed ξ must go to reach 1/M uploads with 16 learners
    "window same-sample ξ=20/D": dict(xi=20 / D, innovation="same_sample", upload="window_mean"),
    "window same-sample ξ=500/D": dict(xi=500 / D, innovation="same_sample", upload="window_mean"),
}
#: issue 24's rules (their rows keep bytes and curves, in their own CSV: ``--out docs/results/pareto-adaptive``)
CODEC_RULES = ("PG", "window same-sample ξ=1/D", "window same-sample ξ=5/D", "adaptive", "adaptive int8",
               "adaptive int4", "window same-sample ξ=1/D int8", "PG int8", "window same-sample ξ=20/D",
               "window same-sample ξ=500/D")
SETUPS = {"coopnav-multiagent-M2-critic": "heterogeneous (c = 1, 0.2)", "CartPole-v1": "homogeneous (5 equal)",
          "CartPole-v1-c": "heterogeneous (c = 1, 0.5, 0.2, 0.1, 0.05)",
          "coopnav-parallel-M2-critic": "heterogeneous (c = 1, 0.2)",
          "coopnav-multiagent-M5-critic": "heterogeneous (c = 1, 0.5, 0.2, 0.1, 0.05)"}
#: the default set-ups; the others (parallel M = 5 on 5-agent worlds, the variants below) run when named
DEFAULT_SETUPS = list(SETUPS)
SETUPS["coopnav-parallel-M5-critic"] = "heterogeneous (c = 1, 0.5, 0.2, 0.1, 0.05), 5-agent worlds"
SETUPS["coopnav-parallel-M5-homogeneous-critic"] = "homogeneous (5 equal, 2-agent worlds)"
#: issue 24's two new set-ups: 8 equal CartPole learners over K = CARTPOLE8_ITERATIONS, and 16 heterogeneous
#: Cooperative Navigation learners (reward scales 1 ... 0.05, geometric; 2-agent worlds, K = 150)
SETUPS["CartPole-v1-8"] = "homogeneous (8 equal), K = 64"
SETUPS["coopnav-parallel-M16-critic"] = "heterogeneous (16, c = 1 ... 0.05), 2-agent worlds"
#: variants of a set-up, as a suffix of its name: the leave-one-out baseline of round 1 instead of the critic, or
#: N = 40 episodes per learner per iteration instead of 10 (same number of iterations, so 4x the samples)
VARIANTS = {"@loo": "leave-one-out baseline", "@N40": "N = 40"}
SETUPS.update({f"{s}@loo": f"{label}, leave-one-out baseline" for s, label in list(SETUPS.items())})
SETUPS.update({f"{s}@N40": f"{label}, N = 40" for s, label in list(SETUPS.items())
               if s.startswith("coopnav") and "@" not in s})
CARTPOLE_SCALES = (1.0, 0.5, 0.2, 0.1, 0.05)
CARTPOLE_STEPS = 60_000
CARTPOLE8_ITERATIONS = 64  # issue 24: K >= 60 with 8 equal learners (a budget in iterations, whole episodes vary)


def one_run(args: tuple[str, str, int, dict]) -> dict:
    name, rule, seed, critic = args
    setup, _, variant = name.partition("@")
    overrides = dict(RULES[rule])
    if critic:  # a candidate critic default (--critic)
        overrides["critic_kwargs"] = dict(critic)
    if variant == "loo":
        overrides["baseline"] = "leave_one_out"
    import torch as th

    from sb3_lapg import LAPG, DistPG
    from sb3_lapg.config import load_experiment
    from sb3_lapg.resources import packaged_config

    th.set_num_threads(1)
    warnings.filterwarnings("ignore")
    algo = "distpg" if rule.startswith("PG") else "lapg"
    if setup.startswith("CartPole-v1"):  # the defaults; equal learners, or reward scales c_m
        from sb3_lapg.callbacks import ProgressLine
        from sb3_lapg.wrappers import make_learner_vec_env

        cls = DistPG if algo == "distpg" else LAPG
        if setup == "CartPole-v1-8":
            env = make_learner_vec_env("CartPole-v1", 8, seed=seed)
        else:
            env = "CartPole-v1" if setup == "CartPole-v1" else make_learner_vec_env(
                "CartPole-v1", len(CARTPOLE_SCALES), reward_scales=list(CARTPOLE_SCALES), seed=seed)
        model = cls("MlpPolicy", env, seed=seed, **overrides)
        start = time.process_time()
        if setup == "CartPole-v1-8":  # exactly K iterations: stop at the first step of iteration K + 1
            stop = ProgressLine(setup, CARTPOLE8_ITERATIONS, every=10**9, stop=True)
            model.learn(10**8, callback=stop)
        else:
            model.learn(CARTPOLE_STEPS)
    else:
        experiment = load_experiment(packaged_config(algo), setup, algo)
        env = experiment.make_env(seed)
        scale = 4 if variant == "N40" else 1  # N = 40 episodes: 4x n_steps, the same number of iterations
        n_steps = int(experiment.hyperparams["n_steps"]) * scale
        model = experiment.make_model(env, seed=seed, device="cpu", n_steps=n_steps, **overrides)
        start = time.process_time()
        model.learn(experiment.n_timesteps * scale)
    ledger = model.communication
    row = {"setup": name, "rule": rule, "seed": seed, "final_return": float(np.mean(ledger.mean_returns[-10:])),
           "total_uploads": int(ledger.total_uploads), "iterations": int(ledger.n_iterations)}
    if rule in CODEC_RULES:  # issue 24's rows also keep the bytes, the compute time and the per-iteration curve
        row.update(bytes_uploaded=int(ledger.bytes_uploaded), bytes_per_upload=int(ledger.bytes_per_upload),
                   n_params=int(model.n_params), compute_s=time.process_time() - start,
                   returns=" ".join(f"{r:.4f}" for r in ledger.mean_returns),
                   uploads=" ".join(str(int(u)) for u in ledger.uploads_per_iteration))
    return row


def _rule_styles(plt) -> dict[str, tuple]:
    """(color, marker, size) per rule: one colormap per family, PG black, LAPG's defaults a large star."""
    families = {"stale": "Blues", "same-sample": "Oranges", "window same-sample": "Greens", "window stale": "Purples"}
    markers = "ovD^<>phX*P"
    styles: dict[str, tuple] = {"PG": ("black", "s", 7)}
    for family, cmap in families.items():
        members = [r for r in RULES if r != "PG" and r.rsplit(" ξ", 1)[0].split("+")[0] == family]
        for i, rule in enumerate(members):
            color = plt.get_cmap(cmap)(0.4 + 0.55 * i / max(1, len(members) - 1))
            styles[rule] = (color, markers[i % len(markers)], 5)
    styles["window same-sample ξ=1/D"] = ("crimson", "*", 11)
    extra = [r for r in RULES if r not in styles]  # issue 24's: the adaptive trigger and the codecs
    for i, rule in enumerate(extra):
        styles[rule] = (plt.get_cmap("tab10")(i % 10), "P^v<>"[i % 5], 7)
    return styles


def _write_rows(path: str, rows: list[dict]) -> None:
    fields = list(dict.fromkeys(key for row in rows for key in row))
    with open(path + ".tmp", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(sorted(rows, key=lambda r: (r["setup"], r["rule"], r["seed"])))
    os.replace(path + ".tmp", path)


LINK_BPS = 1e6  # the link model of issue 24's wall-clock plot: one 1 Mbit/s uplink at the controller
REPORT_BYTES = 48
FIXED_XI = ("window same-sample ξ=1/D", "window same-sample ξ=5/D")  # the fixed-ξ rules the adaptive one must beat


def _curves(row: dict) -> dict[str, np.ndarray]:
    """Per-iteration curves of one run: the 10-iteration running mean return, cumulative uploads and bytes, and
    the modelled wall-clock (the run's CPU time per iteration plus the uplink's 8·(48 M + B·uploads)/1 Mbit/s)."""
    returns = np.array([float(x) for x in row["returns"].split()])
    uploads = np.array([int(x) for x in row["uploads"].split()])
    smooth = np.array([returns[max(0, k - 9):k + 1].mean() for k in range(len(returns))])
    learners = int(uploads[0])  # every learner uploads at iteration 1
    link = 8.0 * (REPORT_BYTES * learners + int(row["bytes_per_upload"]) * uploads) / LINK_BPS
    seconds = float(row["compute_s"]) / len(returns) + link
    return {"return": smooth, "uploads": np.cumsum(uploads), "bytes": np.cumsum(uploads) * int(row["bytes_per_upload"]),
            "time": np.cumsum(seconds)}


def _mean_return_over(curve: dict[str, np.ndarray], axis: str, end: float) -> float:
    """The area under return-vs-``axis`` from 0 to ``end``, divided by ``end`` (a step function of the iterations)."""
    x = np.concatenate([[0.0], curve[axis].astype(float)])
    y = curve["return"]
    widths = np.clip(np.minimum(x[1:], end) - np.minimum(x[:-1], end), 0, None)
    return float((widths * y).sum() / end)


def _goal(rule: str, met: bool) -> str:
    return "—" if rule == "PG" else ("yes" if met else "no")


def goals_report(rows: list[dict], out: str) -> None:
    """Issue 24's goals table (markdown, printed) and the return-vs-uploads / bytes / wall-clock figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r.get("returns")]
    setups = [s for s in SETUPS if any(r["setup"] == s for r in rows)]
    rules = [r for r in CODEC_RULES if any(x["rule"] == r for x in rows)]
    print("| set-up | rule | seeds | final return | ≥ PG − std | uploads / PG | ≤ 1/M | bytes / PG | ≤ 1/(4M) | "
          "AUC (uploads) vs best fixed ξ | time to PG's return / PG's |")
    print("|---|---|---:|---:|---|---:|---|---:|---|---|---:|")
    fig, axes = plt.subplots(len(setups), 3, figsize=(16, 3.6 * len(setups) + 1.2), squeeze=False)
    for row_axes, setup in zip(axes, setups, strict=True):
        runs = {rule: [r for r in rows if r["setup"] == setup and r["rule"] == rule] for rule in rules}
        pg = runs.get("PG") or []
        if not pg:
            continue
        m = int(pg[0]["total_uploads"]) // int(pg[0]["iterations"])
        pg_ret = np.array([float(r["final_return"]) for r in pg])
        pg_up = np.mean([int(r["total_uploads"]) for r in pg])
        pg_bytes = np.mean([int(r["bytes_uploaded"]) for r in pg])
        curves = {rule: [_curves(r) for r in rs] for rule, rs in runs.items() if rs}

        def mean_curve(cs: list[dict[str, np.ndarray]], axis: str) -> tuple[np.ndarray, np.ndarray]:
            n = min(len(c["return"]) for c in cs)  # iteration-aligned means over the seeds
            return np.mean([c[axis][:n] for c in cs], axis=0), np.mean([c["return"][:n] for c in cs], axis=0)

        target = float(mean_curve(curves["PG"], "time")[1][-1])  # PG's final return, mean over seeds

        def time_to(cs: list[dict[str, np.ndarray]], target: float = target) -> float:
            """When the seed-mean curve first reaches PG's final return, in modelled seconds."""
            seconds, returns = mean_curve(cs, "time")
            reached = np.flatnonzero(returns >= target - 1e-9 * abs(target))
            return float(seconds[reached[0]]) if len(reached) else float("inf")

        pg_time = time_to(curves["PG"])
        for rule, rs in runs.items():
            if not rs:
                continue
            ret = np.array([float(r["final_return"]) for r in rs])
            up = np.mean([int(r["total_uploads"]) for r in rs]) / pg_up
            by = np.mean([int(r["bytes_uploaded"]) for r in rs]) / pg_bytes
            close = ret.mean() >= pg_ret.mean() - pg_ret.std()  # the final returns' means (runs may differ in K)
            auc = ""
            if rule.startswith("adaptive") and all(f in curves for f in FIXED_XI):
                end = min(min(c["uploads"][-1] for c in curves[f]) for f in (rule, *FIXED_XI))
                ours = np.mean([_mean_return_over(c, "uploads", end) for c in curves[rule]])
                best = max(np.mean([_mean_return_over(c, "uploads", end) for c in curves[f]]) for f in FIXED_XI)
                auc = f"{'yes' if ours >= best else 'no'} ({ours:.2f} vs {best:.2f})"
            ratio = time_to(curves[rule]) / pg_time
            reached = f"{ratio:.2f}" if np.isfinite(ratio) else "not reached"
            print(f"| {setup} | {rule} | {len(rs)} | {ret.mean():.2f} ± {ret.std():.2f} | {_goal(rule, close)} | "
                  f"{up:.3f} | {_goal(rule, up <= 1 / m)} | {by:.4f} | {_goal(rule, by <= 1 / (4 * m))} | {auc} | "
                  f"{reached} |",
                  flush=True)
            for ax, axis in zip(row_axes, ("uploads", "bytes", "time"), strict=True):
                x, y = mean_curve(curves[rule], axis)
                style = "-" if rule.startswith(("adaptive", "PG")) else "--"
                ax.plot(x, y, style, label=rule, linewidth=1.5 if rule.startswith("adaptive") else 1.0,
                        color="black" if rule == "PG" else None)
        for ax, label in zip(row_axes, ("cumulative uploads", "cumulative uplink bytes",
                                        "modelled wall-clock (s): CPU time + 1 Mbit/s uplink"), strict=True):
            ax.axhspan(target - pg_ret.std(), target + pg_ret.std(), color="grey", alpha=0.15)
            ax.set_xlabel(label)
            ax.set_ylabel("return (10-iteration mean)")
            ax.set_title(f"{setup}: {SETUPS[setup]}", fontsize=8)
        row_axes[1].set_xscale("log")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Adaptive trigger and encoded uploads: mean over seeds; grey: PG's final return ± one seed std",
                 fontsize=10)
    fig.tight_layout(rect=(0, 1.0 / (3.6 * len(setups) + 1.2), 1, 0.98))
    for fmt in ("png", "svg"):
        fig.savefig(os.path.join(out, f"goals.{fmt}"), dpi=100)
    print(f"figure: {os.path.join(out, 'goals.png')}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=os.path.join("runs", "pareto"))
    parser.add_argument("--rules", nargs="+", default=None, choices=list(RULES),
                        help="run only these rules; every row not re-run is kept from <out>/pareto.csv")
    parser.add_argument("--setups", nargs="+", default=None, choices=list(SETUPS),
                        help="run only these set-ups (default: the five without a variant); the other rows are "
                        "kept from <out>/pareto.csv")
    parser.add_argument("--report-only", action="store_true", help="only redo the table and figure from the CSV")
    parser.add_argument("--goals", action="store_true", help="also print issue 24's goals table and draw the return "
                        "vs uploads / bytes / wall-clock figure (rows with curves: the rules of CODEC_RULES)")
    parser.add_argument("--skip-done", action="store_true", help="run only the jobs that <out>/pareto.csv lacks")
    parser.add_argument("--critic", nargs="*", default=[], metavar="KEY:VALUE",
                        help="critic_kwargs of every run, for a candidate critic default, e.g. n_epochs:3 (use "
                        "another --out)")
    args = parser.parse_args()
    from sb3_lapg.config import check_hyperparam, parse_override

    critic = dict(parse_override(item, "--critic") for item in args.critic)
    if critic:
        check_hyperparam("critic_kwargs", critic)
    rules, setups = args.rules or list(RULES), args.setups or DEFAULT_SETUPS
    jobs = [(s, r, seed) for seed in args.seeds for s in setups for r in rules]
    if args.report_only:
        jobs = []  # keep every row of the CSV
    previous_rows = os.path.join(args.out, "pareto.csv")
    if args.skip_done and os.path.exists(previous_rows):
        with open(previous_rows, newline="") as file:
            have = {(r["setup"], r["rule"], int(r["seed"])) for r in csv.DictReader(file)}
        jobs = [job for job in jobs if job not in have]
    os.makedirs(args.out, exist_ok=True)
    previous = os.path.join(args.out, "pareto.csv")
    kept = []
    if os.path.exists(previous):
        with open(previous, newline="") as file:
            done = {(s, r, seed) for s, r, seed in jobs}  # rows re-run now replace their old copies
            kept = [r for r in csv.DictReader(file) if (r["setup"], r["rule"], int(r["seed"])) not in done]
        kept = [{**r, "seed": int(r["seed"]), "final_return": float(r["final_return"]),
                 "total_uploads": int(r["total_uploads"]), "iterations": int(r["iterations"])} for r in kept]
    rows = list(kept)
    if jobs:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for row in pool.imap_unordered(one_run, [(*job, critic) for job in jobs]):
                rows.append(row)
                _write_rows(previous, rows)  # after every run: an interrupted sweep keeps what it ran
    if rows:
        _write_rows(previous, rows)
    if not rows:
        raise SystemExit(f"no rows to report: {previous} does not exist; run without --report-only first")
    print("final return: mean of the last 10 iterations; mean ± std over seeds")
    print("| set-up | rule | seeds | final return | total uploads | uploads / PG's | ≥ PG − one PG std |")
    print("|---|---|---:|---:|---:|---:|---|")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [s for s in SETUPS if any(r["setup"] == s for r in rows)]
    ncols = min(3, len(shown))
    nrows = -(-len(shown) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.5 * ncols, 4.2 * nrows + 1.8), squeeze=False)
    for ax in axes.flat[len(shown):]:
        ax.set_visible(False)
    styles = _rule_styles(plt)
    for ax, setup in zip(axes.flat, shown, strict=False):
        label = SETUPS[setup]
        pg = [r for r in rows if r["setup"] == setup and r["rule"] == "PG"]
        pg_mean, pg_std = np.mean([r["final_return"] for r in pg]), np.std([r["final_return"] for r in pg])
        pg_uploads = np.mean([r["total_uploads"] for r in pg])
        points = []
        for rule in RULES:
            runs = [r for r in rows if r["setup"] == setup and r["rule"] == rule]
            if not runs:
                continue
            ret = np.array([r["final_return"] for r in runs])
            up = np.array([r["total_uploads"] for r in runs])
            close = ret.mean() >= pg_mean - pg_std  # the goal: not worse than PG by more than its seed std
            print(f"| {setup} | {rule} | {len(runs)} | {ret.mean():.2f} ± {ret.std():.2f} | {up.mean():.0f} | "
                  f"{up.mean() / pg_uploads:.2f} | {'yes' if close else 'no'} |", flush=True)
            color, marker, size = styles[rule]
            ax.errorbar(up.mean(), ret.mean(), xerr=up.std(), yerr=ret.std(), fmt=marker, markersize=size,
                        capsize=2, elinewidth=0.8, label=rule, color=color)
            points.append((up.mean(), ret.mean()))
        # the Pareto front: the runs no other rule beats on both fewer uploads and a higher return
        front = sorted(p for p in points if not any(q[0] <= p[0] and q[1] > p[1] for q in points if q != p))
        ax.plot(*zip(*front, strict=True), color="black", linewidth=0.6, linestyle=":", zorder=0)
        ax.axhspan(pg_mean - pg_std, pg_mean + pg_std, color="grey", alpha=0.15)
        ax.set_title(f"{setup}\n{label}", fontsize=9)
        ax.set_xlabel("total uploads")
        ax.set_ylabel("final return (last 10 iterations)")
    handles = {}
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(name, handle)
    order = [rule for rule in RULES if rule in handles]
    fig.legend([handles[r] for r in order], order, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Return vs uploads; grey: PG ± one seed std; dotted: the Pareto front; star: LAPG's defaults",
                 fontsize=10)
    fig.tight_layout(rect=(0, 1.5 / (4.2 * nrows + 1.8), 1, 0.98))
    for fmt in ("png", "svg"):
        fig.savefig(os.path.join(args.out, f"pareto.{fmt}"), dpi=110)
    print(f"figure: {os.path.join(args.out, 'pareto.png')}")
    if args.goals:
        goals_report(rows, args.out)


if __name__ == "__main__":
    main()

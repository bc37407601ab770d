"""``sb3-lapg report``/``plot``: the curves CSV, "scaled return" labels, non-overlapping initial/final windows,
plurals, and one-line errors that name a malformed file."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest
import yaml

from sb3_lapg.callbacks import CSV_FIELDS
from sb3_lapg.cli import main
from sb3_lapg.report import find_runs, markdown_table, summarize, windows

SCALED = {"entry_as_read": {"vec_env_wrapper": [
    {"sb3_lapg.zoo.wrappers.learner_reward_scales": {"reward_scales": [1.0, 0.5]}}]}}
UNSCALED = {"entry_as_read": {"vec_env_wrapper": [
    {"sb3_lapg.zoo.wrappers.learner_reward_scales": {"reward_scales": [1.0, 1.0]}}]}}
COEFS = {"entry_as_read": {"env_kwargs": {"N": 2, "reward_coefs": [1.0, 0.2]}}}


def write_run(root, entry: str, algo: str, seed: int, returns, uploads, config: dict | None = None) -> str:
    folder = os.path.join(str(root), entry, f"{algo}-gpomdp", f"seed{seed}")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "communication.csv")
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(CSV_FIELDS)
        for k, (ret, up) in enumerate(zip(returns, uploads, strict=True)):
            writer.writerow((k + 1, 100 * (k + 1), ret, up, int(np.sum(uploads[: k + 1]))))
    if config is not None:
        with open(os.path.join(folder, "config.yml"), "w") as file:
            yaml.safe_dump(config, file)
    return path


def test_curves_csv_holds_the_mean_and_std_vs_iterations_and_uploads(tmp_path, capsys) -> None:
    rng = np.random.default_rng(0)
    returns = {s: rng.normal(size=8).cumsum() for s in range(3)}
    uploads = {s: rng.integers(0, 3, size=8) for s in range(3)}
    for s in range(3):
        uploads[s][0] = 2
        write_run(tmp_path, "x", "lapg", s, returns[s], uploads[s], SCALED)
    write_run(tmp_path, "x", "distpg", 0, returns[0][:5], [2] * 5, SCALED)
    out = tmp_path / "curves.csv"
    assert main(["report", "-f", str(tmp_path), "--csv", str(out), "--window", "3"]) == 0
    with open(out, newline="") as file:
        rows = list(csv.DictReader(file))
    lapg = [r for r in rows if r["algo"] == "lapg"]
    assert [int(r["iteration"]) for r in lapg] == list(range(1, 9)) and {r["seeds"] for r in lapg} == {"3"}
    stacked = np.stack([returns[s] for s in range(3)])
    cumulative = np.stack([np.cumsum(uploads[s]) for s in range(3)])
    np.testing.assert_allclose([float(r["return_mean"]) for r in lapg], stacked.mean(0), rtol=1e-5)
    np.testing.assert_allclose([float(r["return_std"]) for r in lapg], stacked.std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose([float(r["uploads_mean"]) for r in lapg], cumulative.mean(0), rtol=1e-6)
    np.testing.assert_allclose([float(r["uploads_std"]) for r in lapg], cumulative.std(0), atol=1e-4)
    trailing = np.stack([[stacked[s, max(0, k - 2): k + 1].mean() for k in range(8)] for s in range(3)])
    np.testing.assert_allclose([float(r["smoothed_return_mean"]) for r in lapg], trailing.mean(0), rtol=1e-5)
    assert {r["return_is_scaled"] for r in rows} == {"1"}
    assert len([r for r in rows if r["algo"] == "distpg"]) == 5
    assert main(["plot", "-f", str(tmp_path), "-o", str(tmp_path / "fig"), "--csv", str(tmp_path / "p.csv"),
                 "--window", "3"]) == 0
    with open(tmp_path / "p.csv", newline="") as file:
        assert list(csv.DictReader(file)) == rows


def test_initial_and_final_windows_never_overlap(tmp_path) -> None:
    assert [windows(k, 10) for k in (1, 2, 3, 6, 19, 20, 50)] == [1, 1, 1, 3, 9, 10, 10]
    returns = np.arange(6, dtype=float)  # 0..5
    write_run(tmp_path, "x", "distpg", 0, returns, [2] * 6)
    write_run(tmp_path, "one", "distpg", 0, [4.0], [2])
    (one, six) = summarize(find_runs(str(tmp_path)), last=10)
    assert six.initial_mean == pytest.approx(1.0) and six.final_mean == pytest.approx(4.0)  # first 3 / last 3
    assert np.isnan(one.initial_mean) and one.final_mean == 4.0
    table = markdown_table([one, six])
    assert "| one | gpomdp | PG (DistPG) | 1 | 1 | n/a | 4.00 | 2 | " in table  # one seed: no "± 0.00"


def test_scaled_returns_are_labelled(tmp_path) -> None:
    write_run(tmp_path, "a", "distpg", 0, [1.0, 2.0], [2, 2], SCALED)
    write_run(tmp_path, "b", "distpg", 0, [1.0, 2.0], [2, 2], COEFS)
    rows = summarize(find_runs(str(tmp_path)))
    assert all(r.scaled for r in rows)
    assert "| initial scaled return | final scaled return (mean ± std) |" in markdown_table(rows)
    write_run(tmp_path, "c", "distpg", 0, [1.0, 2.0], [2, 2], UNSCALED)  # scales all 1: plain returns
    write_run(tmp_path, "d", "distpg", 0, [1.0, 2.0], [2, 2])  # no config.yml: nothing known
    table = markdown_table(summarize(find_runs(str(tmp_path))))
    assert "| initial return |" in table and "| a † |" in table and "| b † |" in table
    assert "| c |" in table and "| d |" in table and "† returns of the learners' scaled rewards" in table


def test_plot_labels_plurals_and_scaled_axis(tmp_path) -> None:
    pytest.importorskip("matplotlib")
    from sb3_lapg.plotting import plural, y_label

    assert plural(1, "seed") == "1 seed" and plural(2, "seed") == "2 seeds" and plural(0, "seed") == "0 seeds"
    write_run(tmp_path, "a", "lapg", 0, [1.0, 2.0], [2, 1], SCALED)
    write_run(tmp_path, "b", "lapg", 0, [1.0, 2.0], [2, 1])
    runs = find_runs(str(tmp_path))
    assert y_label([r for r in runs if r.entry == "a"], 1) == "mean scaled return over learners"
    assert y_label(runs, 5) == "mean return over learners (5-iteration average)"


@pytest.mark.parametrize("content, message", [
    ("iteration,timesteps,mean_return,uploads,cumulative_uploads\n1,100,abc,2,2\n", "communication.csv:2: "
     "mean_return 'abc' is not a number"),
    ("iteration,timesteps,mean_return,uploads,cumulative_uploads\n1,100,1.0\n", "has no 'uploads' value"),
    ("iteration,timesteps,mean_return,uploads,cumulative_uploads\n1,100,1.0,2.5,2\n", "'uploads' must hold whole"),
    ("step,return\n1,2\n", "expected the columns"),
    (b"iteration,timesteps\n\xff\xfe\x00".decode("latin-1"), "not UTF-8"),
])
def test_a_malformed_csv_is_one_line_naming_the_file(tmp_path, capsys, content, message) -> None:
    path = write_run(tmp_path, "x", "lapg", 0, [1.0], [2])
    with open(path, "wb") as file:
        file.write(content.encode("latin-1"))
    assert main(["report", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sb3-lapg: error: ") and path in err and message in err
    assert len(err.strip().splitlines()) == 1


def test_a_malformed_run_config_names_the_file(tmp_path, capsys) -> None:
    path = write_run(tmp_path, "x", "lapg", 0, [1.0], [2])
    config = os.path.join(os.path.dirname(path), "config.yml")
    with open(config, "w") as file:
        file.write("entry_as_read: [unclosed\n")
    assert main(["report", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert config in err and len(err.strip().splitlines()) == 1

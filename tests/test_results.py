"""One results reader (:mod:`sb3_lapg.results`) for ``report``, ``plot`` and ``compare``: one test per source,
each source written by its own writer (the CLI, CommunicationCallback, SB3's Monitor and EvalCallback in RL Zoo's
layout, torchrun's RunLog) and compared with what that writer holds in memory."""

from __future__ import annotations

import os

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.callbacks import CommunicationCallback
from sb3_lapg.cli import main
from sb3_lapg.report import RunFileError
from sb3_lapg.results import read_results
from tests.result_sources import MASKS, write_callback_csv, write_torchrun, write_zoo

pytestmark = pytest.mark.filterwarnings("ignore:.*(completed no episode|cut by the end|dropped)")


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> dict[str, dict]:
    """One folder per source, and what its writer knew."""
    root = tmp_path_factory.mktemp("sources")
    out: dict[str, dict] = {}

    # sb3-lapg train's own layout
    folder = root / "package"
    assert main(["train", "--algo", "lapg", "--env", "CartPole-v1", "-n", "400", "-f", str(folder),
                 "--log-every", "0", "-params", "n_envs:2", "n_steps:50"]) == 0
    loaded = LAPG.load(folder / "CartPole-v1" / "lapg-gpomdp" / "seed0" / "model.zip")
    out["sb3-lapg"] = dict(folder=folder, ledger=loaded.communication)

    # a CommunicationCallback CSV anywhere
    folder = root / "callback"
    ledger = write_callback_csv(folder / "my_experiment.csv").communication
    out["communication-csv"] = dict(folder=folder, ledger=ledger)
    # RL Zoo's layout written by SB3's own Monitor and EvalCallback: logs/<algo>/<env>_<exp id>/
    out["rl-zoo"] = dict(folder=root / "zoo", **write_zoo(root / "zoo"))
    # torchrun's traffic.csv, written by its RunLog
    write_torchrun(root / "torchrun" / "run-a")
    out["torchrun"] = dict(folder=root / "torchrun", masks=MASKS)
    return out


def test_reads_the_package_runs(sources) -> None:
    (run,) = read_results(str(sources["sb3-lapg"]["folder"]))
    ledger = sources["sb3-lapg"]["ledger"]
    assert (run.source, run.entry, run.algo, run.estimator, run.seed) == ("sb3-lapg", "CartPole-v1", "lapg",
                                                                          "gpomdp", 0)
    assert run.scaled  # the packaged entry scales the learners' rewards (config.yml beside the CSV)
    np.testing.assert_allclose(run.returns, ledger.mean_returns)
    assert list(run.uploads) == list(ledger.uploads_per_iteration) and list(run.timesteps) == list(ledger.timesteps)


def test_reads_a_communication_callback_csv(sources) -> None:
    folder, ledger = sources["communication-csv"]["folder"], sources["communication-csv"]["ledger"]
    for path in (folder, folder / "my_experiment.csv"):  # the folder, or the file itself
        (run,) = read_results(str(path))
        assert (run.source, run.entry) == ("communication-csv", "my_experiment")
        np.testing.assert_allclose(run.returns, ledger.mean_returns)
        assert list(run.cumulative) == list(np.cumsum(ledger.uploads_per_iteration))
        assert list(run.timesteps) == [96 * k for k in range(1, 6)]


def test_reads_rl_zoo_folders(sources) -> None:
    zoo = sources["rl-zoo"]
    monitored, evaluated = read_results(str(zoo["folder"]))  # sorted by seed
    assert (evaluated.source, evaluated.entry, evaluated.algo, evaluated.seed) == ("rl-zoo", "CartPole-v1", "a2c", 7)
    evaluation = zoo["evaluation"]
    assert list(evaluated.timesteps) == list(evaluation.evaluations_timesteps)
    np.testing.assert_allclose(evaluated.returns, np.mean(evaluation.evaluations_results, axis=1))
    assert np.isnan(evaluated.uploads).all()  # A2C: no uploads to count
    (alone,) = read_results(str(zoo["folder"] / "a2c" / "CartPole-v1_1"))  # the run folder itself
    assert (alone.algo, alone.seed, list(alone.timesteps)) == ("a2c", 7, list(evaluated.timesteps))
    assert monitored.seed == 2  # no args.yml: the experiment id
    assert sorted(monitored.returns) == sorted(zoo["episodes"])
    assert monitored.timesteps[-1] == sum(zoo["lengths"]) and np.all(np.diff(monitored.timesteps) > 0)
    assert monitored.wall_s is not None and np.all(np.diff(monitored.wall_s) >= 0)


def test_rl_zoo_args_are_read_as_data_only(tmp_path) -> None:
    save_path = tmp_path / "lapg" / "CartPole-v1_4"
    os.makedirs(save_path / "CartPole-v1")
    marker = tmp_path / "executed"
    (save_path / "CartPole-v1" / "args.yml").write_text(
        f"seed: !!python/object/apply:os.system ['touch {marker}']\n")
    np.savez(save_path / "evaluations.npz", timesteps=np.array([10, 20]), results=np.array([[1.0, 3.0], [5.0, 7.0]]))
    (run,) = read_results(str(tmp_path))
    assert not marker.exists() and run.seed == 4
    np.testing.assert_allclose(run.returns, [2.0, 6.0])
    (save_path / "evaluations.npz").write_bytes(b"not an npz")
    with pytest.raises(RunFileError, match="evaluations.npz: not an EvalCallback evaluations.npz"):
        read_results(str(tmp_path))


def test_the_zoo_shims_communication_csv_wins_over_its_evaluations(sources, tmp_path) -> None:
    save_path = tmp_path / "lapg" / "CartPole-v1_1"
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=32, n_episodes=None, seed=0)
    model.learn(32 * 2 * 3, callback=CommunicationCallback(str(save_path / "communication.csv")))
    np.savez(save_path / "evaluations.npz", timesteps=np.array([64]), results=np.array([[1.0]]))
    (run,) = read_results(str(tmp_path))
    assert (run.source, run.algo, run.entry, run.n_iterations) == ("rl-zoo", "lapg", "CartPole-v1", 3)
    assert list(run.uploads) == list(model.communication.uploads_per_iteration)


def test_reads_torchrun_traffic(sources) -> None:
    (run,) = read_results(str(sources["torchrun"]["folder"]))
    masks = np.array(sources["torchrun"]["masks"])
    assert (run.source, run.entry) == ("torchrun", "run-a")
    assert run.masks.tolist() == masks.tolist()
    assert list(run.uploads) == list(masks.sum(1)) and list(run.cumulative) == list(np.cumsum(masks.sum(1)))
    assert list(run.bytes_up) == list(np.cumsum(40 * masks.sum(1)))
    np.testing.assert_allclose(run.wall_s, [0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(run.returns, [10, 20, 30, 40])


@pytest.mark.parametrize("source", ["sb3-lapg", "communication-csv", "rl-zoo", "torchrun"])
def test_report_and_plot_read_every_source(sources, source: str, tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib")
    folder = str(sources[source]["folder"])
    assert main(["report", "-f", folder]) == 0
    table = capsys.readouterr().out
    assert table.count("\n") >= 3 and ("± 0.00" not in table)
    assert main(["plot", "-f", folder, "-o", str(tmp_path)]) == 0
    assert [p for p in os.listdir(tmp_path) if p.endswith(".png")]


def test_a_folder_without_runs_names_what_was_looked_for(tmp_path, capsys) -> None:
    (tmp_path / "notes.csv").write_text("a,b\n1,2\n")
    assert main(["report", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no runs found" in err and "RL Zoo" in err and "traffic.csv" in err
    assert main(["report", "-f", str(tmp_path / "notes.csv")]) == 2
    assert "not a CommunicationCallback CSV" in capsys.readouterr().err

"""The figures: a panel per x axis the runs know, the upload raster, the trigger's two sides (checked against the
TensorBoard scalars the algorithm logs), and no label cut off (the figure's tight bounding box lies inside it)."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.callbacks import CommunicationCallback
from sb3_lapg.results import read_results

matplotlib = pytest.importorskip("matplotlib")
pytestmark = pytest.mark.filterwarnings("ignore:.*(completed no episode|cut by the end|dropped)")
M, N_STEPS = 3, 32


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("plots")
    folder = root / "runs" / "cartpole" / "lapg-gpomdp" / "seed0"
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=M, seed=0), n_steps=N_STEPS, seed=0,
                 tensorboard_log=str(root / "tb"))
    model.learn(M * N_STEPS * 8, callback=CommunicationCallback(str(folder / "communication.csv"),
                                                                trigger_csv_path=str(folder / "trigger.csv")))
    return root, model


def test_the_trigger_record_matches_the_tensorboard_scalars(trained) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    root, model = trained
    (run,) = read_results(str(root / "runs"))
    assert run.masks.tolist() == model.communication.uploads.tolist()
    events = EventAccumulator(str(next((root / "tb").glob("LAPG_1")))).Reload()
    for m in range(M):
        logged = events.Scalars(f"train/learner_{m}/innovation_sq")
        assert [e.step for e in logged] == list(run.timesteps)
        np.testing.assert_allclose(run.innovation_sq[:, m], [e.value for e in logged], rtol=1e-6)
        threshold = {e.step: e.value for e in events.Scalars(f"train/learner_{m}/threshold")}
        for k, step in enumerate(run.timesteps):
            if np.isfinite(run.threshold[k, m]):
                assert run.threshold[k, m] == pytest.approx(threshold[int(step)], rel=1e-6)


def _inside(fig) -> None:
    """Nothing drawn outside the canvas: the tight bounding box (every artist, labels included) lies within."""
    fig.canvas.draw()
    tight = fig.get_tightbbox(fig.canvas.get_renderer())
    width, height = fig.get_size_inches()
    assert tight.x0 >= -1e-6 and tight.y0 >= -1e-6, tight
    assert tight.x1 <= width + 1e-6 and tight.y1 <= height + 1e-6, (tight, width, height)
    for ax in fig.axes:
        label = ax.yaxis.label
        if label.get_text():
            box = label.get_window_extent(fig.canvas.get_renderer())
            assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= fig.bbox.x1 and box.y1 <= fig.bbox.y1


def test_every_figure_keeps_its_labels_inside(trained, tmp_path) -> None:
    from sb3_lapg.plotting import entry_figure, raster_figure, save_figure, trigger_figure

    root, _ = trained
    (run,) = read_results(str(root / "runs"))
    fig = entry_figure([run], window=3)
    assert [ax.get_xlabel() for ax in fig.axes] == ["iteration k", "environment steps",
                                                      "communication rounds (cumulative uploads)"]
    _inside(fig)
    _inside(raster_figure(run))
    _inside(trigger_figure(run))
    for figure in (entry_figure([run], window=3), raster_figure(run), trigger_figure(run)):
        (path,) = save_figure(figure, [str(tmp_path / "f.png")])
        assert matplotlib.image.imread(path).shape[2] in (3, 4)


def test_torchrun_runs_get_bytes_and_wall_clock_panels(tmp_path) -> None:
    from sb3_lapg.plotting import entry_figure, raster_figure
    from sb3_lapg.report import RunData

    k = np.arange(1, 6)
    run = RunData("x", "torchrun", "-", 0, k * 1.0, np.full(5, 2), 2 * k, 100 * k, source="torchrun",
                  bytes_up=80.0 * k, wall_s=0.1 * k, masks=np.ones((5, 2), bool))
    fig = entry_figure([run], window=1)
    assert [ax.get_xlabel() for ax in fig.axes][-2:] == ["bytes uploaded (cumulative)", "wall-clock (s)"]
    _inside(fig)
    _inside(raster_figure(run))
    with pytest.raises(ValueError, match="no trigger record"):
        from sb3_lapg.plotting import trigger_figure

        trigger_figure(run)

"""A user's workflow end to end (issue 23): TensorBoard and the CSV at the same step, learning-rate schedules at the
end of training, and the small defects a new user met."""

from __future__ import annotations

import csv

import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG
from sb3_lapg.callbacks import CommunicationCallback


def _scalars(folder, tag: str) -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder)).Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


@pytest.mark.filterwarnings("ignore:.*(completed no episode|cut by the end)")
@pytest.mark.parametrize("log_interval", [1, 2])
def test_tensorboard_and_csv_at_the_same_step(tmp_path, log_interval: int) -> None:
    """comm/* of iteration k reach TensorBoard at iteration k's ``timesteps`` (the CSV's), not at k + 1's."""
    pytest.importorskip("tensorboard")
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=32, n_episodes=None, seed=0,
                 tensorboard_log=str(tmp_path / "tb"))
    path = tmp_path / "comm.csv"
    model.learn(32 * 3 * 6, callback=CommunicationCallback(str(path)), log_interval=log_interval)
    rows = list(csv.DictReader(open(path)))
    expected = [(int(r["timesteps"]), float(r["cumulative_uploads"])) for r in rows][log_interval - 1::log_interval]
    run = next((tmp_path / "tb").glob("LAPG_1"))
    assert _scalars(run, "comm/total_uploads") == expected
    uploads = [(int(r["timesteps"]), float(r["uploads"])) for r in rows][log_interval - 1::log_interval]
    assert _scalars(run, "comm/uploads") == uploads
    # SB3's own rollout/ep_rew_mean stays at the step it was measured at, in the same dump
    steps = [s for s, _ in _scalars(run, "rollout/ep_rew_mean")]
    assert steps and set(steps) <= {s for s, _ in expected}


@pytest.mark.parametrize("model_class", [LAPG, DistPG])
def test_a_linear_schedule_ends_at_zero_not_below(tmp_path, model_class) -> None:
    """A budget that is not a whole number of iterations takes SB3's progress_remaining below 0 at the last
    iteration; the schedule is evaluated at 0 (SB3's LinearSchedule clamps there too), so α ends at 0, not < 0."""
    pytest.importorskip("tensorboard")
    seen: list[float] = []

    def schedule(progress: float) -> float:
        seen.append(progress)
        return 1e-3 * progress

    model = model_class("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=16, n_episodes=None, seed=0,
                        learning_rate=schedule, tensorboard_log=str(tmp_path))
    model.learn(16 * 2 * 3 + 5)  # 4 iterations; progress_remaining after the last is 1 − 128/101 < 0
    assert model.communication.n_iterations == 4
    assert min(seen) == 0.0 and max(seen) <= 1.0
    rates = [v for _, v in _scalars(next(tmp_path.glob(f"{model_class.__name__}_1")), "train/learning_rate")]
    assert len(rates) == 4 and rates[-1] == 0.0 and min(rates) >= 0.0


def test_a_schedule_that_goes_negative_is_named() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=16, n_episodes=None, seed=0,
                 learning_rate=lambda progress: progress - 0.6)
    with pytest.raises(ValueError, match=r"learning_rate: the schedule gave -0\.\d+ at progress_remaining .* >= 0"):
        model.learn(16 * 2 * 4)
    assert model.communication.n_iterations == 1  # the first iteration's α was 0.4 − ...: fine


def test_the_ledger_has_the_iterations_its_repr_shows() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=16, n_episodes=None, seed=0)
    model.learn(16 * 2 * 3)
    ledger = model.communication
    assert ledger.iterations == ledger.n_iterations == 3 and "iterations=3" in repr(ledger)


def test_mlp_policy_on_an_agent_grouped_vec_env_is_the_parallel_setting_as_documented() -> None:
    """docs/troubleshooting.md: MlpPolicy on an agent-grouped VecEnv makes the agents (× copies) independent
    learners that share θ; only MultiAgentPolicy takes the multi-agent setting."""
    import re
    from pathlib import Path

    from sb3_lapg.envs import cooperative_navigation_v0

    text = Path(__file__).resolve().parents[1].joinpath("docs", "troubleshooting.md").read_text()
    assert re.search(r"agent-grouped VecEnv to `MlpPolicy` makes the agents independent learners", text)
    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=3, max_cycles=5)
    model = DistPG("MlpPolicy", env, n_steps=10, n_episodes=None, seed=0)
    assert (model.setting, model.n_learners) == ("parallel", 6)
    model.learn(60)
    assert model.communication.total_uploads == 6
    assert DistPG("MultiAgentPolicy", env, n_steps=10).n_learners == 3  # learner m is agent m
    with pytest.raises(ValueError, match="MultiAgentPolicy' and the multi-agent setting go together"):
        DistPG("MlpPolicy", env, n_steps=10, n_episodes=None, setting="multi_agent")


def test_reward_scales_are_the_same_in_the_readme_the_docs_the_demo_and_the_config() -> None:
    import re
    from pathlib import Path

    import yaml

    from sb3_lapg.demo import SCALES
    from sb3_lapg.resources import packaged_config

    root = Path(__file__).resolve().parents[1]
    found = {name: [float(x) for x in re.findall(r"reward_scales=\[([^\]]*)\]", (root / name).read_text())[0]
                    .split(",")] for name in ("README.md", "docs/quickstart.md")}
    with open(packaged_config("lapg")) as file:
        config = yaml.safe_load(file)["CartPole-v1"]["vec_env_wrapper"][0]
    packaged = next(iter(config.values()))["reward_scales"]
    assert found["README.md"] == found["docs/quickstart.md"] == list(SCALES) == packaged == [1.0, 0.5, 0.2, 0.1, 0.05]


def test_help_and_docs_name_every_flag_without_raw_braces(capsys) -> None:
    from pathlib import Path

    from sb3_lapg.cli import main

    for command in ("train", "compare"):
        with pytest.raises(SystemExit):
            main([command, "-h"])
        text = capsys.readouterr().out
        assert "{algo}" not in text and "zoo_configs/<algo>.yml" in text
        assert "--verbose {0,1,2}" in text
    docs = Path(__file__).resolve().parents[1].joinpath("docs", "cli.md").read_text()
    assert "| `--verbose` |" in docs


def test_every_env_the_readme_says_the_defaults_learn_has_a_packaged_entry(tmp_path, capsys) -> None:
    """README: the defaults learn CartPole, Acrobot and Pendulum; `train --env Acrobot-v1` finds an entry."""
    from sb3_lapg.cli import main

    for algo in ("lapg", "distpg"):
        assert main(["train", "--algo", algo, "--env", "Acrobot-v1", "-n", "1", "-f", str(tmp_path),
                     "--log-every", "0", "-params", "n_steps:20"]) == 0
    assert "Acrobot-v1 distpg-gpomdp seed 0: trained, 1 iteration" in capsys.readouterr().out


@pytest.mark.parametrize("policy", ["MultiAgentPolicy", "MlpPolicy"])
def test_predict_takes_a_parallel_envs_observation_dict(policy: str) -> None:
    """``env.step(model.predict(obs)[0])`` on a PettingZoo ParallelEnv: the same actions as the rows of the
    agent-grouped VecEnv the model was trained on."""
    import numpy as np

    from sb3_lapg.envs import cooperative_navigation_v0
    from sb3_lapg.wrappers.agent_vec_env import AgentVecEnv

    model = DistPG(policy, cooperative_navigation_v0.agent_vec_env(n_copies=1, N=3, max_cycles=5), n_steps=10,
                   n_episodes=None, seed=0)
    model.learn(30)
    par = cooperative_navigation_v0.parallel_env(N=3, max_cycles=5)
    obs, _ = par.reset(seed=4)
    venv = AgentVecEnv([lambda: cooperative_navigation_v0.parallel_env(N=3, max_cycles=5)])
    venv.seed(4)
    rows = venv.reset()
    for _ in range(4):
        actions, _ = model.predict(obs, deterministic=True)
        expected, _ = model.predict(rows, deterministic=True)
        assert list(actions) == par.agents and [int(actions[a]) for a in par.agents] == list(expected)
        obs, *_ = par.step(actions)
        rows, *_ = venv.step(expected)
        np.testing.assert_allclose(np.stack([obs[a] for a in par.agents]), rows, rtol=1e-6)
    with pytest.raises(ValueError, match=r"observation\['agent_0'\] has shape \(2,\)"):
        model.predict({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})


def test_heterogeneous_agents_are_refused_in_one_line_with_the_remedy() -> None:
    from mpe2 import simple_adversary_v3

    from sb3_lapg.wrappers.agent_vec_env import AgentVecEnv

    with pytest.raises(ValueError) as error:
        AgentVecEnv([lambda: simple_adversary_v3.parallel_env()])  # the adversary sees less than the good agents
    message = str(error.value)
    assert "\n" not in message and "Heterogeneous agents are not supported" in message
    assert "pad_observations_v0" in message


def test_max_grad_norm_clips_the_step_not_the_uploads() -> None:
    """SB3's gradient clipping on the controller's step direction: with SGD (no momentum) the first step is
    exactly α · max_grad_norm long; the lagged gradients (what the learners uploaded) are unclipped."""
    import torch as th

    def model(**kwargs):
        return DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=32, n_episodes=None, seed=0,
                      learning_rate=0.1, baseline=False, policy_kwargs=dict(optimizer_class=th.optim.SGD), **kwargs)

    # each model is built and trained before the next (SB3 seeds torch's global generator when a model is built)
    free = model()
    start = free.parameter_vector().clone()
    free.learn(64)
    clipped = model(max_grad_norm=1.0)
    th.testing.assert_close(start, clipped.parameter_vector(), rtol=0, atol=0)
    clipped.learn(64)
    aggregate = free.lagged_gradients.sum(dim=0)
    assert float(aggregate.norm()) > 10  # long enough to be clipped
    th.testing.assert_close(clipped.lagged_gradients, free.lagged_gradients)  # the same uploads
    step = clipped.parameter_vector() - start
    assert float(step.norm()) == pytest.approx(0.1 * 1.0, rel=1e-4)
    th.testing.assert_close(step / step.norm(), -aggregate / aggregate.norm(), rtol=1e-3, atol=1e-5)
    th.testing.assert_close(free.parameter_vector() - start, -0.1 * aggregate, rtol=1e-4, atol=1e-7)
    inf = model(max_grad_norm=float("inf"))  # the default: no clipping, bit for bit
    inf.learn(64)
    th.testing.assert_close(inf.parameter_vector(), free.parameter_vector(), rtol=0, atol=0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_grad_norm=0.0), r"max_grad_norm=0.0 is invalid"),
    (dict(max_grad_norm=float("nan")), r"max_grad_norm=nan is invalid"),
    (dict(ent_coef=-0.01), r"ent_coef=-0.01 is invalid: it must be a finite number in \[0, inf\]"),
    (dict(ent_coef=float("inf")), r"ent_coef=inf is invalid"),
])
def test_sb3_on_policy_arguments_are_checked_by_name(kwargs, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LAPG("MlpPolicy", "CartPole-v1", n_steps=16, n_episodes=None, **kwargs)


def test_a_progress_line_with_stop_ends_training_after_its_iterations(capsys) -> None:
    """The demo's ``--iterations 25`` runs 25 iterations, although whole episodes that end early leave budget for
    more (the demo printed "iteration 28/25" before)."""
    from sb3_lapg.callbacks import ProgressLine

    model = LAPG("MlpPolicy", "CartPole-v1", n_steps=32, seed=0)
    model.learn(10**6, callback=ProgressLine("LAPG", 3, 1, stop=True))
    assert model.communication.n_iterations == 3
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1].startswith("LAPG: iteration 3/3"), lines

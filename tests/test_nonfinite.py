"""A NaN or inf never reaches θ, the lagged gradients, the momentum or the ledger: the iteration is refused with
an error that names the learner, the iteration and what was non-finite."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.errors import NonFiniteError

N_STEPS = 20


class PoisonAt(gym.Wrapper):
    """From env step ``at`` on, the reward (or the observation) is ``value``."""

    def __init__(self, env: gym.Env, at: int, what: str, value: float = float("nan")) -> None:
        super().__init__(env)
        self.at, self.what, self.value, self.count = at, what, value, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.count += 1
        if self.count >= self.at:
            if self.what == "reward":
                reward = self.value
            else:
                obs = np.full_like(obs, self.value)
        return obs, reward, terminated, truncated, info


def make_env(poisoned: int, what: str, value: float = float("nan")):
    def make(index: int):
        def thunk():
            env = gym.make("CartPole-v1")
            return PoisonAt(env, 2 * N_STEPS + 5, what, value) if index == poisoned else env
        return thunk

    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([make(i) for i in range(3)])


def snapshot(model) -> dict:
    momentum = [copy.deepcopy(model.policy.optimizer.state[p]) for p in model.policy.parameters()]
    return {"theta": model.parameter_vector(), "lagged": model.lagged_gradients, "momentum": momentum,
            "uploads": model.communication.uploads.copy(), "n": model.communication.n_iterations,
            "history": getattr(model.rule, "step_history", np.zeros(0)).copy()}


def assert_unchanged(before: dict, model) -> None:
    after = snapshot(model)
    assert th.equal(before["theta"], after["theta"]) and th.equal(before["lagged"], after["lagged"])
    for a, b in zip(before["momentum"], after["momentum"], strict=True):
        assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)
    assert before["n"] == after["n"] and np.array_equal(before["uploads"], after["uploads"])
    assert np.array_equal(before["history"], after["history"])
    assert th.isfinite(after["theta"]).all()


@pytest.mark.parametrize("model_class", [LAPG, DistPG])
@pytest.mark.parametrize(("what", "value"), [("reward", float("nan")), ("reward", float("inf")),
                                             ("observation", float("nan"))])
def test_poisoned_rollout_is_refused_and_nothing_changes(model_class, what: str, value: float) -> None:
    model = model_class("MlpPolicy", make_env(1, what, value), n_steps=N_STEPS, n_episodes=None, seed=0)
    model.learn(N_STEPS * 3 * 2)  # two clean iterations
    before = snapshot(model)
    with pytest.raises(NonFiniteError, match=f"non-finite {what} of learner 1 at iteration 3") as info:
        model.learn(N_STEPS * 3, reset_num_timesteps=False)
    assert (info.value.what, info.value.learner, info.value.iteration) == (what, 1, 3)
    assert_unchanged(before, model)


def test_a_nan_learning_rate_from_a_schedule_is_refused() -> None:
    model = LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=N_STEPS, n_episodes=None, seed=0,
                 learning_rate=lambda progress: 0.01 if progress > 0.5 else float("nan"))
    with pytest.raises(NonFiniteError, match="non-finite learning rate at iteration 2"):
        model.learn(N_STEPS * 2 * 4)
    assert model.communication.n_iterations == 1 and th.isfinite(model.parameter_vector()).all()


@pytest.mark.parametrize("optimizer", [dict(optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6)), {}],
                         ids=["sgd", "adam"])
def test_a_step_that_overflows_is_undone(optimizer: dict) -> None:
    """A finite gradient times a huge stepsize: θ^{k+1} would be inf (SGD), or the optimizer itself overflows
    (Adam raises a torch RuntimeError): either way a NonFiniteError, and θ and the optimizer state are restored."""
    model = DistPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=N_STEPS, n_episodes=None, seed=0,
                   learning_rate=3e38, policy_kwargs=optimizer)
    before = snapshot(model)
    with pytest.raises(NonFiniteError, match="non-finite step at iteration 1"):
        model.learn(N_STEPS * 2)
    assert_unchanged(before, model)


def test_cli_reports_one_line_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch, capsys) -> None:
    """A NaN reward in iteration 3 of ``sb3-lapg train``: one line on stderr, exit status 2, and the checkpoint of
    iteration 2 stays, finite."""
    import os

    from sb3_lapg.cli import main
    from sb3_lapg.envs.cooperative_navigation.agent_vec_env import CooperativeNavigationAgentVecEnv

    step_wait = CooperativeNavigationAgentVecEnv.step_wait
    calls = {"n": 0}

    def poisoned(self):
        obs, rewards, dones, infos = step_wait(self)
        calls["n"] += 1
        if calls["n"] > 2 * 200 + 3:  # iteration 3 (200 steps per iteration in this entry)
            rewards = rewards.copy()
            rewards[1] = np.nan
        return obs, rewards, dones, infos

    monkeypatch.setattr(CooperativeNavigationAgentVecEnv, "step_wait", poisoned)
    conf = os.path.join(os.path.dirname(__file__), "..", "zoo_configs", "lapg.yml")
    code = main(["train", "--algo", "lapg", "--env", "coopnav-multiagent-M2", "-conf", conf, "-n", "2000",
                 "-f", str(tmp_path), "--log-every", "0", "--checkpoint-freq", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "non-finite reward of learner 1 at iteration 3" in err[0], err
    run = tmp_path / "coopnav-multiagent-M2" / "lapg-gpomdp" / "seed0"
    checkpoint = LAPG.load(run / "checkpoint.zip")
    assert checkpoint.communication.n_iterations == 2 and th.isfinite(checkpoint.parameter_vector()).all()
    assert not (run / "model.zip").exists()

"""The example of docs/api.md ("Adding a rule"): a new rule is a subclass of CommunicationRule, and an algorithm is
a subclass of AggregatedPolicyGradient that names it. Nothing else changes: train(), save/load and the ledger work
with it as they do with LAPG's rule. The example is included in the docs from this file, between the markers."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

# --- example: start
from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.common.rules import CommunicationRule


class EveryOther(CommunicationRule):
    """Every learner uploads at iterations 1, 3, 5, ... and none in between (a toy that shows the extension points).

    Its memory, the number of iterations so far, is broadcast with θ^k as plain numbers (state_dict), so a torchrun
    learner sees the controller's count and the model file keeps it.
    """

    HYPERPARAMETERS = ("period",)  # attributes of the rule that the algorithm exposes and saves

    def __init__(self, n_learners: int, period: int = 2) -> None:
        super().__init__(n_learners)
        self.period = period
        self.rounds = np.zeros(1)

    @classmethod
    def validate(cls, values: dict) -> dict:
        period = values.get("period", 2)
        if not isinstance(period, int) or period < 1:
            raise ValueError(f"period={period!r} is invalid: it must be an integer >= 1")
        return {"period": period}

    def threshold(self, learning_rate: float, sigma2: np.ndarray) -> np.ndarray:
        silent = self.rounds[0] % self.period != 0
        return np.full(np.shape(sigma2), np.inf if silent else -np.inf)

    def observe_round(self, uploaded: np.ndarray, step_sq_norm: float, direction_sq_norm: float) -> None:
        self.rounds = self.rounds + 1

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"rounds": self.rounds.copy()}


class EveryOtherPG(AggregatedPolicyGradient):
    """Distributed PG whose learners upload every ``period``-th iteration."""

    rule_class = EveryOther
# --- example: end


def test_the_example_rule_trains_saves_and_resumes(tmp_path) -> None:
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    model = EveryOtherPG("MlpPolicy", env, n_steps=50, n_episodes=None, seed=0).learn(50 * 3 * 5)
    uploads = model.communication.uploads
    np.testing.assert_array_equal(uploads.all(axis=1), [True, False, True, False, True])
    assert not uploads[1::2].any() and model.rule.rounds[0] == 5
    model.save(tmp_path / "every_other")
    loaded = EveryOtherPG.load(tmp_path / "every_other", env=env, trusted=True)
    assert loaded.rule.rounds[0] == 5 and loaded.rule.period == 2
    loaded.learn(50 * 3, reset_num_timesteps=False)
    assert not loaded.communication.uploads[-1].any()  # iteration 6: silent, as the count says
    loaded.learn(50 * 3, reset_num_timesteps=False)
    assert loaded.communication.uploads[-1].all()


def test_the_example_rules_hyperparameter_is_one_value(tmp_path) -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = EveryOtherPG("MlpPolicy", env, n_steps=50, n_episodes=None, seed=0)
    model.save(tmp_path / "m")
    loaded = EveryOtherPG.load(tmp_path / "m", env=env, custom_objects={"period": 3}, trusted=True)
    assert loaded.rule.period == 3
    loaded.learn(50 * 2 * 4)
    np.testing.assert_array_equal(loaded.communication.uploads.all(axis=1), [True, False, False, True])

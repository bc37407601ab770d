"""Invalid hyper-parameters and inputs raise ValueError naming the argument and the allowed range."""

import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(learning_rate=0.0), "learning_rate=0.0"),
        (dict(learning_rate=-1.0), "learning_rate=-1.0"),
        (dict(D=0), "D=0"),
        (dict(D=2.5), "D=2.5"),
        (dict(xi=-0.1), "xi=-0.1"),
        (dict(estimator="ppo"), "estimator='ppo'"),
        (dict(n_steps=0), "n_steps=0"),
        (dict(gamma=1.5), "gamma=1.5"),
        (dict(sigma2="huge"), "sigma2='huge'"),
        (dict(sigma2=-1.0), "sigma2=-1.0"),
        (dict(sigma2_coef=float("nan")), "sigma2_coef=nan"),
        (dict(setting="federated"), "setting='federated'"),
        (dict(n_envs=0), "n_envs=0"),
    ],
)
def test_bad_hyper_parameters(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        LAPG("MlpPolicy", "CartPole-v1", **kwargs)


def test_distpg_bad_estimator() -> None:
    with pytest.raises(ValueError, match="allowed values are"):
        DistPG("MlpPolicy", "CartPole-v1", estimator="natural")


def test_n_envs_must_match_vec_env() -> None:
    with pytest.raises(ValueError, match="n_envs=3 does not match"):
        LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), n_envs=3)


def test_env_id_makes_n_envs_learners() -> None:
    assert LAPG("MlpPolicy", "CartPole-v1", n_envs=3).n_learners == 3
    assert DistPG("MlpPolicy", "CartPole-v1").n_learners == 5


def test_multi_agent_setting_needs_grouped_env() -> None:
    with pytest.raises(ValueError, match="agent-grouped VecEnv"):
        LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), setting="multi_agent")
    with pytest.raises(ValueError, match="agent-grouped VecEnv"):
        LAPG("MultiAgentPolicy", make_vec_env("CartPole-v1", n_envs=2))

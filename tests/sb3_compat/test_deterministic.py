# Ported from Stable-Baselines3 2.9.2, tests/test_deterministic.py (MIT licence, see tests/sb3_compat/README.md).
# The algorithms are swapped for LAPG and DistPG, A2C/PPO-only keywords and off-policy-only tests dropped;
# every other change is marked "sb3-lapg:".
import pytest

from sb3_lapg import LAPG, DistPG

N_STEPS_TRAINING = 500
SEED = 0


@pytest.mark.parametrize("algo", [LAPG, DistPG])
def test_deterministic_training_common(algo):
    results = [[], []]
    rewards = [[], []]
    # Smaller network
    kwargs = {"policy_kwargs": dict(net_arch=[64])}
    env_id = "Pendulum-v1"
    kwargs.update({"n_steps": 50})  # sb3-lapg: as PPO's n_steps=64, several iterations in N_STEPS_TRAINING (5 envs)

    for i in range(2):
        # sb3-lapg: n_envs=1, A2C's one env (an env id gives LAPG 5 learners, differences.ENV_ID_ENVS)
        model = algo("MlpPolicy", env_id, seed=SEED, n_envs=1, **kwargs)
        model.learn(N_STEPS_TRAINING)
        env = model.get_env()
        obs = env.reset()
        for _ in range(100):
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, _, _ = env.step(action)
            results[i].append(action)
            rewards[i].append(reward)
    assert sum(results[0]) == sum(results[1]), results
    assert sum(rewards[0]) == sum(rewards[1]), rewards

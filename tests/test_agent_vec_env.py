"""AgentVecEnv (PettingZoo ParallelEnv copies -> SB3 VecEnv over agents) and its vectorised fast path.

References: independent mpe2 simple_spread (v4 or v3) copies stepped by hand, and AgentVecEnv over our ParallelEnv
for the fast path (the ParallelEnv itself is checked against mpe2 in test_cooperative_navigation.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from mpe2 import simple_adversary_v3
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers.agent_vec_env import AgentVecEnv
from tests.mpe2_reference import simple_spread

B, N, T = 3, 3, 6


def _mpe_fns(n_copies: int = B, **kwargs):
    return [lambda: simple_spread.parallel_env(N=N, max_cycles=T, **kwargs) for _ in range(n_copies)]


def test_grouping_attributes() -> None:
    venv = AgentVecEnv(_mpe_fns())
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == B * N and venv.n_copies == B and venv.n_agents == N
    assert venv.agents == ["agent_0", "agent_1", "agent_2"]
    np.testing.assert_array_equal(venv.copy_index, [0, 0, 0, 1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(venv.agent_index, [0, 1, 2, 0, 1, 2, 0, 1, 2])
    assert [venv.copy_of(i) for i in range(9)] == list(venv.copy_index)
    assert [venv.agent_of(i) for i in range(9)] == list(venv.agent_index)
    assert venv.env_index(2, "agent_1") == 7 == venv.env_index(2, 1)
    np.testing.assert_array_equal(venv.indices_of_copy(1), [3, 4, 5])
    np.testing.assert_array_equal(venv.indices_of_agent("agent_2"), [2, 5, 8])
    assert venv.observation_space == simple_spread.parallel_env(N=N).observation_space("agent_0")


@pytest.mark.parametrize("continuous", [False, True])
def test_matches_independent_mpe2_copies_across_auto_resets(continuous: bool) -> None:
    venv = AgentVecEnv(_mpe_fns(continuous_actions=continuous))
    refs = [fn() for fn in _mpe_fns(continuous_actions=continuous)]
    assert venv.seed(40) == [40, 40, 40, 41, 41, 41, 42, 42, 42]
    obs = venv.reset()
    ref_obs = [r.reset(seed=40 + c)[0] for c, r in enumerate(refs)]
    np.testing.assert_array_equal(obs, np.stack([o[a] for o in ref_obs for a in refs[0].possible_agents]))
    returns = np.zeros(B * N)
    rng = np.random.default_rng(0)
    for t in range(2 * T + 2):
        if continuous:
            actions = rng.uniform(0, 1, (B * N, 5)).astype(np.float32)
        else:
            actions = rng.integers(0, 5, B * N)
        obs, rew, done, infos = venv.step(actions)
        end = (t + 1) % T == 0
        for c, ref in enumerate(refs):
            acts = {a: actions[c * N + j] for j, a in enumerate(ref.possible_agents)}
            o, r, term, trunc, _ = ref.step(acts)
            for j, a in enumerate(ref.possible_agents):
                i = c * N + j
                assert rew[i] == pytest.approx(r[a], abs=1e-6)
                returns[i] += r[a]
                assert done[i] == (term[a] or trunc[a]) == end
                assert infos[i]["TimeLimit.truncated"] == (trunc[a] and not term[a]) == end
                if end:
                    np.testing.assert_array_equal(infos[i]["terminal_observation"], o[a])
                    assert infos[i]["episode"]["l"] == T
                    assert infos[i]["episode"]["r"] == pytest.approx(returns[i], abs=1e-5)
                    returns[i] = 0.0
                else:
                    assert "terminal_observation" not in infos[i] and "episode" not in infos[i]
                    np.testing.assert_array_equal(obs[i], o[a])
            if end:
                assert ref.agents == []
                o, _ = ref.reset()  # continues the copy's generator, as the same-step auto-reset must
                np.testing.assert_array_equal(obs[c * N : (c + 1) * N], np.stack([o[a] for a in ref.possible_agents]))


def test_seed_determinism() -> None:
    def rollout(seed: int) -> np.ndarray:
        venv = AgentVecEnv(_mpe_fns())
        venv.seed(seed)
        out = [venv.reset()]
        rng = np.random.default_rng(1)
        for _ in range(T + 2):
            out.append(venv.step(rng.integers(0, 5, B * N))[0])
        return np.stack(out)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_attribute_access_and_wrapping() -> None:
    venv = AgentVecEnv(_mpe_fns())
    assert venv.get_attr("max_cycles") == [T] * 9
    assert venv.get_attr("possible_agents", indices=4) == [["agent_0", "agent_1", "agent_2"]]
    venv.seed(0)
    venv.reset()
    states = venv.env_method("state", indices=[0, 1, 5])
    assert len(states) == 3 and np.array_equal(states[0], states[1]) and not np.array_equal(states[0], states[2])
    venv.set_attr("tag", "x", indices=[3])
    assert venv.get_attr("tag", indices=[4]) == ["x"]  # same copy
    assert not venv.has_attr("tag")  # copies 0 and 2 do not have it
    assert venv.env_is_wrapped(Monitor) == [True] * 9
    assert venv.env_is_wrapped(simple_spread.raw_env, indices=[0]) == [True]
    with pytest.warns(UserWarning, match="already wrapped with a `Monitor`"):
        VecMonitor(venv)


def test_options_per_copy() -> None:
    venv = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2)
    venv.set_options([{}, {}, {"spawn_low": 5.0, "spawn_high": 6.0}, {"spawn_low": 5.0, "spawn_high": 6.0}])
    venv.reset()
    assert np.all(venv.get_attr("spawn_low", indices=[2])[0] == 5.0)
    assert np.all(venv.get_attr("spawn_low", indices=[0])[0] == -1.0)
    venv.set_options([{"spawn_low": 5.0}, {"spawn_low": 4.0}, {}, {}])
    with pytest.raises(ValueError, match="different options to the agents of copy 0"):
        venv.reset()


def test_validation() -> None:
    with pytest.raises(ValueError, match="share one observation space and one action space"):
        AgentVecEnv([lambda: simple_adversary_v3.parallel_env()])
    env = simple_spread.parallel_env(N=2)
    with pytest.raises(ValueError, match="distinct ParallelEnv instances"):
        AgentVecEnv([env, env])
    with pytest.raises(ValueError, match="non-empty sequence"):
        AgentVecEnv([])
    with pytest.raises(ValueError, match="same possible_agents"):
        AgentVecEnv([lambda: simple_spread.parallel_env(N=2), lambda: simple_spread.parallel_env(N=3)])
    venv = AgentVecEnv([lambda: simple_spread.parallel_env(N=2)])
    with pytest.raises(ValueError, match="leading dimension num_envs=2"):
        venv.step(np.zeros(3, dtype=np.int64))


# ---------------------------------------------------------------------------- fast path
@pytest.mark.parametrize(
    "kwargs",
    [
        {"reward": "lapg", "reward_coefs": [1.0, 0.5, 0.1]},
        {"reward": "lapg", "continuous_actions": True, "collision_penalty": 2.0},
        {"reward": "simple_spread", "local_ratio": 0.3},
        {"reward": "simple_spread", "continuous_actions": True},
    ],
)
def test_fast_path_equals_agent_vec_env_over_parallel_envs(kwargs: dict) -> None:
    kwargs = {"N": N, "max_cycles": T, **kwargs}
    fast = cooperative_navigation_v0.agent_vec_env(n_copies=4, **kwargs)
    slow = AgentVecEnv([lambda: cooperative_navigation_v0.parallel_env(**kwargs) for _ in range(4)])
    for attr in ("num_envs", "n_copies", "n_agents", "agents", "observation_space", "action_space"):
        assert getattr(fast, attr) == getattr(slow, attr), attr
    np.testing.assert_array_equal(fast.copy_index, slow.copy_index)
    np.testing.assert_array_equal(fast.agent_index, slow.agent_index)
    assert fast.seed(11) == slow.seed(11)
    np.testing.assert_array_equal(fast.reset(), slow.reset())
    slow.action_space.seed(2)
    for _ in range(2 * T + 3):
        actions = np.stack([slow.action_space.sample() for _ in range(fast.num_envs)])
        obs, rew, done, infos = fast.step(actions)
        obs_s, rew_s, done_s, infos_s = slow.step(actions)
        np.testing.assert_array_equal(obs, obs_s)
        np.testing.assert_array_equal(rew, rew_s)
        np.testing.assert_array_equal(done, done_s)
        for info, ref in zip(infos, infos_s, strict=True):
            assert set(info) == set(ref)
            assert info["TimeLimit.truncated"] == ref["TimeLimit.truncated"]
            if "episode" in ref:
                np.testing.assert_array_equal(info["terminal_observation"], ref["terminal_observation"])
                assert (info["episode"]["r"], info["episode"]["l"]) == (ref["episode"]["r"], ref["episode"]["l"])
    assert fast.get_attr("max_cycles") == slow.get_attr("max_cycles")
    assert fast.env_is_wrapped(Monitor) == slow.env_is_wrapped(Monitor)
    np.testing.assert_array_equal(
        fast.env_method("get_state", indices=[5])[0]["agent_pos"], slow.envs[1].core.get_state(0)["agent_pos"]
    )


def test_fast_path_trains_with_sb3() -> None:
    venv = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=10)
    model = PPO("MlpPolicy", venv, n_steps=10, batch_size=20, n_epochs=1, seed=0, device="cpu")
    model.learn(80)
    assert len(model.ep_info_buffer) >= 8 and all(ep["l"] == 10 for ep in model.ep_info_buffer)

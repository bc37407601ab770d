"""Cooperative Navigation: parity with mpe2's simple_spread (v4, or v3 on mpe2 1.1), the LAPG reward mode, and the
Gymnasium/SB3 checkers.

References are independent of the code under test: mpe2 trajectories, plain-Python recomputations from mpe2's
world state, Gymnasium / SB3 checkers and SB3's DummyVecEnv + Monitor. PettingZoo's own test suite, the AEC env and
the render modes are in test_pettingzoo_api.py.
"""

from __future__ import annotations

import inspect
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import A2C
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_lapg.envs import COOPERATIVE_NAVIGATION_ID, cooperative_navigation_v0, register_envs
from sb3_lapg.envs.cooperative_navigation.checks import MPE2_FIXED_OPTIONS, MPE2_RENDER_ONLY_OPTIONS
from tests.mpe2_reference import MPE2_VERSION, SIMPLE_SPREAD_NAME, simple_spread


@pytest.fixture(autouse=True)
def _headless_pygame(monkeypatch: pytest.MonkeyPatch) -> None:
    """Gymnasium's render check opens the "human" window: draw it with SDL's off-screen driver."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")


# ---------------------------------------------------------------------------- helpers
def _toward_origin(p: np.ndarray) -> int:
    """Discrete action pushing an agent toward the origin (makes agents meet, so contacts are exercised)."""
    if abs(p[0]) > abs(p[1]):
        return 1 if p[0] > 0 else 2
    return 3 if p[1] > 0 else 4


def _mpe_world(ref):
    return ref.unwrapped.world


def _mpe_positions(ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Copies (mpe2 updates its arrays in place) of agent positions, velocities and landmark positions."""
    w = _mpe_world(ref)
    return (
        np.array([a.state.p_pos for a in w.agents]),
        np.array([a.state.p_vel for a in w.agents]),
        np.array([lm.state.p_pos for lm in w.landmarks]),
    )


def _actions(rng: np.random.Generator, ref, agents: list[str], continuous: bool) -> dict:
    w = _mpe_world(ref)
    if continuous:
        acts = {}
        for i, a in enumerate(agents):
            u = rng.uniform(0, 1, 5).astype(np.float32)
            if rng.random() < 0.5:  # bias toward the origin
                d = _toward_origin(w.agents[i].state.p_pos)
                u[d] = 1.0
            acts[a] = u
        return acts
    return {
        a: _toward_origin(w.agents[i].state.p_pos) if rng.random() < 0.6 else int(rng.integers(5))
        for i, a in enumerate(agents)
    }


def _n_contacts(pos: np.ndarray) -> int:
    d = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1))
    return int(((d < 0.3).sum() - len(pos)) // 2)


# ---------------------------------------------------------------------------- parity with mpe2
@pytest.mark.parametrize("N", [2, 3, 5])
@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("local_ratio", [0.5, 0.2])
def test_simple_spread_parity_with_mpe2(N: int, continuous: bool, local_ratio: float) -> None:
    contacts = 0
    for seed in (3, 11):
        ours = cooperative_navigation_v0.parallel_env(
            N=N, reward="simple_spread", local_ratio=local_ratio, continuous_actions=continuous
        )
        ref = simple_spread.parallel_env(N=N, local_ratio=local_ratio, continuous_actions=continuous)
        obs, _ = ours.reset(seed=seed)
        obs_ref, _ = ref.reset(seed=seed)
        # initial state: what mpe2 drew, and what default_rng(seed) draws (agents first, then landmarks)
        pos_ref, vel_ref, lm_ref = _mpe_positions(ref)
        rng_check = np.random.default_rng(seed)
        np.testing.assert_array_equal(pos_ref, rng_check.uniform(-1, 1, (N, 2)))
        np.testing.assert_array_equal(lm_ref, rng_check.uniform(-1, 1, (N, 2)))
        state = ours.core.get_state(0)
        np.testing.assert_array_equal(state["agent_pos"], pos_ref)
        np.testing.assert_array_equal(state["landmark_pos"], lm_ref)
        assert ours.observation_space("agent_0") == ref.observation_space("agent_0")
        assert ours.action_space("agent_0") == ref.action_space("agent_0")
        for a in ref.possible_agents:
            np.testing.assert_allclose(obs[a], obs_ref[a], rtol=0, atol=1e-5)
        rng = np.random.default_rng(seed + 100)
        steps = 0
        while ref.agents:
            acts = _actions(rng, ref, ref.agents, continuous)
            obs, rew, term, trunc, _ = ours.step(acts)
            obs_ref, rew_ref, term_ref, trunc_ref, _ = ref.step(acts)
            steps += 1
            assert set(obs) == set(obs_ref)
            for a in obs_ref:
                np.testing.assert_allclose(obs[a], obs_ref[a], rtol=0, atol=1e-5)
                assert obs[a].dtype == obs_ref[a].dtype == np.float32
                assert rew[a] == pytest.approx(rew_ref[a], abs=1e-5)
            assert term == term_ref and trunc == trunc_ref
            pos_ref, vel_ref, _ = _mpe_positions(ref)
            np.testing.assert_allclose(ours.core.agent_pos[0], pos_ref, rtol=0, atol=1e-10)
            np.testing.assert_allclose(ours.core.agent_vel[0], vel_ref, rtol=0, atol=1e-10)
            contacts += _n_contacts(pos_ref)
        assert steps == 25 and ours.agents == [] and ref.agents == []
    assert contacts > 0, "the episodes should exercise the contact force and the collision penalty"


#: constructor arguments of mpe2's simple_spread that this package implements under the same name
OWN_ARGUMENTS = {"N", "local_ratio", "max_cycles", "continuous_actions", "render_mode"}
#: a value other than mpe2's default for each fixed option: one mpe2 itself accepts
OTHER_VALUE = {bool: lambda d: not d, str: lambda d: "masked", type(None): lambda d: 1}


def _mpe2_options() -> dict[str, object]:
    """The installed mpe2's simple_spread options that are not ours, with mpe2's defaults (read off its signature, so
    an option a new mpe2 adds shows up here)."""
    params = inspect.signature(simple_spread.raw_env.__init__).parameters
    return {n: p.default for n, p in params.items() if n != "self" and n not in OWN_ARGUMENTS}


def test_every_mpe2_option_is_known_and_fixed_at_mpe2s_default() -> None:
    options = _mpe2_options()
    unknown = set(options) - set(MPE2_FIXED_OPTIONS) - set(MPE2_RENDER_ONLY_OPTIONS)
    assert not unknown, (f"mpe2 {MPE2_VERSION} ({SIMPLE_SPREAD_NAME}) has options the package neither implements "
                         f"nor refuses: {unknown}")
    for name, default in options.items():
        if name in MPE2_RENDER_ONLY_OPTIONS:  # any value: mpe2's drawing only
            assert isinstance(default, MPE2_RENDER_ONLY_OPTIONS[name]), (name, default)
        else:
            assert MPE2_FIXED_OPTIONS[name][0] == default, (name, default)
    if SIMPLE_SPREAD_NAME == "simple_spread_v4":  # v4's new partial-observability options are among them
        assert {"radius", "knn_mode", "terminate_on_success"} <= set(options)


@pytest.mark.parametrize("name", sorted(MPE2_FIXED_OPTIONS))
def test_an_mpe2_option_other_than_its_default_is_refused_by_name(name: str) -> None:
    fixed = MPE2_FIXED_OPTIONS[name][0]
    other = 0.5 if name == "radius" else OTHER_VALUE[type(fixed)](fixed)
    message = rf"^{name}={other!r} is not supported: cooperative_navigation_v0 reproduces mpe2's simple_spread with "
    for make in (cooperative_navigation_v0.parallel_env, cooperative_navigation_v0.env,
                 cooperative_navigation_v0.vec_env, cooperative_navigation_v0.agent_vec_env):
        with pytest.raises(ValueError, match=message) as info:
            make(N=2, **{name: other})
        assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match=message):
        gym.make(COOPERATIVE_NAVIGATION_ID, N=2, **{name: other})
    if name in _mpe2_options():  # mpe2 itself takes that value: it is a real option, not a typo
        simple_spread.parallel_env(N=2, **{name: other}).reset(seed=0)


@pytest.mark.parametrize("value", [False, True])
def test_a_render_only_mpe2_option_is_taken_at_either_value(value: bool) -> None:
    """mpe2's dynamic_rescaling changes only mpe2's drawing (its default changed between 1.1.0 and 1.1.1): either value
    gives the same world and the same picture here, and a non-bool is refused by name."""
    plain = cooperative_navigation_v0.parallel_env(N=2, render_mode="rgb_array")
    given = cooperative_navigation_v0.parallel_env(N=2, render_mode="rgb_array", dynamic_rescaling=value)
    assert np.array_equal(plain.reset(seed=1)[0]["agent_0"], given.reset(seed=1)[0]["agent_0"])
    assert np.array_equal(plain.render(), given.render())
    with pytest.raises(ValueError, match=r"^dynamic_rescaling='yes' is invalid: it must be a bool"):
        cooperative_navigation_v0.parallel_env(N=2, dynamic_rescaling="yes")


def test_an_unknown_keyword_is_still_a_type_error() -> None:
    with pytest.raises(TypeError, match="unexpected keyword argument 'terminate_on_sucess'"):
        cooperative_navigation_v0.parallel_env(N=2, terminate_on_sucess=True)


@pytest.mark.parametrize("continuous", [False, True])
def test_parity_with_mpe2_given_its_options_at_their_defaults(continuous: bool) -> None:
    """Every mpe2 option passed explicitly at its default, to both: the same episode, truncated (never terminated)
    on the last cycle in v3 and v4 alike (v4 gives success precedence only with terminate_on_success=True)."""
    options = _mpe2_options()
    ours = cooperative_navigation_v0.parallel_env(N=3, reward="simple_spread", continuous_actions=continuous,
                                                  max_cycles=8, **options)
    ref = simple_spread.parallel_env(N=3, continuous_actions=continuous, max_cycles=8, **options)
    obs, _ = ours.reset(seed=5)
    obs_ref, _ = ref.reset(seed=5)
    rng = np.random.default_rng(0)
    for step in range(8):
        acts = _actions(rng, ref, ref.agents, continuous)
        obs, rew, term, trunc, _ = ours.step(acts)
        obs_ref, rew_ref, term_ref, trunc_ref, _ = ref.step(acts)
        for a in obs_ref:
            np.testing.assert_allclose(obs[a], obs_ref[a], rtol=0, atol=1e-5)
            assert rew[a] == pytest.approx(rew_ref[a], abs=1e-5)
        assert term == term_ref and trunc == trunc_ref
        assert not any(term.values()) and all(trunc.values()) == (step == 7)


def test_first_step_moves_nobody_and_velocity_follows_mpe2_integration() -> None:
    env = cooperative_navigation_v0.parallel_env(N=2, reward="simple_spread")
    env.reset(seed=0)
    env.core.set_state(0, {"agent_pos": [[-0.5, 0.0], [0.5, 0.0]], "landmark_pos": [[0.0, 0.5], [0.0, -0.5]]})
    env.step({"agent_0": 2, "agent_1": 0})  # agent_0 pushes right
    np.testing.assert_array_equal(env.core.agent_pos[0], [[-0.5, 0.0], [0.5, 0.0]])  # old velocity 0
    np.testing.assert_allclose(env.core.agent_vel[0, 0], [5.0 * 0.1, 0.0], atol=1e-12)  # u = 5, dt = 0.1
    env.step({"agent_0": 0, "agent_1": 0})
    np.testing.assert_allclose(env.core.agent_pos[0, 0], [-0.5 + 0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(env.core.agent_vel[0, 0], [0.5 * 0.75, 0.0], atol=1e-12)  # damping 0.25


# ---------------------------------------------------------------------------- LAPG reward mode
def _expected_lapg(ref, coefs: np.ndarray, penalty: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent LAPG rewards and observations recomputed with plain loops from mpe2's world."""
    w = _mpe_world(ref)
    agents, landmarks = w.agents, w.landmarks
    rewards, observations = [], []
    for m, ag in enumerate(agents):
        dist = np.sqrt(np.sum(np.square(ag.state.p_pos - landmarks[m].state.p_pos)))
        overlaps = sum(
            1
            for j, other in enumerate(agents)
            if j != m and np.sqrt(np.sum(np.square(ag.state.p_pos - other.state.p_pos))) < ag.size + other.size
        )
        rewards.append(coefs[m] * (-dist - penalty * overlaps))
        others = [o for j, o in enumerate(agents) if j != m]
        observations.append(
            np.concatenate(
                [ag.state.p_vel, ag.state.p_pos, landmarks[m].state.p_pos - ag.state.p_pos]
                + [lm.state.p_pos - ag.state.p_pos for lm in landmarks]
                + [o.state.p_pos - ag.state.p_pos for o in others]
                + [o.state.p_vel for o in others]
            )
        )
    return np.array(rewards), np.array(observations, dtype=np.float32)


@pytest.mark.parametrize("N", [2, 5])
def test_lapg_rewards_and_observations_match_a_recomputation_from_mpe2(N: int) -> None:
    coefs = np.linspace(1.0, 0.2, N)
    ours = cooperative_navigation_v0.parallel_env(N=N, reward="lapg", reward_coefs=coefs, collision_penalty=0.7)
    ref = simple_spread.parallel_env(N=N)
    assert ours.observation_space("agent_0").shape == (6 * N + 2,)
    obs, _ = ours.reset(seed=5)
    ref.reset(seed=5)
    _, exp_obs = _expected_lapg(ref, coefs, 0.7)
    np.testing.assert_allclose(np.stack([obs[a] for a in ours.possible_agents]), exp_obs, atol=1e-6)
    rng = np.random.default_rng(1)
    penalised = 0
    while ref.agents:
        acts = _actions(rng, ref, ref.agents, False)
        obs, rew, *_ = ours.step(acts)
        ref.step(acts)
        exp_rew, exp_obs = _expected_lapg(ref, coefs, 0.7)
        np.testing.assert_allclose([rew[a] for a in ours.possible_agents], exp_rew, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.stack([obs[a] for a in ours.possible_agents]), exp_obs, rtol=0, atol=1e-5)
        unpenalised = -np.sqrt(((ours.core.agent_pos[0] - ours.core.landmark_pos[0]) ** 2).sum(-1)) * coefs
        penalised += int(np.sum(~np.isclose(exp_rew, unpenalised)))
    assert penalised > 0, "some steps should carry a collision penalty"


@pytest.mark.parametrize(
    "coefs",
    [[1.0, 2.0], [1.0, 0.0, 1.0], [1.0, -1.0, 1.0], [1.0, np.inf, 1.0], [1.0, np.nan, 1.0], "abc", [[1, 1, 1]]],
)
def test_reward_coefs_validation(coefs) -> None:
    pattern = r"reward_coefs=.* is invalid: it must be None or a sequence of 3 finite numbers > 0"
    with pytest.raises(ValueError, match=pattern):
        cooperative_navigation_v0.parallel_env(N=3, reward_coefs=coefs)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"N": 0}, r"N=0 is invalid: it must be an integer in \[1, 256\]"),
        ({"N": 2.5}, r"N=2.5 is invalid: it must be an integer in \[1, 256\]"),
        ({"N": True}, r"N=True is invalid: it must be an integer in \[1, 256\]"),
        ({"reward": "dense"}, r"reward='dense' is invalid: allowed values are \['lapg', 'simple_spread'\]"),
        ({"local_ratio": 1.5}, r"local_ratio=1.5 is invalid: it must be a finite number in \[0, 1\]"),
        ({"local_ratio": "0.5"}, r"local_ratio='0.5' is invalid: it must be a finite number in \[0, 1\]"),
        ({"max_cycles": 0}, r"max_cycles=0 is invalid: it must be an integer >= 1"),
        ({"collision_penalty": -1}, r"collision_penalty=-1 is invalid: it must be a finite number in \[0, inf\]"),
        ({"render_mode": "ansi"}, r"render_mode='ansi' is invalid: allowed values are \[None, .*'rgb_array'\]"),
        ({"spawn_low": 1.0, "spawn_high": 1.0}, r"spawn_low must be < spawn_high"),
        ({"spawn_low": "x"}, r"spawn_low='x' is invalid: it must be a finite number or a pair"),
        ({"continuous_actions": "yes"}, r"continuous_actions='yes' is invalid: it must be True or False"),
    ],
)
def test_argument_validation(kwargs: dict, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        cooperative_navigation_v0.parallel_env(**kwargs)
    with pytest.raises(ValueError, match=pattern):
        cooperative_navigation_v0.vec_env(n_envs=2, **kwargs)


def test_bad_actions_are_rejected() -> None:
    env = cooperative_navigation_v0.parallel_env(N=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"discrete actions must be integers in \[0, 5\)"):
        env.step({"agent_0": 5, "agent_1": 0})
    with pytest.raises(ValueError, match="missing"):
        env.step({"agent_0": 1})


# ---------------------------------------------------------------------------- Gymnasium id
@pytest.mark.parametrize("continuous", [False, True])
def test_gymnasium_and_sb3_checkers(continuous: bool) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        gym_check_env(gym.make(COOPERATIVE_NAVIGATION_ID, N=3, continuous_actions=continuous).unwrapped)
        gym_check_env(
            gym.make(COOPERATIVE_NAVIGATION_ID, N=2, render_mode="rgb_array").unwrapped, skip_render_check=False
        )
        sb3_check_env(gym.make(COOPERATIVE_NAVIGATION_ID, N=3, continuous_actions=continuous), warn=True)


def test_register_envs_is_idempotent() -> None:
    register_envs()
    register_envs()
    spec = gym.spec(COOPERATIVE_NAVIGATION_ID)
    assert spec.entry_point == "sb3_lapg.envs.cooperative_navigation.gym_env:CooperativeNavigationEnv"
    assert sum(env_id == COOPERATIVE_NAVIGATION_ID for env_id in gym.registry) == 1


_FRESH_INTERPRETER = """
import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env

ID = "sb3_lapg/CooperativeNavigation-v0"
assert ID not in gym.registry, "registered before anything of sb3_lapg was imported"
env = gym.make("sb3_lapg:" + ID, N=2)  # Gymnasium's module:id form imports sb3_lapg, which registers the id
assert type(env.unwrapped).__name__ == "CooperativeNavigationEnv" and env.unwrapped.N == 2
assert make_vec_env(ID, n_envs=2, env_kwargs={"N": 4}).observation_space.shape == (24,)
print("ok")
"""


def test_gymnasium_finds_the_id_from_a_fresh_interpreter_outside_the_repository(tmp_path: Path) -> None:
    repo = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH")) if p)}
    done = subprocess.run(
        [sys.executable, "-c", _FRESH_INTERPRETER], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


@pytest.mark.parametrize("continuous", [False, True])
def test_gym_env_is_the_joint_view_of_mpe2(continuous: bool) -> None:
    N = 3
    env = gym.make(COOPERATIVE_NAVIGATION_ID, N=N, reward="simple_spread", continuous_actions=continuous)
    ref = simple_spread.parallel_env(N=N, continuous_actions=continuous)
    assert env.action_space == (gym.spaces.Box(0, 1, (5 * N,)) if continuous else gym.spaces.MultiDiscrete([5] * N))
    obs, _ = env.reset(seed=9)
    ref.reset(seed=9)
    rng = np.random.default_rng(0)
    for t in range(25):
        np.testing.assert_allclose(obs, np.concatenate([x.ravel() for x in _mpe_positions(ref)]), atol=1e-6)
        acts = _actions(rng, ref, ref.possible_agents, continuous)
        joint = np.concatenate([np.ravel(acts[a]) for a in ref.possible_agents])
        obs, reward, terminated, truncated, info = env.step(joint)
        _, rew_ref, *_ = ref.step(acts)
        expected = [rew_ref[a] for a in ref.possible_agents]
        np.testing.assert_allclose(info["agent_rewards"], expected, atol=1e-9)
        assert reward == pytest.approx(sum(expected), abs=1e-9)
        assert not terminated and truncated == (t == 24)


def test_spawn_options_change_the_initial_distribution_and_persist() -> None:
    env = gym.make(COOPERATIVE_NAVIGATION_ID, N=4)
    obs, _ = env.reset(seed=2, options={"spawn_low": 2.0, "spawn_high": [3.0, 4.0]})
    rng = np.random.default_rng(2)
    expected_agents = rng.uniform([2.0, 2.0], [3.0, 4.0], (4, 2))
    expected_landmarks = rng.uniform([2.0, 2.0], [3.0, 4.0], (4, 2))
    np.testing.assert_allclose(obs[:8], expected_agents.ravel(), atol=1e-6)
    np.testing.assert_allclose(obs[16:], expected_landmarks.ravel(), atol=1e-6)
    obs, _ = env.reset()  # no options: the box persists
    pos = obs[:8].reshape(4, 2)
    assert np.all((pos[:, 0] >= 2) & (pos[:, 0] <= 3) & (pos[:, 1] >= 2) & (pos[:, 1] <= 4))
    state = {"agent_pos": np.zeros((4, 2)) + [[0, 0], [1, 0], [0, 1], [1, 1]], "landmark_pos": np.ones((4, 2))}
    obs, _ = env.reset(options={"state": state})
    np.testing.assert_array_equal(obs[:8], state["agent_pos"].ravel())
    np.testing.assert_array_equal(obs[8:16], 0.0)
    with pytest.raises(ValueError, match="spawn_low must be < spawn_high"):
        env.reset(options={"spawn_low": 5.0})
    with pytest.raises(ValueError, match=r"state\['agent_pos'\] must be a finite array of shape \(4, 2\)"):
        env.reset(options={"state": {"agent_pos": np.zeros((3, 2)), "landmark_pos": np.zeros((4, 2))}})


# ---------------------------------------------------------------------------- native VecEnv
def _dummy(n_envs: int, **kwargs) -> DummyVecEnv:
    return DummyVecEnv([lambda: Monitor(gym.make(COOPERATIVE_NAVIGATION_ID, **kwargs)) for _ in range(n_envs)])


def _assert_infos_equal(infos: list[dict], infos_ref: list[dict]) -> None:
    for info, ref in zip(infos, infos_ref, strict=True):
        assert set(info) == set(ref)
        assert info["TimeLimit.truncated"] == ref["TimeLimit.truncated"]
        np.testing.assert_array_equal(info["agent_rewards"], ref["agent_rewards"])
        if "terminal_observation" in ref:
            np.testing.assert_array_equal(info["terminal_observation"], ref["terminal_observation"])
            assert info["episode"]["r"] == ref["episode"]["r"] and info["episode"]["l"] == ref["episode"]["l"]


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("reward", ["lapg", "simple_spread"])
def test_vec_env_equals_dummy_vec_env(continuous: bool, reward: str) -> None:
    kwargs = {"N": 3, "reward": reward, "continuous_actions": continuous, "max_cycles": 10, "reward_coefs": [1, 2, 3]}
    venv = cooperative_navigation_v0.vec_env(n_envs=4, **kwargs)
    ref = _dummy(4, **kwargs)
    assert isinstance(venv, VecEnv)
    assert venv.observation_space == ref.observation_space and venv.action_space == ref.action_space
    assert venv.seed(7) == ref.seed(7)
    # copy 1 gets its own initial-state box; it must survive the auto-resets
    options = [{}, {"spawn_low": 0.5, "spawn_high": 1.5}, {}, {}]
    venv.set_options(options)
    ref.set_options(options)
    np.testing.assert_array_equal(venv.reset(), ref.reset())
    ref.action_space.seed(0)
    for _ in range(35):
        actions = np.stack([ref.action_space.sample() for _ in range(4)])
        obs, rew, done, infos = venv.step(actions)
        obs_ref, rew_ref, done_ref, infos_ref = ref.step(actions)
        np.testing.assert_array_equal(obs, obs_ref)
        np.testing.assert_array_equal(rew, rew_ref)
        assert rew.dtype == rew_ref.dtype
        np.testing.assert_array_equal(done, done_ref)
        _assert_infos_equal(infos, infos_ref)
    assert done_ref.dtype == done.dtype
    np.testing.assert_array_equal(venv.get_attr("spawn_low"), ref.get_attr("spawn_low"))
    np.testing.assert_array_equal(
        venv.env_method("get_state", indices=[2])[0]["agent_pos"],
        ref.env_method("get_state", indices=[2])[0]["agent_pos"],
    )
    assert venv.env_is_wrapped(Monitor) == ref.env_is_wrapped(Monitor) == [True] * 4
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit) == ref.env_is_wrapped(gym.wrappers.TimeLimit)


def test_vec_env_attribute_access() -> None:
    venv = cooperative_navigation_v0.vec_env(n_envs=3, N=2, max_cycles=5, render_mode="rgb_array")
    assert venv.get_attr("max_cycles") == [5, 5, 5]
    assert venv.get_attr("N", indices=1) == [2]
    assert venv.has_attr("reward_coefs") and not venv.has_attr("no_such_attribute")
    venv.set_attr("spawn_low", [0.0, 0.5], indices=[2])
    venv.set_attr("spawn_high", [1.0, 1.0], indices=[2])
    venv.seed(0)
    obs = venv.reset()
    pos = obs[2, :4].reshape(2, 2)
    assert np.all(pos[:, 0] >= 0) and np.all(pos[:, 1] >= 0.5)
    venv.set_attr("my_flag", 3, indices=[0])
    assert venv.get_attr("my_flag", indices=[0]) == [3]
    images = venv.get_images()
    assert len(images) == 3 and images[0].shape == (256, 256, 3)
    assert venv.render().shape[-1] == 3
    with pytest.raises(ValueError, match="actions must have 6 entries"):
        venv.step(np.zeros((3, 3), dtype=np.int64))


def test_sb3_learns_on_the_vec_env_and_reads_its_episode_infos() -> None:
    venv = cooperative_navigation_v0.vec_env(n_envs=4, N=2, max_cycles=20)
    model = A2C("MlpPolicy", venv, n_steps=5, seed=0, device="cpu")
    model.learn(200)
    assert len(model.ep_info_buffer) >= 8 and all(ep["l"] == 20 for ep in model.ep_info_buffer)
    mean, _ = evaluate_policy(model, venv, n_eval_episodes=4, warn=False)
    assert np.isfinite(mean)

"""PettingZoo conventions of ``cooperative_navigation_v0``: PettingZoo's own test suite, the AEC env, the render modes.

PettingZoo's checkers (``pettingzoo.test``) and mpe2's own AEC env are the references. Every warning they raise is
an error here, except the two about infinite observation / state bounds, which mpe2's simple_spread raises too.
"""

from __future__ import annotations

import functools
import re
import sys
import types
import warnings
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import DependencyNotInstalled
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    performance_benchmark,
    render_test,
    seed_test,
    state_test,
)
from pettingzoo.utils.conversions import aec_to_parallel
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from sb3_lapg.envs import COOPERATIVE_NAVIGATION_ID, CooperativeNavigationParallelEnv, cooperative_navigation_v0
from tests.mpe2_reference import simple_spread

# discrete and continuous actions, both reward modes, N = 1 (no other agent), 2, 3 and 5
CONFIGS = [
    pytest.param({"N": 1}, id="N1-discrete-lapg"),
    pytest.param({"N": 2, "continuous_actions": True, "reward_coefs": [1.0, 0.5]}, id="N2-continuous-lapg"),
    pytest.param({"N": 3, "continuous_actions": True, "reward": "simple_spread"}, id="N3-continuous-simple_spread"),
    pytest.param({"N": 5, "reward": "simple_spread", "local_ratio": 0.2}, id="N5-discrete-simple_spread"),
]


@pytest.fixture(autouse=True)
def _strict_warnings(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """PettingZoo reports API problems as warnings: make them errors. ``"human"`` windows are drawn off-screen."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", r"(Agent's|Environment's) (minimum|maximum) (observation|state) space value")
        yield


# ---------------------------------------------------------------------------- PettingZoo's test suite
@pytest.mark.parametrize("kwargs", CONFIGS)
def test_api_test(kwargs: dict) -> None:
    api_test(cooperative_navigation_v0.env(**kwargs))


@pytest.mark.parametrize("kwargs", CONFIGS)
def test_parallel_api_test(kwargs: dict) -> None:
    parallel_api_test(cooperative_navigation_v0.parallel_env(**kwargs))


@pytest.mark.parametrize("kwargs", CONFIGS)
def test_seed_tests(kwargs: dict) -> None:
    seed_test(functools.partial(cooperative_navigation_v0.env, **kwargs))
    parallel_seed_test(functools.partial(cooperative_navigation_v0.parallel_env, **kwargs))


def test_max_cycles_test_on_the_module() -> None:
    max_cycles_test(cooperative_navigation_v0)  # the module itself, as PettingZoo's tests call it


@pytest.mark.parametrize("kwargs", CONFIGS)
def test_max_cycles_test(kwargs: dict) -> None:
    module = types.SimpleNamespace(
        env=functools.partial(cooperative_navigation_v0.env, **kwargs),
        parallel_env=functools.partial(cooperative_navigation_v0.parallel_env, **kwargs),
    )
    max_cycles_test(module)


@pytest.mark.parametrize("kwargs", CONFIGS)
def test_state_test(kwargs: dict) -> None:
    state_test(cooperative_navigation_v0.env(**kwargs), cooperative_navigation_v0.parallel_env(**kwargs))


@pytest.mark.parametrize("kwargs", [CONFIGS[0], CONFIGS[2]])  # each run waits for about 10 frames at 10 fps
def test_render_test(kwargs: dict) -> None:
    render_test(functools.partial(cooperative_navigation_v0.env, **kwargs))


def test_performance_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    performance_benchmark(cooperative_navigation_v0.env())  # runs for 5 s; reports, asserts no speed
    out = capsys.readouterr().out
    turns = re.search(r"([0-9.]+) turns per second", out)
    assert "Finished performance benchmark" in out and turns is not None and float(turns.group(1)) > 0
    with capsys.disabled():
        print(f"\n[cooperative_navigation_v0.env() performance_benchmark: {float(turns.group(1)):,.0f} turns/s]")


# ---------------------------------------------------------------------------- PettingZoo layout
def test_module_layout_follows_pettingzoo() -> None:
    assert set(cooperative_navigation_v0.__all__) == {"env", "parallel_env", "raw_env", "vec_env", "agent_vec_env"}
    raw_env = cooperative_navigation_v0.raw_env
    assert isinstance(raw_env, type) and issubclass(raw_env, AECEnv)
    raw = raw_env(N=2, max_cycles=7)
    assert isinstance(raw, AECEnv) and raw.max_cycles == 7 and raw.metadata["name"] == "cooperative_navigation_v0"
    assert isinstance(raw.unwrapped, CooperativeNavigationParallelEnv)
    aec = cooperative_navigation_v0.env(N=2)
    assert isinstance(aec, OrderEnforcingWrapper) and type(aec.env) is raw_env
    par = cooperative_navigation_v0.parallel_env(N=2)
    assert isinstance(par, ParallelEnv) and not isinstance(par, AECEnv)
    # PettingZoo's conversion gives back the native ParallelEnv instead of stepping it through the AEC API
    assert aec_to_parallel(aec) is aec.unwrapped
    assert par.observation_space("agent_1") is par.observation_space("agent_1")
    assert par.action_space("agent_1") is par.action_space("agent_1")
    assert par.possible_agents == aec.possible_agents == ["agent_0", "agent_1"]


def _last(env: AECEnv) -> tuple:
    obs, reward, terminated, truncated, info = env.last()
    return obs, float(reward), terminated, truncated, info


@pytest.mark.parametrize("continuous", [False, True])
def test_aec_env_matches_mpe2_turn_by_turn(continuous: bool) -> None:
    ours = cooperative_navigation_v0.env(N=3, reward="simple_spread", continuous_actions=continuous)
    ref = simple_spread.env(N=3, continuous_actions=continuous)
    ours.reset(seed=4)
    ref.reset(seed=4)
    rng = np.random.default_rng(0)
    turns = rewarded = 0
    for agent, agent_ref in zip(ours.agent_iter(), ref.agent_iter(), strict=True):
        assert agent == agent_ref
        obs, reward, terminated, truncated, info = _last(ours)
        obs_ref, reward_ref, terminated_ref, truncated_ref, info_ref = _last(ref)
        np.testing.assert_allclose(obs, obs_ref, rtol=0, atol=1e-5)
        assert reward == pytest.approx(reward_ref, abs=1e-9)
        assert (terminated, truncated, info) == (terminated_ref, truncated_ref, info_ref)
        rewarded += reward != 0
        if terminated or truncated:
            action = None
        elif continuous:
            action = rng.uniform(0, 1, 5).astype(np.float32)
        else:
            action = int(rng.integers(5))
        ours.step(action)
        ref.step(action)
        turns += 1
    assert turns == 3 * 25 + 3 and ours.agents == ref.agents == []  # 25 cycles, then one dead step per agent
    assert rewarded > 0


# ---------------------------------------------------------------------------- render modes
def _rgb_of_window() -> np.ndarray:
    import pygame

    return pygame.surfarray.array3d(pygame.display.get_surface()).swapaxes(0, 1)


@pytest.mark.parametrize("make", ["parallel_env", "env", "gym"])
def test_human_mode_draws_the_world_in_a_pygame_window(make: str) -> None:
    import pygame

    def build(render_mode: str):
        if make == "gym":
            return gym.make(COOPERATIVE_NAVIGATION_ID, N=3, render_mode=render_mode)
        return getattr(cooperative_navigation_v0, make)(N=3, render_mode=render_mode)

    human, reference = build("human"), build("rgb_array")
    assert "human" in human.metadata["render_modes"] and human.metadata["render_fps"] == 10
    human.reset(seed=2)
    reference.reset(seed=2)
    assert pygame.display.get_init() and pygame.display.get_caption()[0] == "Cooperative Navigation"
    first = reference.render()
    np.testing.assert_array_equal(_rgb_of_window(), first)  # drawn on reset
    for _ in range(2):  # everybody pushes right; the first step moves nobody (old velocity 0), the second does
        if make == "gym":
            human.step(np.full(3, 2))
            reference.step(np.full(3, 2))
        elif make == "env":  # the world steps once every agent has acted
            for _ in human.agent_iter(3):
                human.step(2)
                reference.step(2)
        else:
            human.step(dict.fromkeys(human.agents, 2))
            reference.step(dict.fromkeys(reference.agents, 2))
    assert not np.array_equal(reference.render(), first)
    np.testing.assert_array_equal(_rgb_of_window(), reference.render())  # drawn on step
    assert human.render() is None
    human.close()
    assert not pygame.display.get_init()
    human.close()  # closing twice is allowed


def test_human_mode_without_pygame_is_a_named_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` fail
    pattern = r'render_mode="human" needs pygame, which is not installed: run `pip install pygame`'
    for make in (cooperative_navigation_v0.parallel_env, cooperative_navigation_v0.env):
        with pytest.raises(DependencyNotInstalled, match=pattern):
            make(N=2, render_mode="human")
    with pytest.raises(DependencyNotInstalled, match=pattern):
        gym.make(COOPERATIVE_NAVIGATION_ID, N=2, render_mode="human")
    assert cooperative_navigation_v0.parallel_env(N=2, render_mode="rgb_array").reset(seed=0)  # needs no pygame


def test_human_mode_without_a_display_says_what_to_do(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "no_such_video_driver")
    env = cooperative_navigation_v0.parallel_env(N=2, render_mode="human")
    with pytest.raises(RuntimeError, match=r'could not open a window .*set the environment variable SDL_VIDEODRIVER'):
        env.reset(seed=0)
    env.close()


def test_render_rgb_array() -> None:
    env = cooperative_navigation_v0.parallel_env(N=2, render_mode="rgb_array")
    env.reset(seed=0)
    env.core.set_state(0, {"agent_pos": [[0.5, 0.5], [-0.5, -0.5]], "landmark_pos": [[0.5, -0.5], [-0.5, 0.5]]})
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    # camera [-1.1, 1.1]^2, y up: (0.5, 0.5) is in the upper right quadrant, the corners are background
    col = int((0.5 + 1.1) / 2.2 * 256)
    row = int((1.1 - 0.5) / 2.2 * 256)
    assert tuple(img[row, col]) != (255, 255, 255)
    assert tuple(img[0, 0]) == (255, 255, 255)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cooperative_navigation_v0.parallel_env(N=2).render() is None
    assert any("without specifying any render mode" in str(w.message) for w in caught)


@pytest.mark.parametrize("make", [cooperative_navigation_v0.vec_env, cooperative_navigation_v0.agent_vec_env])
def test_vec_envs_take_rgb_array_and_leave_the_window_to_sb3(make) -> None:
    with pytest.raises(ValueError, match=r"render_mode='human' is invalid: allowed values are \[None, 'rgb_array'\]"):
        make(2, N=2, render_mode="human")

"""``upload="window_mean"``: a learner uploads the mean of its gradients over the iterations since its last upload.

Against enumeration on the tabular MDP: each uploaded window mean is unbiased for the mean of the exact gradients
∇L_m(θ^j) over its window (within 5 standard errors from the exact per-episode variances), and it is measurably
not the gradient at the last θ^k alone. The bookkeeping against a direct computation from the learners' own fresh
gradients, in the parallel and the multi-agent setting; save/load and resume mid-window; a failed step leaves the
windows unchanged; the option's errors and the checks of a learner's local state.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_lapg import LAPG
from sb3_lapg.common import base_class
from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers import LearnerRewardScale
from tests.model_files import continue_both, rewrite_torch_variables
from tests.tabular import HORIZON, TabularMDP, exact_return_and_estimator_moments

SCALES = [1.0, 0.5]
GAMMA = 0.9
N_EPISODES = 1000
ITERATIONS = 6


def _one_iteration(model: LAPG) -> None:
    model.learn(model.n_steps * model.n_envs, reset_num_timesteps=False)


def _record(model: LAPG, iterations: int) -> tuple[list[th.Tensor], list[th.Tensor], np.ndarray, list[th.Tensor]]:
    """θ^k before each iteration, each iteration's fresh gradients ∇̂_m(θ^k) as the learners computed them, the
    upload pattern, and the controller's lagged gradients after each iteration."""
    fresh: list[th.Tensor] = []
    original = model.learner_step

    def recording(*args, **kwargs):
        step = original(*args, **kwargs)
        fresh.append(step.fresh.detach().double().clone())
        return step

    model.learner_step = recording  # type: ignore[method-assign]
    thetas, lagged = [], []
    for _ in range(iterations):
        thetas.append(model.parameter_vector())
        _one_iteration(model)
        lagged.append(model.lagged_gradients.double())
    return thetas, fresh, np.asarray(model.communication.uploads, dtype=bool), lagged


def _windows(uploads: np.ndarray, m: int) -> list[tuple[int, list[int]]]:
    """(k, the iterations j of the window uploaded at k) for every upload of learner m."""
    out, start = [], 0
    for k in range(len(uploads)):
        if uploads[k, m]:
            out.append((k, list(range(start, k + 1))))
            start = k + 1
    return out


def _tabular_model(**kwargs) -> LAPG:
    env = LearnerRewardScale(DummyVecEnv([TabularMDP for _ in SCALES]), SCALES)
    # ξ huge: the test never passes, so only the staleness bound makes a learner upload (windows of 1 to 3)
    model = LAPG("MlpPolicy", env, n_steps=HORIZON * N_EPISODES, gamma=GAMMA, baseline="none", upload="window_mean",
                 n_episodes=N_EPISODES, xi=1e9, max_staleness=2, learning_rate=2.0, seed=5,
                 policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0)),
                 **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _exact(theta: th.Tensor) -> list[tuple[th.Tensor, th.Tensor]]:
    """Per learner m: ∇L_m(θ) and the per-coordinate variance of one episode's estimate, by enumeration
    (θ = [W, b]; learner m's loss is c_m times the base loss)."""
    weight, bias = theta[:4].reshape(2, 2).double(), theta[4:].double()
    _, _, mean, variance = exact_return_and_estimator_moments(weight, bias, GAMMA, "gpomdp")
    return [(c * mean, c**2 * variance) for c in SCALES]


def test_uploaded_window_mean_is_unbiased_for_the_mean_exact_gradient_of_its_window() -> None:
    """E[ḡ_m] = (1/s) Σ_{j in the window} ∇L_m(θ^j): each upload's error is within 5 standard errors, with
    Var ḡ_m = (1/s²) Σ_j Var_j / N from the exact per-episode variances; and the window mean is not ∇L_m of the
    last θ^k alone (the test can fail: θ moves a lot within a window)."""
    model = _tabular_model()
    thetas, _, uploads, lagged = _record(model, ITERATIONS)
    assert uploads[0].all() and not uploads[1:].all(), uploads
    exact = [_exact(theta) for theta in thetas]
    checked, distinguishable = 0, 0
    for m in range(len(SCALES)):
        for k, window in _windows(uploads, m):
            expected = th.stack([exact[j][m][0] for j in window]).mean(dim=0)
            std = th.sqrt(th.stack([exact[j][m][1] for j in window]).sum(dim=0) / N_EPISODES) / len(window)
            error = lagged[k][m] - expected
            assert th.all(error.abs() <= 5 * std + 1e-9), (m, k, window, error, std)
            checked += 1
            if len(window) > 1 and ((lagged[k][m] - exact[k][m][0]).abs() > 5 * std).any():
                distinguishable += 1
    assert checked >= 2 * len(SCALES) and distinguishable >= 1, (checked, distinguishable)


@pytest.mark.parametrize("innovation", ["stale", "same_sample"])
def test_upload_is_the_mean_of_the_fresh_gradients_since_the_last_upload(innovation: str) -> None:
    """The controller's ∇̂_m(θ̂_m) after an upload at k is the mean of learner m's fresh gradients of the window
    (computed here in float64); silent learners keep theirs; the window count is the learner's staleness."""
    model = LAPG("MlpPolicy", "CartPole-v1", n_envs=3, n_steps=64, n_episodes=None,
                 xi=0.5 if innovation == "stale" else 0.05,
                 innovation=innovation, upload="window_mean", max_staleness=3, seed=2)
    model.set_logger(Logger(folder=None, output_formats=[]))
    _, fresh, uploads, lagged = _record(model, 8)
    assert 0 < uploads[1:].sum() < uploads[1:].size, uploads
    longest = 0
    for m in range(3):
        windows = dict(_windows(uploads, m))
        for k in range(len(uploads)):
            if k in windows:
                mean = th.stack([fresh[j][m] for j in windows[k]]).mean(dim=0)
                # lagged + δ∇ in float32: one rounding at the scale of the larger of the two
                scale = float(max(lagged[k][m].abs().max(), lagged[k - 1][m].abs().max() if k else 0))
                th.testing.assert_close(lagged[k][m], mean, rtol=1e-5, atol=1e-6 * scale)
                longest = max(longest, len(windows[k]))
            else:
                assert th.equal(lagged[k][m], lagged[k - 1][m])
        staleness = len(uploads) - 1 - max(k for k in range(len(uploads)) if uploads[k, m])
        assert model._window_count[m] == staleness
        if staleness:
            th.testing.assert_close(model._window_sum[m], th.stack(fresh[-staleness:])[:, m].sum(dim=0))
    assert longest > 1, "no window of more than one gradient was uploaded"


def test_multi_agent_windows_follow_the_uploads() -> None:
    """In the multi-agent setting the learners are the agents: their windows are the rows of the joint model."""
    env = cooperative_navigation_v0.agent_vec_env(N=2, max_cycles=10, reward_coefs=[1.0, 0.2])
    model = LAPG("MultiAgentPolicy", env, n_steps=40, n_episodes=None, xi=0.3, innovation="same_sample",
                 upload="window_mean", seed=1)
    model.set_logger(Logger(folder=None, output_formats=[]))
    _, fresh, uploads, lagged = _record(model, 6)
    assert model._window_sum.shape == (2, model.n_params) and not uploads[1:].all(), uploads
    for m in range(2):
        for k, window in _windows(uploads, m):
            scale = float(lagged[k][m].abs().max()) + (float(lagged[k - 1][m].abs().max()) if k else 0.0)
            th.testing.assert_close(lagged[k][m], th.stack([fresh[j][m] for j in window]).mean(dim=0),
                                    rtol=1e-5, atol=1e-6 * scale)
        last = max(k for k in range(len(uploads)) if uploads[k, m])
        assert model._window_count[m] == len(uploads) - 1 - last


def _cartpole() -> LAPG:
    return LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=64, n_episodes=None, xi=0.05, innovation="same_sample",
                upload="window_mean", seed=4)


def test_save_load_mid_window_resumes_exactly(tmp_path) -> None:
    model = _cartpole()
    model.set_logger(Logger(folder=None, output_formats=[]))
    for _ in range(12):
        _one_iteration(model)
        if (model._window_count > 0).any():
            break
    assert (model._window_count > 0).any(), "no window open to save"
    model.save(tmp_path / "model")
    loaded = LAPG.load(tmp_path / "model", env=model.get_env())
    assert loaded.upload == "window_mean"
    assert th.equal(loaded._window_sum, model._window_sum) and th.equal(loaded._window_count, model._window_count)
    continue_both(model, loaded, 4 * 2 * 64)


def test_a_file_without_or_with_invalid_windows_is_refused(tmp_path) -> None:
    """A trained file must carry its windows, and they must be finite with integer counts ≥ 0: a NaN from a file
    never reaches θ or the next checkpoint."""
    model = _cartpole()
    model.learn(2 * 2 * 64)
    model.save(tmp_path / "model.zip")

    def drop(variables):
        del variables["_window_sum"], variables["_window_count"]

    rewrite_torch_variables(tmp_path / "model.zip", tmp_path / "old.zip", drop)
    with pytest.raises(ValueError, match="lacks the learners' gradient windows"):
        LAPG.load(tmp_path / "old.zip")
    for key, index, value in [("_window_sum", (0, 3), float("nan")), ("_window_sum", (1, 0), float("inf")),
                              ("_window_count", (0,), 1.5), ("_window_count", (1,), -2.0)]:
        def tamper(variables, key=key, index=index, value=value):
            variables[key][index] = value

        rewrite_torch_variables(tmp_path / "model.zip", tmp_path / "bad.zip", tamper)
        with pytest.raises(ValueError, match="holds invalid gradient windows"):
            LAPG.load(tmp_path / "bad.zip")
    assert th.equal(LAPG.load(tmp_path / "model.zip")._window_sum, model._window_sum)


def test_a_failed_step_leaves_the_windows_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    model = _cartpole()
    model.set_logger(Logger(folder=None, output_formats=[]))
    for _ in range(3):
        _one_iteration(model)
    before = (model._window_sum.clone(), model._window_count.clone(), model.lagged_gradients)

    def failing(policy, direction: th.Tensor, iteration: int) -> float:
        raise NonFiniteError("step", iteration)

    monkeypatch.setattr(base_class, "optimizer_step", failing)  # the step apply_uploads takes
    with pytest.raises(NonFiniteError):
        _one_iteration(model)
    assert th.equal(model._window_sum, before[0]) and th.equal(model._window_count, before[1])
    assert th.equal(model.lagged_gradients, before[2])


def test_bad_values_are_named_and_local_states_are_checked() -> None:
    from sb3_lapg.config import check_hyperparam

    with pytest.raises(ValueError, match=r"upload='mean' is invalid: allowed values are \['fresh', 'window_mean'\]"):
        LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8, n_episodes=None, upload="mean")
    with pytest.raises(ValueError, match="upload=3 is invalid: it must be a string"):
        check_hyperparam("upload", 3)
    model = _cartpole()
    model.set_logger(Logger(folder=None, output_formats=[]))
    _one_iteration(model)
    size = model.local_state_size
    assert size == model.critics.member_state_size + model.n_params + 1
    good = model.local_state_vector(1)
    model.check_local_state(good)
    for bad, message in [
        (good.float(), "float64 vector of shape"),
        (good[:-1], "float64 vector of shape"),
        (th.cat([good[:-1], th.tensor([0.5], dtype=th.float64)]), "window count 0.5 is not an integer"),
        (th.cat([good[:-1], th.tensor([-1.0], dtype=th.float64)]), "window count -1.0 is not an integer"),
        (th.cat([good[:-2], th.tensor([1.0, 0.0], dtype=th.float64)]), "window is empty .* but its sum is not zero"),
        (th.cat([good[:-2], th.tensor([float("nan"), 1.0], dtype=th.float64)]), "1 non-finite value"),
    ]:
        with pytest.raises(ValueError, match=message):
            model.load_local_state(bad, member=1)
    assert th.equal(model.local_state_vector(1), good)  # nothing changed
    other = model.local_state_vector(0)
    model.load_local_state(other, member=1)
    assert th.equal(model.local_state_vector(1), other)

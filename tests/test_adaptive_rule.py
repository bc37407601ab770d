"""The adaptive trigger (``trigger="adaptive"``): ξ^k is the budget's quantile of the reported ratios (computed
here independently), the uploads spend the budget, staleness stays bounded, and the rule is one more rule kind:
chosen by name, saved, loaded and resumed like the fixed one."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG
from sb3_lapg.common.adaptive_rule import TRIGGERS, AdaptiveLAPG
from sb3_lapg.common.rules import LAPGCondition

M, P, D = 6, 5, 4


def _rule(**kwargs) -> AdaptiveLAPG:
    rule = AdaptiveLAPG(M, D=D, xi=None, sigma2_coef=6.0, movement="gradient", innovation="stale", upload="fresh",
                        **kwargs)
    rule.attach(P, M)
    return rule


def _drive(rule: AdaptiveLAPG, rounds: int, seed: int = 0, silent: int | None = None):
    """Run the rule's two sides for ``rounds`` iterations on synthetic gradients (learner ``silent``'s never
    change); returns the upload masks, the broadcast ξ^k and every iteration's reported ratios."""
    rng = np.random.default_rng(seed)
    lagged = th.zeros(M, P)
    masks, xis, ratios = [], [], []
    for k in range(rounds):
        scale = th.as_tensor(rng.lognormal(0.0, 1.0, size=(M, 1)), dtype=th.float32)  # heterogeneous learners
        fresh = lagged + scale * th.as_tensor(rng.normal(size=(M, P)), dtype=th.float32)
        if silent is not None:
            fresh[silent] = lagged[silent]
        xis.append(rule.current_xi)
        decision, innovations = rule.learner_decision(fresh, None, lagged, 0.1, np.zeros(M), first_iteration=k == 0)
        lagged[decision.uploaded] += innovations[decision.uploaded]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios.append(rule.current_xi * decision.innovation_sq / decision.threshold)
        rule.observe_reports(decision.innovation_sq, decision.threshold)
        rule.observe_round(decision.uploaded, 0.0, float(rng.uniform(0.5, 2.0)))
        masks.append(decision.uploaded.copy())
    return np.array(masks), np.array(xis), ratios


def test_xi_is_the_budget_quantile_of_the_reported_ratios() -> None:
    rule = _rule(upload_budget=0.25)
    masks, xis, ratios = _drive(rule, 40)
    # independently: the ring of the last D·M finite ratios, and the budget left after iteration k
    ring: list[float] = []
    for k in range(len(masks) - 1):
        ring = (ring + [r for r in ratios[k] if np.isfinite(r) and r > 0])[-D * M:]
        spent = masks[1:k + 1].sum()
        allowed = 0.25 * M * (k + 1) - spent
        if len(ring) < M:
            expected = 1.0 / D
        elif allowed <= 0:
            expected = np.finfo(np.float64).max
        else:
            expected = np.quantile(ring, 1 - min(allowed, M) / M)
        assert xis[k + 1] == pytest.approx(expected, rel=1e-12), k


@pytest.mark.parametrize("budget", [0.1, 0.25, 0.5])
def test_the_uploads_spend_the_budget(budget: float) -> None:
    masks, _, _ = _drive(_rule(upload_budget=budget), 200, seed=1)
    assert masks[0].all()  # iteration 1: everyone uploads (Algorithm 2)
    spent = masks[1:].sum() / (M * (len(masks) - 1))
    # the budget is a running cap: never more than one iteration ahead of it, and close to it on average
    assert spent <= budget + 1.0 / (len(masks) - 1)
    assert spent >= 0.8 * budget, spent


def test_staleness_is_bounded_and_the_default_budget_is_one_over_2m() -> None:
    rule = _rule()
    assert rule.budget == 1 / (2 * M) and rule.bound == 4 * M
    masks, _, _ = _drive(rule, 120, seed=2, silent=3)  # learner 3's innovation is always 0: only the clock uploads
    uploads_of_3 = np.flatnonzero(masks[:, 3])
    assert np.diff(uploads_of_3).max() == 4 * M + 1  # silent for D̄ = 4M iterations, then forced
    for m in range(M):
        gaps = np.diff(np.flatnonzero(np.r_[True, masks[:, m], True]))
        assert gaps.max() <= 4 * M + 1
    masks, _, _ = _drive(_rule(max_staleness=3), 60, seed=2, silent=3)
    assert np.diff(np.flatnonzero(masks[:, 3])).max() == 4


def test_xi_max_caps_xi() -> None:
    _, xis, _ = _drive(_rule(upload_budget=0.1, xi_max=1 / (3 * D)), 50)
    assert xis.max() <= 1 / (3 * D) and xis[10:].min() == pytest.approx(1 / (3 * D))


def test_the_rule_kinds_by_name() -> None:
    assert TRIGGERS == {"fixed": LAPGCondition, "adaptive": AdaptiveLAPG}
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    assert type(LAPG("MlpPolicy", env).rule) is LAPGCondition  # the default stays the fixed rule
    model = LAPG("MlpPolicy", env, trigger="adaptive", upload_budget=0.3)
    assert type(model.rule) is AdaptiveLAPG and model.upload_budget == 0.3 and model.rule.budget == 0.3
    with pytest.raises(ValueError, match=r"trigger='lazy' is invalid: it must be one of \['fixed', 'adaptive'\]"):
        LAPG("MlpPolicy", env, trigger="lazy")
    with pytest.raises(ValueError, match="upload_budget=0.2 applies only with trigger='adaptive'"):
        LAPG("MlpPolicy", env, upload_budget=0.2)
    with pytest.raises(ValueError, match="upload_budget=1.5 is invalid"):
        LAPG("MlpPolicy", env, trigger="adaptive", upload_budget=1.5)


def test_adaptive_model_saves_loads_and_resumes(tmp_path) -> None:
    def make() -> LAPG:
        return LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=200, seed=1,
                    trigger="adaptive")

    model = make().learn(200 * 3 * 4)
    assert model.communication.uploads[0].all() and model.communication.uploads[1:].sum() <= 3 * 3 * 0.5 + 3
    model.save(tmp_path / "m")
    loaded = LAPG.load(tmp_path / "m")
    assert type(loaded.rule) is AdaptiveLAPG and loaded.trigger == "adaptive"
    for key, value in model.rule.state_dict().items():
        assert np.array_equal(loaded.rule.state_dict()[key], value), key
    for m in (model, loaded):
        m.set_env(make_vec_env("CartPole-v1", n_envs=3, seed=7))
        th.manual_seed(3)
        m.learn(200 * 3 * 3, reset_num_timesteps=False)
    assert th.equal(loaded.parameter_vector(), model.parameter_vector())
    assert np.array_equal(loaded.communication.uploads, model.communication.uploads)
    # a fixed rule's file is not read as an adaptive one (its ξ budget was never kept)
    LAPG("MlpPolicy", make_vec_env("CartPole-v1", n_envs=3, seed=0), n_steps=200).save(tmp_path / "fixed")
    with pytest.raises(ValueError, match="the file.s rule is a LAPGCondition, not the AdaptiveLAPG of LAPG"):
        LAPG.load(tmp_path / "fixed", custom_objects={"trigger": "adaptive"})

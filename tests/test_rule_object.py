"""The rule object is the one home of the lazy rule: every hyper-parameter has one value, whichever way it is set
(constructor, attribute, ``custom_objects``, a ``load`` keyword, a saved file), and the next decision uses it; no code
outside the rule module asks which variant runs; DistPG carries none of LAPG's hyper-parameters."""

from __future__ import annotations

import ast
import os

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_lapg
from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.adaptive_rule import AdaptiveLAPG
from sb3_lapg.common.rules import CODEC_HYPERPARAMETERS, LAPGCondition

N_STEPS, M = 40, 3
#: a value other than the default for every hyper-parameter, each valid with the others' defaults (is_clip needs the
#: same-sample test, which is the default)
NEW_VALUES = {"D": 4, "xi": 0.37, "sigma2": "batch", "sigma2_coef": 2.5, "movement": "step", "max_staleness": 3,
              "innovation": "stale", "is_clip": 4.0, "upload": "fresh", "upload_codec": "int8",
              "codec_rounding": "deterministic", "error_feedback": False}


def env(seed: int = 0):
    return make_vec_env("CartPole-v1", n_envs=M, seed=seed)


def trained(**kwargs) -> LAPG:
    model = LAPG("MlpPolicy", env(), n_steps=N_STEPS, n_episodes=None, seed=0, **kwargs)
    return model.learn(N_STEPS * M * 3)


def test_the_table_covers_every_hyperparameter() -> None:
    assert set(NEW_VALUES) == set(LAPGCondition.HYPERPARAMETERS)
    defaults = LAPG("MlpPolicy", env(), n_steps=N_STEPS).rule.hyperparameters()
    assert all(NEW_VALUES[k] != defaults[k] for k in NEW_VALUES)


def _same(model: LAPG, name: str, value) -> None:
    """The model's attribute, the rule's and the rule's table agree on ``value``."""
    assert getattr(model, name) == value and getattr(model.rule, name) == value
    assert model.rule.hyperparameters()[name] == value


@pytest.mark.parametrize("name", sorted(NEW_VALUES))
def test_constructor_and_attribute(name: str) -> None:
    value = NEW_VALUES[name]
    _same(LAPG("MlpPolicy", env(), n_steps=N_STEPS, n_episodes=None, **{name: value}), name, value)
    model = LAPG("MlpPolicy", env(), n_steps=N_STEPS)
    setattr(model, name, value)
    _same(model, name, value)


@pytest.mark.parametrize("name", sorted(NEW_VALUES))
def test_custom_objects_a_load_keyword_and_the_file(name: str, tmp_path) -> None:
    value = NEW_VALUES[name]
    model = LAPG("MlpPolicy", env(), n_steps=N_STEPS)  # untrained: every hyper-parameter may still change
    model.save(tmp_path / "m")
    _same(LAPG.load(tmp_path / "m", custom_objects={name: value}), name, value)
    _same(LAPG.load(tmp_path / "m", **{name: value}), name, value)
    setattr(model, name, value)
    model.save(tmp_path / "changed")
    _same(LAPG.load(tmp_path / "changed"), name, value)


def test_set_parameters_keeps_the_rule_as_it_is(tmp_path) -> None:
    other = LAPG("MlpPolicy", env(), n_steps=N_STEPS, n_episodes=None, xi=0.9)
    other.save(tmp_path / "other")
    model = LAPG("MlpPolicy", env(), n_steps=N_STEPS, n_episodes=None, xi=0.2)
    model.set_parameters(str(tmp_path / "other"))  # θ and the optimizer only, as in SB3
    _same(model, "xi", 0.2)


def test_custom_objects_xi_changes_the_next_decision(tmp_path) -> None:
    """The defect that motivated the rule object: a loaded model decided with the file's ξ, whatever was asked."""
    model = trained(innovation="stale", upload="fresh")
    model.save(tmp_path / "m")
    loaded = LAPG.load(tmp_path / "m", env=env(1), custom_objects={"xi": 1e12})
    assert loaded.rule.xi == loaded.xi == 1e12
    before = loaded.communication.total_uploads
    loaded.learn(N_STEPS * M * 2, reset_num_timesteps=False)
    assert loaded.communication.total_uploads == before  # the threshold is out of reach: nobody uploads
    also = LAPG.load(tmp_path / "m", env=env(1), custom_objects={"xi": 0.0})
    also.learn(N_STEPS * M * 2, reset_num_timesteps=False)
    assert also.communication.total_uploads == before + 2 * M  # ξ = 0: everyone uploads


def test_the_next_decision_uses_a_value_set_by_attribute() -> None:
    model = trained(innovation="stale", upload="fresh", xi=1.0)
    reference = model.rule.threshold(1e-3, np.zeros(M))
    model.xi = 2.0
    np.testing.assert_allclose(model.rule.threshold(1e-3, np.zeros(M)), 2 * reference)
    model.sigma2, model.sigma2_coef = 1.0, 3.0
    np.testing.assert_allclose(model.rule.threshold(1e-3, model.rule.variance(np.zeros(M))), 2 * reference + 3.0)
    model.max_staleness = 1
    assert model.rule.state_size == model.D + M  # the clocks join the broadcast state
    model.innovation, model.is_clip = "same_sample", 2.0
    assert model.rule.needs_anchor_gradient(first_iteration=False) and model.rule.is_clip == 2.0
    model.learn(N_STEPS * M, reset_num_timesteps=False)  # trains with them: the same-sample test at c = 2
    assert model.communication.n_iterations == 4


@pytest.mark.parametrize(("name", "value"), [("D", 3), ("upload", "window_mean")])
def test_a_change_a_trained_rule_cannot_take_is_refused_by_name(name: str, value, tmp_path) -> None:
    model = trained(upload="fresh")
    with pytest.raises(ValueError, match=rf"^{name}={value!r} cannot be set on a trained model: "):
        setattr(model, name, value)
    _same(model, name, {"D": 10, "upload": "fresh"}[name])
    model.save(tmp_path / "m")
    with pytest.raises(ValueError, match=rf"{name}="):
        LAPG.load(tmp_path / "m", custom_objects={name: value})


@pytest.mark.parametrize(("name", "value", "message"), [
    ("xi", -1.0, r"^xi=-1\.0 is invalid"), ("D", 0, r"^D=0 is invalid"), ("upload", "evil", r"^upload='evil'"),
    ("innovation", "evil", r"^innovation='evil'"), ("sigma2", "lots", r"^sigma2='lots' is invalid"),
    ("is_clip", 0.5, r"^is_clip=0\.5 is invalid"), ("movement", 1, r"^movement=1"),
])
def test_an_invalid_value_is_refused_by_name_every_way(name: str, value, message: str, tmp_path) -> None:
    with pytest.raises(ValueError, match=message):
        LAPG("MlpPolicy", env(), n_steps=N_STEPS, n_episodes=None, **{name: value})
    model = LAPG("MlpPolicy", env(), n_steps=N_STEPS)
    with pytest.raises(ValueError, match=message):
        setattr(model, name, value)
    assert model.rule.hyperparameters() == LAPG("MlpPolicy", env(), n_steps=N_STEPS).rule.hyperparameters()
    model.save(tmp_path / "m")
    with pytest.raises(ValueError, match=message):
        LAPG.load(tmp_path / "m", custom_objects={name: value})


def test_distpg_has_none_of_lapgs_hyperparameters(tmp_path) -> None:
    model = DistPG("MlpPolicy", env(), n_steps=N_STEPS).learn(N_STEPS * M * 2)
    for name in set(LAPGCondition.HYPERPARAMETERS) - set(CODEC_HYPERPARAMETERS):  # the codec's are both algorithms'
        assert not hasattr(model, name), name
    assert model.rule.hyperparameters() == {"upload_codec": "none", "codec_rounding": "stochastic",
                                            "error_feedback": True} and model.rule.window is None
    model.save(tmp_path / "d")
    loaded = DistPG.load(tmp_path / "d")
    assert th.equal(loaded.lagged_gradients, model.lagged_gradients)


# ------------------------------------------------------------------------------- no variant branches outside
RULE_STRINGS = {"stale", "same_sample", "fresh", "window_mean"}


def _string_comparisons(path: str) -> list[int]:
    with open(path, encoding="utf-8") as file:
        tree = ast.parse(file.read())
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            if any(isinstance(o, ast.Constant) and o.value in RULE_STRINGS for o in operands):
                lines.append(node.lineno)
    return lines


def test_no_code_outside_the_rule_module_compares_innovation_or_upload_to_a_string() -> None:
    root = os.path.dirname(sb3_lapg.__file__)
    found = {}
    for folder, _, files in os.walk(root):
        for name in files:
            path = os.path.join(folder, name)
            if name.endswith(".py") and path != os.path.join(root, "common", "rules.py"):
                if lines := _string_comparisons(path):
                    found[os.path.relpath(path, root)] = lines
    assert found == {}


def test_the_config_table_is_the_constructors_signature() -> None:
    """One declared table (config.HYPERPARAM_TYPES) beside the signatures, never a second list kept by hand: every
    constructor argument that a config entry may set is in it, and nothing else."""
    import inspect

    from sb3_lapg.config import HYPERPARAM_TYPES

    not_config = {"self", "policy", "env", "n_envs", "tensorboard_log", "policy_kwargs", "verbose", "seed", "device",
                  "_init_setup_model"}
    lapg = set(inspect.signature(LAPG.__init__).parameters) - not_config
    assert lapg == set(HYPERPARAM_TYPES)
    assert set(LAPGCondition.HYPERPARAMETERS) <= lapg
    distpg = set(inspect.signature(DistPG.__init__).parameters) - not_config
    lazy_only = (set(LAPGCondition.HYPERPARAMETERS) - set(CODEC_HYPERPARAMETERS)) | {"trigger",
                                                                                    *AdaptiveLAPG.HYPERPARAMETERS}
    assert distpg == lapg - lazy_only | set(CODEC_HYPERPARAMETERS)

"""The YAML loader: safe parsing, allow-lists, errors with file and line."""

from __future__ import annotations

import textwrap

import pytest
import torch as th

from sb3_lapg.config import (
    ConfigError,
    LinearSchedule,
    load_experiment,
    parse_override,
    parse_policy_kwargs,
    read_config_file,
    resolve_policy_kwargs,
)


def write(tmp_path, text: str) -> str:
    path = tmp_path / "conf.yml"
    path.write_text(textwrap.dedent(text))
    return str(path)


BASE = """\
CartPole-v1:
  n_envs: 2
  n_timesteps: 400
  policy: MlpPolicy
  learning_rate: 1e-3
  n_steps: 100
"""


def test_policy_kwargs_string_form_is_parsed_without_eval() -> None:
    kwargs = parse_policy_kwargs(
        "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, "
        "optimizer_kwargs=dict(momentum=0.6, nesterov=False), log_std_init=-0.5)"
    )
    assert kwargs == {"net_arch": [30, 10], "activation_fn": th.nn.ReLU, "optimizer_class": th.optim.SGD,
                      "optimizer_kwargs": {"momentum": 0.6, "nesterov": False}, "log_std_init": -0.5}
    assert parse_policy_kwargs("{'net_arch': dict(pi=[8], vf=[8]), 'activation_fn': torch.nn.Tanh}") == {
        "net_arch": {"pi": [8], "vf": [8]}, "activation_fn": th.nn.Tanh}


@pytest.mark.parametrize("text", [
    "__import__('os').system('touch PWNED')",
    "dict(activation_fn=__import__('os'))",
    "dict(net_arch=[64] * 2)",
    "dict(activation_fn=nn.Module)",
    "dict(optimizer_class=th.optim.LBFGS.__init__)",
    "dict(**other)",
    "dict(f=(lambda: 1))",
])
def test_policy_kwargs_code_is_refused(text: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="policy_kwargs"):
        parse_policy_kwargs(text)
    assert not (tmp_path / "PWNED").exists()


def test_policy_kwargs_mapping_by_name() -> None:
    kwargs = resolve_policy_kwargs({"activation_fn": "relu", "optimizer_class": "Adam", "net_arch": [4]})
    assert kwargs["activation_fn"] is th.nn.ReLU and kwargs["optimizer_class"] is th.optim.Adam
    with pytest.raises(ConfigError, match="allowed activations"):
        resolve_policy_kwargs({"activation_fn": "os.system"})
    with pytest.raises(ConfigError, match="allowed optimizers"):
        resolve_policy_kwargs({"optimizer_class": "LBFGS"})
    with pytest.raises(ConfigError, match="unknown policy_kwargs key 'net_arc'.*valid keys"):
        resolve_policy_kwargs({"net_arc": [4]})
    with pytest.raises(ConfigError, match="net_arch"):
        resolve_policy_kwargs({"net_arch": [4, "x"]})
    # the multi-agent policy takes its own keys plus every local ActorCriticPolicy key
    assert resolve_policy_kwargs({"share_parameters": True, "ortho_init": False}, "MultiAgentPolicy")


def test_entry_is_resolved(tmp_path) -> None:
    exp = load_experiment(write(tmp_path, BASE + '  policy_kwargs: "dict(net_arch=[8], activation_fn=nn.Tanh)"\n'),
                          "CartPole-v1", "lapg")
    assert exp.env_id == "CartPole-v1" and exp.n_envs == 2 and exp.n_steps == 100
    assert exp.hyperparams["learning_rate"] == pytest.approx(1e-3)  # YAML 1.1 reads 1e-3 as a string
    assert exp.policy_kwargs["activation_fn"] is th.nn.Tanh
    env = exp.make_env(seed=0)
    model = exp.make_model(env, seed=0)
    assert model.n_learners == 2 and model.learning_rate == pytest.approx(1e-3)


def test_unknown_key_names_file_line_and_valid_keys(tmp_path) -> None:
    path = write(tmp_path, BASE + "  learnin_rate: 0.1\n")
    with pytest.raises(ConfigError) as info:
        load_experiment(path, "CartPole-v1", "lapg")
    message = str(info.value)
    assert message.startswith(f"{path}:7:") and "'learnin_rate'" in message and "learning_rate" in message
    assert "\n" not in message
    # LAPG's own keys are unknown to DistPG
    with pytest.raises(ConfigError, match=r":7: unknown key 'D'"):
        load_experiment(write(tmp_path, BASE + "  D: 5\n"), "CartPole-v1", "distpg")


@pytest.mark.parametrize(("extra", "match"), [
    ("  normalize: true\n", "normalize .RL Zoo's VecNormalize with running statistics. is refused"),
    ("  env_kwargs: {foo: 1}\n", "unknown env_kwargs key 'foo'"),
    ("  vec_env_wrapper: os.system\n", "outside the allowed packages"),
    ("  env_wrapper: sb3_lapg.nothing.Here\n", "cannot be imported"),
    ("  policy: WeirdPolicy\n", "policy='WeirdPolicy' is invalid"),
    ("  learning_rate: fast\n", "learning_rate='fast' is invalid"),
    ("  n_envs: 0\n", "n_envs=0 is invalid"),
])
def test_bad_values_are_one_line_errors(tmp_path, extra: str, match: str) -> None:
    text = "\n".join(line for line in BASE.splitlines() if not line.startswith(f"  {extra.split(':')[0].strip()}:"))
    with pytest.raises(ConfigError, match=match) as info:
        load_experiment(write(tmp_path, text + "\n" + extra), "CartPole-v1", "lapg")
    assert "\n" not in str(info.value)


def test_file_level_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        read_config_file(str(tmp_path / "missing.yml"))
    with pytest.raises(ConfigError, match=r"conf.yml:3: invalid YAML"):
        read_config_file(write(tmp_path, "a:\n  b: 1\n c: [\n"))
    with pytest.raises(ConfigError, match=r"conf.yml:3: duplicate key 'n_envs' \(first at line 2\)"):
        read_config_file(write(tmp_path, "X:\n  n_envs: 1\n  n_envs: 2\n"))
    with pytest.raises(ConfigError, match="no entry 'Nope'; entries: \\['CartPole-v1'\\]"):
        load_experiment(write(tmp_path, BASE), "Nope", "lapg")
    with pytest.raises(ConfigError, match="needs env_id"):
        load_experiment(write(tmp_path, "my-exp:\n  n_envs: 1\n"), "my-exp", "lapg")
    with pytest.raises(ConfigError, match="--algo 'ppo' is invalid"):
        load_experiment(write(tmp_path, BASE), "CartPole-v1", "ppo")


def test_schedules_and_overrides(tmp_path) -> None:
    exp = load_experiment(write(tmp_path, BASE), "CartPole-v1", "lapg",
                          dict([parse_override("learning_rate:lin_0.01"), parse_override("estimator:reinforce")]))
    schedule = exp.hyperparams["learning_rate"]
    assert isinstance(schedule, LinearSchedule) and schedule(0.5) == pytest.approx(0.005)
    assert exp.hyperparams["estimator"] == "reinforce"
    assert parse_override("xi:1e-2") == ("xi", 0.01)
    assert parse_override("baseline:true") == ("baseline", True)
    assert parse_override("learning_rate=0.1") == ("learning_rate", 0.1)  # the older --hp form, an alias
    assert parse_override("policy_kwargs:dict(net_arch=[8])") == ("policy_kwargs", "dict(net_arch=[8])")
    for bad in ("learning_rate", "2x:1", ":1"):
        with pytest.raises(ConfigError, match="expected key:value"):
            parse_override(bad)

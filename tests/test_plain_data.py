"""Model files as plain data (file version 3, issue 22 item 1): what this package saves holds no pickle, and opens with
no unpickler at all, exactly: θ, the optimizer, the rule's memory, the ledger, the counters, the spaces, the schedule
and predictions are those of the model saved, for every rule kind, codec, policy and space the package supports.
Policy-only files (``policy.save`` / ``ActorPolicy.load``) too; SB3's own policy files need ``trusted=True``."""

from __future__ import annotations

import base64
import binascii
import io
import json
import pickle
import re
import warnings
import zipfile
from pathlib import Path
from types import SimpleNamespace

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import LinearSchedule

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common import model_file
from sb3_lapg.common.legacy import FILE_VERSION
from sb3_lapg.common.plain_data import MARK, PlainDataError, decode, encode
from sb3_lapg.common.policies import ActorPolicy
from sb3_lapg.envs import cooperative_navigation_v0
from tests.corrupt_files import Marker
from tests.model_files import continue_both


class ToyMultiDiscrete(gym.Env):
    observation_space = spaces.Box(-1, 1, (3,))
    action_space = spaces.MultiDiscrete([3, 2])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), float(action[0] == 2) - 0.5 * action[1], False, self.t >= 5, {}


class ToyMultiBinary(ToyMultiDiscrete):
    observation_space = spaces.MultiBinary(4)
    action_space = spaces.MultiBinary(3)

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), float(action.sum()), False, self.t >= 5, {}


SMALL = dict(n_steps=16, seed=0, policy_kwargs=dict(net_arch=[8]), critic_kwargs=dict(net_arch=[8], n_epochs=1))
MODELS = {
    "lapg-default": lambda: LAPG("MlpPolicy", "CartPole-v1", n_envs=2, **SMALL),
    "lapg-paper-rule-staleness-batch-sigma2": lambda: LAPG(
        "MlpPolicy", "CartPole-v1", n_envs=2, movement="step", innovation="stale", upload="fresh", max_staleness=2,
        sigma2="batch", n_episodes=None, baseline=False, n_steps=16, seed=0, policy_kwargs=dict(net_arch=[8])),
    "lapg-adaptive": lambda: LAPG("MlpPolicy", "CartPole-v1", n_envs=3, trigger="adaptive", upload_budget=0.5,
                                  xi_max=0.05, **SMALL),
    "lapg-int8-residual": lambda: LAPG("MlpPolicy", "CartPole-v1", n_envs=2, upload_codec="int8", **SMALL),
    "distpg": lambda: DistPG("MlpPolicy", "CartPole-v1", n_envs=2, **SMALL),
    "distpg-fp16-residual": lambda: DistPG("MlpPolicy", "Pendulum-v1", n_envs=2, upload_codec="fp16",
                                           n_episodes=None, **SMALL),
    "schedule-and-policy-kwargs-classes": lambda: LAPG(
        "MlpPolicy", "Pendulum-v1", n_envs=2, n_steps=16, seed=0, n_episodes=None, baseline=False,
        learning_rate=LinearSchedule(1e-2, 1e-3, 0.5),
        policy_kwargs=dict(net_arch=[8], activation_fn=th.nn.ReLU, optimizer_class=th.optim.Adam,
                           optimizer_kwargs=dict(betas=(0.8, 0.9), eps=1e-6), log_std_init=-0.5)),
    "multi-agent": lambda: LAPG("MultiAgentPolicy", cooperative_navigation_v0.agent_vec_env(n_copies=1, N=2),
                                n_steps=8, n_episodes=None, seed=0, policy_kwargs=dict(net_arch=[7])),
    "cnn": lambda: LAPG("CnnPolicy", FakeImageEnv(screen_height=36, screen_width=36, n_channels=1), n_steps=8,
                        n_episodes=None, seed=0, baseline=False),
    "multi-input-dict": lambda: DistPG("MultiInputPolicy", SimpleMultiObsEnv(random_start=False), n_steps=8,
                                       n_episodes=None, seed=0, baseline=False),
    "multidiscrete": lambda: LAPG("MlpPolicy", make_vec_env(ToyMultiDiscrete, n_envs=2, seed=1), n_steps=10,
                                  n_episodes=None, seed=1, baseline=False),
    "multibinary": lambda: LAPG("MlpPolicy", make_vec_env(ToyMultiBinary, n_envs=2, seed=1), n_steps=10,
                                n_episodes=None, seed=1, baseline=False),
}


@pytest.fixture
def no_unpickler(monkeypatch):
    """Every unpickler the process has raises: a version-3 load must not need one (torch's weights-only reader is
    not one of them: it is its own, closed, reader of tensors)."""
    def refuse(*args, **kwargs):
        raise AssertionError("an unpickler was called")

    for owner, name in ((pickle, "Unpickler"), (pickle, "loads"), (pickle, "load"), (pickle, "_Unpickler"),
                        (pickle, "_loads"), (cloudpickle, "loads"), (cloudpickle, "load"),
                        (model_file, "safe_unpickle")):
        monkeypatch.setattr(owner, name, refuse)


def trained(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = MODELS[name]()
        model.learn(3 * model.n_steps * model.n_envs)
    assert model.communication.n_iterations >= 2
    return model


def assert_no_pickle(path: Path) -> None:
    """No ':serialized:' entry, no pickle in any member but the weights-only .pth (each loads weights_only=True)."""
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    assert data["file_version"] == FILE_VERSION == 3
    assert ":serialized:" not in members["data"].decode()
    for name, raw in members.items():
        if name.endswith(".pth"):
            th.load(io.BytesIO(raw), weights_only=True)
        else:
            assert not re.search(rb"\x80[\x02-\x05]", raw), name  # a pickle's protocol header

    def walk(value, inside_array: bool = False):
        if isinstance(value, dict):
            array = value.get(MARK) in ("ndarray", "scalar")
            for key, item in value.items():
                walk(item, array and key == "data")
        elif isinstance(value, list):
            for item in value:
                walk(item)
        elif isinstance(value, str) and len(value) >= 8 and not inside_array:
            try:  # no base64 text that is a pickle
                assert not base64.b64decode(value, validate=True).startswith(b"\x80"), value[:40]
            except (binascii.Error, ValueError):
                pass

    walk(data)


def rng_states(model) -> dict[str, object]:
    """The spaces' random states. Compared in the file itself: building a policy may sample the space (SB3's
    NatureCNN does, to size its layers), so a loaded model's state has moved on from the file's."""
    return {name: None if getattr(model, name)._np_random is None else
            getattr(model, name)._np_random.bit_generator.state for name in ("observation_space", "action_space")}


def assert_same_model(model, loaded) -> None:
    assert type(loaded) is type(model) and type(loaded.policy) is type(model.policy)
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value), key
    saved_opt, loaded_opt = model.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
    assert saved_opt["param_groups"] == loaded_opt["param_groups"]
    for index, state in saved_opt["state"].items():
        for key, value in state.items():
            assert th.equal(th.as_tensor(loaded_opt["state"][index][key]), th.as_tensor(value)), (index, key)
    assert type(loaded.rule) is type(model.rule) and loaded.rule.hyperparameters() == model.rule.hyperparameters()
    for key, value in model.rule.__getstate__().items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(getattr(loaded.rule, key), value, err_msg=key)
    for key, value in vars(model.communication).items():
        other = vars(loaded.communication)[key]
        assert type(other) is type(value) and repr(other) == repr(value), key
    for field in ("num_timesteps", "_n_updates", "_episode_num", "n_learners", "n_params", "layout", "setting"):
        assert getattr(loaded, field) == getattr(model, field), field
    assert th.equal(loaded._lagged_gradients, model._lagged_gradients)
    assert th.equal(loaded._anchor_parameters.nan_to_num(7.0), model._anchor_parameters.nan_to_num(7.0))
    for space in ("observation_space", "action_space"):
        assert getattr(loaded, space) == getattr(model, space), space
    assert loaded.lr_schedule(0.3) == model.lr_schedule(0.3)
    assert loaded.policy_kwargs == model.policy_kwargs
    assert [dict(e) for e in loaded.ep_info_buffer] == [dict(e) for e in model.ep_info_buffer]
    assert loaded.ep_info_buffer.maxlen == model.ep_info_buffer.maxlen
    obs = model.observation_space.sample() if model.env is None else model.env.reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("name", list(MODELS))
def test_version_3_file_holds_no_pickle_and_loads_exactly_without_any_unpickler(name, tmp_path, request) -> None:
    model = trained(name)
    model.save(tmp_path / "model.zip")
    states = rng_states(model)
    assert_no_pickle(tmp_path / "model.zip")
    data = json.loads(zipfile.ZipFile(tmp_path / "model.zip").read("data"))
    assert rng_states(SimpleNamespace(**{k: decode(data[k]) for k in states})) == states
    request.getfixturevalue("no_unpickler")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loaded = type(model).load(tmp_path / "model.zip", env=model.env)
    assert_same_model(model, loaded)


@pytest.mark.parametrize("name", ["lapg-default", "lapg-adaptive", "distpg-fp16-residual", "multi-agent"])
def test_version_3_file_resumes_bit_for_bit(name, tmp_path, no_unpickler) -> None:
    model = trained(name)
    model.save(tmp_path / "model.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loaded = type(model).load(tmp_path / "model.zip", env=model.env)
        continue_both(model, loaded, 2 * model.n_steps * model.n_envs)


def test_trusted_opens_a_version_3_file_too(tmp_path) -> None:
    model = trained("lapg-default")
    model.save(tmp_path / "model.zip")
    assert_same_model(model, LAPG.load(tmp_path / "model.zip", trusted=True))


def test_a_value_of_ones_own_is_pickled_and_needs_trusted(tmp_path) -> None:
    """A lambda schedule has no plain form: that one entry is SB3's pickle; opening the file names it and the
    opt-in (the rest of the file stays plain data)."""
    model = LAPG("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=8, learning_rate=lambda _: 1e-3, seed=0)
    model.save(tmp_path / "model.zip")
    data = json.loads(zipfile.ZipFile(tmp_path / "model.zip").read("data"))
    assert [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v] == ["learning_rate",
                                                                                           "lr_schedule"]
    with pytest.raises(ValueError, match=r"data\['learning_rate'\] is a pickle .*trusted=True") as refused:
        LAPG.load(tmp_path / "model.zip")
    assert "\n" not in str(refused.value) and "model.zip" in str(refused.value)
    assert LAPG.load(tmp_path / "model.zip", trusted=True).lr_schedule(0.3) == pytest.approx(1e-3)
    assert LAPG.load(tmp_path / "model.zip", custom_objects={"learning_rate": 1e-3}).learning_rate == 1e-3


# ------------------------------------------------------------------------------------------ the encoding itself
SPACES = {
    "box": spaces.Box(-np.inf, np.array([1.0, 2.0], np.float32), (2,), np.float32),
    "box-int": spaces.Box(0, 255, (2, 3), np.uint8),
    "discrete-start": spaces.Discrete(5, start=-2),
    "multidiscrete": spaces.MultiDiscrete([[3, 2], [4, 5]], start=[[0, 1], [2, 0]]),
    "multibinary": spaces.MultiBinary([2, 3]),
    "dict": spaces.Dict({"b": spaces.Discrete(3), "a": spaces.Box(-1, 1, (2,))}),
    "tuple": spaces.Tuple((spaces.Discrete(2), spaces.MultiBinary(4), spaces.Dict({"x": spaces.Discrete(2)}))),
}


@pytest.mark.parametrize("name", list(SPACES))
def test_spaces_and_their_random_state_round_trip(name) -> None:
    space = SPACES[name]
    space.seed(3)
    space.sample()
    copy = decode(json.loads(json.dumps(encode(space))))
    assert type(copy) is type(space) and copy == space
    if isinstance(space, spaces.Dict):
        assert list(copy.spaces) == list(space.spaces)  # the order too
    for _ in range(3):  # the same random state: the same samples
        np.testing.assert_equal(copy.sample(), space.sample())


def test_plain_values_round_trip_with_their_types() -> None:
    from collections import deque

    values = {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "s": np.float32(1.5), "t": (1, "x", None),
              "d": deque([1, 2], maxlen=5), "k": {1: "one"}, "m": {MARK: "not mine"}, "f": float("inf"),
              "g": np.random.default_rng(4), "mt": np.random.Generator(np.random.MT19937(5)), "c": th.nn.Tanh,
              "tensor": th.arange(3.0)}
    copy = decode(json.loads(json.dumps(encode(values))))
    assert copy["a"].dtype == np.int16 and np.array_equal(copy["a"], values["a"])
    assert type(copy["s"]) is np.float32 and copy["s"] == 1.5
    assert copy["t"] == (1, "x", None) and copy["d"] == values["d"] and copy["d"].maxlen == 5
    assert copy["k"] == {1: "one"} and copy["m"] == {MARK: "not mine"} and copy["f"] == float("inf")
    assert copy["g"].random() == values["g"].random() and copy["mt"].random() == values["mt"].random()
    assert copy["c"] is th.nn.Tanh and th.equal(copy["tensor"], values["tensor"])


@pytest.mark.parametrize("encoded, field", [
    ({MARK: "class", "name": "builtins.eval"}, r"x.name: 'builtins.eval' is not a class this package writes"),
    ({MARK: "class", "name": "os.system"}, r"x.name: 'os.system'"),
    ({MARK: "pickle"}, r"x: unknown plain kind 'pickle'"),
    ({MARK: "ndarray", "dtype": "|O", "shape": [1], "data": "AAAAAAAAAAA="}, r"x.dtype: '\|O' is not a dtype"),
    ({MARK: "ndarray", "dtype": "<f4", "shape": [-1], "data": ""}, r"x.shape"),
    ({MARK: "ndarray", "dtype": "<f4", "shape": [3]}, r"x: the ndarray lacks its field 'data'"),
    ({MARK: "schedule", "kind": "LinearSchedule", "start": "1", "end": 0, "end_fraction": 1}, r"x.start: '1'"),
    ({MARK: "schedule", "kind": "FloatSchedule", "value_schedule": 3.0}, r"x.value_schedule: 3.0 is not a sched"),
    ({MARK: "object", "kind": "Popen", "fields": {}}, r"x.kind: 'Popen' is not an object kind"),
    ({MARK: "generator", "state": {"bit_generator": "PCG64", "state": "x"}}, r"x.state: is not a PCG64 state"),
    ({MARK: "deque", "maxlen": -1, "items": []}, r"x.maxlen"),
    ({MARK: "rule", "kind": "LAPGCondition", "n_learners": 10**12, "hyperparameters": {}, "memory": {}},
     r"x.n_learners: 1000000000000 is not in \[1, "),
    ({MARK: "space", "kind": "Box", "low": "x", "high": 1, "dtype": "<f4", "np_random": None}, r"x.low: 'x' is not"),
])
def test_malformed_plain_values_are_one_error_naming_the_field(encoded, field) -> None:
    with pytest.raises(PlainDataError, match=field) as refused:
        decode(encoded, "x")
    assert isinstance(refused.value, ValueError) and "\n" not in str(refused.value)


# --------------------------------------------------------------------------------------------- policy files
@pytest.mark.parametrize("name", ["lapg-default", "schedule-and-policy-kwargs-classes", "multi-agent", "cnn",
                                  "multi-input-dict"])
def test_policy_file_is_plain_and_loads_without_any_unpickler(name, tmp_path, request) -> None:
    model = trained(name)
    model.policy.save(tmp_path / "policy.pth")
    th.load(tmp_path / "policy.pth", weights_only=True)  # tensors and plain values only
    request.getfixturevalue("no_unpickler")
    loaded = type(model.policy).load(tmp_path / "policy.pth")
    assert type(loaded) is type(model.policy)
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.state_dict()[key], value), key
    obs = model.env.reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.policy.predict(obs, deterministic=True)[0])


def test_crafted_policy_file_writes_no_marker(tmp_path) -> None:
    """A policy file in SB3's layout whose arguments would create a marker: refused in one line naming the file and
    the opt-in; with ``trusted=True`` it is SB3's ``BasePolicy.load`` (the pickle runs)."""
    model = trained("lapg-default")
    marker = tmp_path / "PWNED"
    path = tmp_path / "evil.pth"
    arguments = {**model.policy._get_constructor_parameters(), "net_arch": Marker(str(marker))}
    th.save({"state_dict": model.policy.state_dict(), "data": arguments}, path)
    with pytest.raises(ValueError) as refused:
        ActorPolicy.load(path)
    message = str(refused.value)
    assert "\n" not in message and "evil.pth" in message and "trusted=True" in message, message
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017, PT011 - the marker's file object is no net_arch
        ActorPolicy.load(path, trusted=True)
    assert marker.exists()


def test_policy_file_in_sb3s_own_format_needs_trusted(tmp_path) -> None:
    model = trained("lapg-default")
    BasePolicy.save(model.policy, tmp_path / "sb3.pth")  # SB3's own format: the arguments pickled
    with pytest.raises(ValueError, match=r"sb3.pth.*trusted=True"):
        ActorPolicy.load(tmp_path / "sb3.pth")
    loaded = ActorPolicy.load(tmp_path / "sb3.pth", trusted=True)
    assert th.equal(th.nn.utils.parameters_to_vector(loaded.parameters()),
                    th.nn.utils.parameters_to_vector(model.policy.parameters()))


# ------------------------------------------------------------------------------- train --resume and torchrun
def test_train_resume_writes_and_reads_version_3(tmp_path: Path, capsys, request) -> None:
    from sb3_lapg.cli import main

    conf = tmp_path / "conf.yml"
    conf.write_text("CartPole-v1:\n  n_envs: 2\n  n_timesteps: 64\n  n_steps: 16\n  policy_kwargs: {net_arch: [8]}\n")
    argv = ["train", "--algo", "lapg", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path / "logs"),
            "--log-every", "0"]
    assert main(argv) == 0
    run = next((tmp_path / "logs").rglob("seed0"))
    for model in (p for p in run.iterdir() if p.suffix == ".zip"):
        assert_no_pickle(model)
    request.getfixturevalue("no_unpickler")
    assert main([*argv, "-n", "128", "--resume"]) == 0, capsys.readouterr().err
    newest = max((p for p in run.iterdir() if p.suffix == ".zip"), key=lambda p: p.stat().st_mtime)
    assert LAPG.load(newest).num_timesteps >= 128


def test_torchrun_checkpoint_is_version_3_and_restarts_without_any_unpickler(tmp_path: Path, request) -> None:
    from sb3_lapg.torchrun.cli import main

    argv = ["--algo", "lapg", "--env", "CartPole-v1", "--n-learners", "2", "--seed", "3", "-params", "n_steps:32",
            "-f", str(tmp_path / "run"), "--simulate"]
    assert main([*argv, "-n", str(2 * 32 * 2)]) == 0
    checkpoint = tmp_path / "run" / "checkpoint.zip"
    assert_no_pickle(checkpoint)
    before = LAPG.load(checkpoint).communication.n_iterations
    request.getfixturevalue("no_unpickler")
    assert main([*argv, "-n", str(2 * 32 * 4), "--resume"]) == 0
    assert_no_pickle(checkpoint)
    assert LAPG.load(checkpoint).communication.n_iterations > before


def test_a_discrete_space_is_rebuilt_on_a_gymnasium_whose_discrete_takes_no_dtype(monkeypatch) -> None:
    """gymnasium < 1.2.2 (the lowest claimed is 1.0.0): Discrete has no ``dtype`` argument and is always int64. The
    saved int64 space is rebuilt without it; a saved int32 one cannot be, and is refused naming the field."""
    from sb3_lapg.common import plain_data

    saved = encode(gym.spaces.Discrete(4, start=1, seed=3))
    narrow = {**saved, "dtype": encode(np.dtype(np.int32).str)}
    monkeypatch.setattr(plain_data, "_takes_dtype", lambda kind: kind != "Discrete")
    real = gym.spaces.Discrete

    def old_discrete(n, start=0, seed=None, **kwargs):  # as gymnasium 1.0's: no dtype argument
        assert not kwargs, kwargs
        return real(n, start=start, seed=seed)

    monkeypatch.setattr(gym.spaces, "Discrete", old_discrete)
    space = decode(saved, "action_space")
    assert isinstance(space, real) and space.n == 4 and space.start == 1 and space.dtype == np.int64
    with pytest.raises(plain_data.PlainDataError, match=r"action_space.*is not a valid Discrete.*always int64"):
        decode(narrow, "action_space")

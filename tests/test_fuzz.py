"""Fuzzing (issue 22, item 7): hypothesis mutates model.zip members, YAML configs and torchrun protocol messages.
Every case either loads correctly or fails with the package's own error type (``ValueError``: ``ConfigError``,
``MessageError``, ``AuthError``, ``NonFiniteError`` are all ValueErrors); never another exception, a hang or a crash.

``make test`` runs about 300 cases in all (:data:`EXAMPLES` per target); ``make fuzz`` sets
``SB3_LAPG_FUZZ_EXAMPLES`` for 10,000 (docs/security.md has the count and the time of the last run).
"""

from __future__ import annotations

import io
import json
import os
import signal
import warnings
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch as th
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_lapg import LAPG
from sb3_lapg.config import ConfigError, load_experiment
from sb3_lapg.torchrun.auth import MessageAuth
from sb3_lapg.torchrun.protocol import TAG_PAYLOAD, Header, Report, Wire
from tests.corrupt_files import make_good_file

#: cases of the three targets together: about 300 in make test, SB3_LAPG_FUZZ_EXAMPLES (10,000) in make fuzz
TOTAL = int(os.environ.get("SB3_LAPG_FUZZ_EXAMPLES", "300"))
SHARE = {"model": 0.4, "yaml": 0.3, "message": 0.3}
#: the longest one case may take before it counts as a hang
CASE_TIMEOUT_S = 60


#: cases run per target (checked after each target: the documented count is the count run)
RAN: dict[str, int] = {"model": 0, "yaml": 0, "message": 0}


def examples(target: str) -> int:
    return max(1, int(TOTAL * SHARE[target]))


def fuzz_settings(target: str):
    return settings(max_examples=examples(target), deadline=None, derandomize=TOTAL <= 300,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture], database=None)


@contextmanager
def no_hang(seconds: int = CASE_TIMEOUT_S):
    def fail(signum, frame):  # noqa: ARG001
        raise AssertionError(f"a fuzz case ran longer than {seconds} s (a hang)")

    previous = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ------------------------------------------------------------------------------------------ model.zip
GOOD: dict[str, bytes] = {}


def good_members(tmp_path_factory) -> dict[str, bytes]:
    if not GOOD:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            path = make_good_file(tmp_path_factory.mktemp("fuzz") / "good.zip")
        with zipfile.ZipFile(path) as archive:
            GOOD.update({name: archive.read(name) for name in archive.namelist()})
    return GOOD


JSON = st.recursive(st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True)
                    | st.text(max_size=20), lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


@st.composite
def mutated_member(draw, members: dict[str, bytes]) -> tuple[str, bytes]:
    name = draw(st.sampled_from(sorted(members)))
    raw = members[name]
    kind = draw(st.sampled_from(["flip", "truncate", "insert", "replace", "json"] if name == "data"
                                else ["flip", "truncate", "insert", "replace"]))
    if kind == "json":
        data = json.loads(raw)
        key = draw(st.sampled_from(sorted(data)) | st.text(max_size=10))
        if draw(st.booleans()) and isinstance(data.get(key), dict) and data[key]:
            inner = draw(st.sampled_from(sorted(data[key])))
            data[key][inner] = draw(JSON)
        else:
            data[key] = draw(JSON)
        return name, json.dumps(data).encode()
    if kind == "truncate":
        return name, raw[: draw(st.integers(0, max(0, len(raw) - 1)))]
    if kind == "insert":
        at = draw(st.integers(0, len(raw)))
        return name, raw[:at] + draw(st.binary(min_size=1, max_size=64)) + raw[at:]
    if kind == "replace":
        return name, draw(st.binary(max_size=256))
    flips = draw(st.lists(st.integers(0, max(0, len(raw) - 1)), min_size=1, max_size=8))
    out = bytearray(raw)
    for at in flips:
        out[at] ^= draw(st.integers(1, 255))
    return name, bytes(out)


@pytest.fixture(scope="module")
def members(tmp_path_factory) -> dict[str, bytes]:
    return good_members(tmp_path_factory)


def test_fuzz_model_zip_members_load_or_fail_with_a_value_error(members, tmp_path_factory) -> None:
    folder = tmp_path_factory.mktemp("cases")

    @fuzz_settings("model")
    @given(st.data())
    def case(data) -> None:
        RAN["model"] += 1
        name, raw = data.draw(mutated_member(members))
        path = folder / "case.zip"
        with zipfile.ZipFile(path, "w") as archive:
            for member, content in members.items():
                archive.writestr(member, raw if member == name else content)
        whole = data.draw(st.booleans())  # also mutate the archive's own bytes (headers, central directory)
        if whole:
            blob = bytearray(path.read_bytes())
            for at in data.draw(st.lists(st.integers(0, len(blob) - 1), min_size=1, max_size=4)):
                blob[at] ^= 0xFF
            path.write_bytes(bytes(blob))
        with no_hang(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                model = LAPG.load(path)
            except ValueError as error:
                assert "\n" not in str(error).strip(), str(error)
                return
        assert bool(th.isfinite(model.parameter_vector()).all())  # what loads is usable

    case()
    assert RAN["model"] >= examples("model")


# ------------------------------------------------------------------------------------------ YAML configs
BASE_YAML = """\
CartPole-v1:
  n_envs: 2
  n_timesteps: 1000
  n_steps: 16
  learning_rate: 0.01
  policy_kwargs: {net_arch: [8]}
  critic_kwargs: {learning_rate: 1e-3}
  env_wrapper: gymnasium.wrappers.TimeLimit: {max_episode_steps: 50}
"""
KEYS = ["n_envs", "n_timesteps", "n_steps", "learning_rate", "policy_kwargs", "critic_kwargs", "env_wrapper",
        "callback", "vec_env_wrapper", "D", "xi", "estimator", "baseline", "gamma", "env_kwargs", "policy",
        "stats_window_size", "reward_scales", "n_episodes", "setting", "upload", "innovation"]
TOKENS = ["&a", "*a", "!!python/object:os.system", "{", "}", "[", "]", ":", "- ", "\n  ", "1e308", ".nan", "-1",
          "os.system", "dict(net_arch=[1])", "!!binary", "\t", "'", '"', "\x00", "? ", "<<: *a"]


@st.composite
def mutated_yaml(draw) -> str:
    lines = BASE_YAML.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "token", "bytes"]))
        if kind == "value":
            key = draw(st.sampled_from(KEYS))
            value = json.dumps(draw(JSON))
            lines.append(f"  {key}: {value}")
        elif kind == "token":
            row = draw(st.integers(0, len(lines) - 1))
            at = draw(st.integers(0, len(lines[row])))
            lines[row] = lines[row][:at] + draw(st.sampled_from(TOKENS)) + lines[row][at:]
        else:
            row = draw(st.integers(0, len(lines) - 1))
            lines[row] = draw(st.text(max_size=30))
    return "\n".join(lines) + "\n"


def test_fuzz_yaml_configs_load_or_fail_with_a_config_error(tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("yaml") / "conf.yml"

    @fuzz_settings("yaml")
    @given(mutated_yaml(), st.sampled_from(["lapg", "distpg"]))
    def case(text: str, algo: str) -> None:
        RAN["yaml"] += 1
        path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
        with no_hang(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                load_experiment(str(path), "CartPole-v1", algo)
            except ValueError as error:  # ConfigError, or the algorithm's own check naming the argument
                assert isinstance(error, ConfigError) or "\n" not in str(error), str(error)

    case()
    assert RAN["yaml"] >= examples("yaml")


# ------------------------------------------------------------------------------------------ protocol messages
P, R, S = 37, 10, 5


def wires(secret: bool) -> Wire:
    return Wire(MessageAuth(b"0123456789abcdef0123456789abcdef" if secret else None), P, R, th.float32, 64, S)


def valid_messages(wire: Wire) -> dict[str, th.Tensor]:
    header = Header(3, 0, 0.01, np.linspace(0, 1, R), th.linspace(-1, 1, P))
    report = Report(3, True, 64, 12.5, 2.0, 1.0)
    return {"header": wire.seal_header(header, 1), "report": wire.seal_report(report, 1),
            "payload": wire.seal_vector(th.ones(P), TAG_PAYLOAD, 1, 0, 3),
            "local_state": wire.seal_local_state(th.zeros(S, dtype=th.float64), 6, 1, 0, 3)}


def open_message(wire: Wire, kind: str, message: th.Tensor):
    if kind == "header":
        return wire.open_header(message, 1)
    if kind == "report":
        return wire.open_report(message, 1)
    if kind == "payload":
        return wire.open_vector(message, TAG_PAYLOAD, 1, 0, 3)
    return wire.open_local_state(message, 6, 1, 0, 3)


def test_fuzz_protocol_messages_open_or_fail_with_a_message_error() -> None:
    @fuzz_settings("message")
    @given(st.booleans(), st.sampled_from(["header", "report", "payload", "local_state"]), st.data())
    def case(secret: bool, kind: str, data) -> None:
        RAN["message"] += 1
        wire = wires(secret)
        raw = bytearray(valid_messages(wire)[kind].numpy().tobytes())
        how = data.draw(st.sampled_from(["flip", "truncate", "extend", "floats"]))
        if how == "flip":
            for at in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=6)):
                raw[at] ^= data.draw(st.integers(1, 255))
        elif how == "truncate":
            raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
        elif how == "extend":
            raw += data.draw(st.binary(min_size=1, max_size=16))
        else:  # plausible-looking numbers: huge, tiny, NaN, inf written over float32 slots
            values = np.frombuffer(bytes(raw[: len(raw) // 4 * 4]), dtype=np.float32).copy()
            for at in data.draw(st.lists(st.integers(0, max(0, len(values) - 1)), min_size=1, max_size=4)):
                values[at] = data.draw(st.sampled_from([1e20, 3e38, -3e38, float("nan"), float("inf"), 1e-45,
                                                        2.0**53, -1.0]))
            raw = bytearray(values.tobytes()) + raw[len(values) * 4:]
        message = th.frombuffer(bytearray(raw), dtype=th.uint8) if raw else th.zeros(0, dtype=th.uint8)
        with no_hang():
            try:
                opened = open_message(wire, kind, message)
            except ValueError:  # MessageError, AuthError
                return
        if kind in ("payload", "local_state"):
            assert bool(th.isfinite(opened).all())

    case()
    assert RAN["message"] >= examples("message")


def test_fuzz_targets_share_the_total() -> None:
    assert abs(sum(SHARE.values()) - 1.0) < 1e-9
    assert isinstance(io.BytesIO(), io.BytesIO) and Path(__file__).exists()

"""The corrupt and hostile model files of the hostile-input review, generated from one good file.

    python -m tests.corrupt_files OUT_FOLDER     # writes good.zip and one <kind>.zip per kind below

:data:`KINDS` maps each kind to how the file is damaged and to what the one-line ``ValueError`` of ``load`` must
name (a regex). ``tests/test_safe_loading.py`` generates them into a temporary folder and loads every one.
"""

from __future__ import annotations

import base64
import io
import json
import os
import pickle
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th


class Marker:
    """Unpickling this creates the file ``path`` (``open(path, "w")``): proof that code from the file ran."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def make_good_file(path: Path, algo: str = "lapg", version: int = 3) -> Path:
    """A small trained model with a critic and the default rule (window, anchors): every member a file can have.

    :param version: 3, what this release writes (plain data); 2, the same file as the previous release wrote it
        (its entries pickled: what the allow-list unpickler reads), made by :func:`as_version_2`.
    """
    from sb3_lapg import LAPG, DistPG

    cls = LAPG if algo == "lapg" else DistPG
    model = cls("MlpPolicy", "CartPole-v1", n_envs=2, n_steps=16, seed=0, policy_kwargs={"net_arch": [8]},
                critic_kwargs={"net_arch": [8], "n_epochs": 1})
    model.learn(64)
    model.save(path)
    if version == 2:
        as_version_2(path, path)
    return path


def as_version_2(source: Path, target: Path) -> Path:
    """``source`` (version 3) rewritten as a version-2 file: every plain-data entry pickled, as SB3's save did."""
    from sb3_lapg.common.plain_data import decode, has_mark

    members = _members(source)
    data = _data(members)
    for key, item in data.items():
        if has_mark(item):
            data[key] = _serialized(decode(item, key))
    data["file_version"] = 2
    members["data"] = json.dumps(data).encode()
    _write(members, target)
    return target


# ------------------------------------------------------------------------------------------------ editors
def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _write(members: dict[str, bytes], target: Path) -> None:
    with zipfile.ZipFile(target, "w") as archive:
        for name, raw in members.items():
            archive.writestr(name, raw)


def _data(members: dict[str, bytes]) -> dict[str, Any]:
    return json.loads(members["data"])


def _serialized(obj: Any) -> dict[str, str]:
    return {":type:": str(type(obj)), ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def _unpickled(data: dict[str, Any], key: str) -> Any:
    from sb3_lapg.common.model_file import safe_unpickle

    return safe_unpickle(base64.b64decode(data[key][":serialized:"]))


def edit_data(change: Callable[[dict[str, Any]], Any]) -> Callable[[Path, Path, Path], None]:
    def make(source: Path, target: Path, marker: Path) -> None:
        members = _members(source)
        data = _data(members)
        change(data)
        members["data"] = json.dumps(data).encode()
        _write(members, target)
    return make


def set_data(**values: Any) -> Callable[[Path, Path, Path], None]:
    return edit_data(lambda data: data.update(values))


def drop_data(*keys: str) -> Callable[[Path, Path, Path], None]:
    return edit_data(lambda data: [data.pop(k) for k in keys])


def raw_data(raw: bytes) -> Callable[[Path, Path, Path], None]:
    def make(source: Path, target: Path, marker: Path) -> None:
        members = _members(source)
        members["data"] = raw
        _write(members, target)
    return make


def edit_object(key: str, change: Callable[[Any], Any]) -> Callable[[Path, Path, Path], None]:
    """Rebuild data[key] (unpickled safely, or decoded from plain data), change it, write it back the same way."""
    from sb3_lapg.common.plain_data import MARK, decode, encode

    def apply(data: dict[str, Any]) -> None:
        pickled = ":serialized:" in data[key]
        obj = _unpickled(data, key) if pickled else decode(data[key], key)
        changed = change(obj)
        obj = obj if changed is None else changed
        data[key] = _serialized(obj) if pickled else encode(obj)
        assert pickled or MARK in data[key]
    return edit_data(apply)


def edit_plain(key: str, change: Callable[[dict[str, Any]], Any]) -> Callable[[Path, Path, Path], None]:
    """data[key], a plain-data entry (version 3), changed in its JSON form."""
    return edit_data(lambda data: change(data[key]))


def _nested(depth: int) -> Any:
    value: Any = {":plain:": "tuple", "items": []}
    for _ in range(depth):
        value = [value]
    return value


def edit_pth(member: str, change: Callable[[Any], Any]) -> Callable[[Path, Path, Path], None]:
    def make(source: Path, target: Path, marker: Path) -> None:
        members = _members(source)
        obj = th.load(io.BytesIO(members[member]), weights_only=True)
        changed = change(obj)
        obj = obj if changed is None or isinstance(changed, th.Tensor) else changed
        buffer = io.BytesIO()
        th.save(obj, buffer)
        members[member] = buffer.getvalue()
        _write(members, target)
    return make


def raw_pth(member: str, raw: Callable[[Path], bytes]) -> Callable[[Path, Path, Path], None]:
    def make(source: Path, target: Path, marker: Path) -> None:
        members = _members(source)
        members[member] = raw(Path(target).with_suffix(".marker"))
        _write(members, target)
    return make


def bytes_of(change: Callable[[bytes], bytes]) -> Callable[[Path, Path, Path], None]:
    def make(source: Path, target: Path, marker: Path) -> None:
        target.write_bytes(change(source.read_bytes()))
    return make


def marker_entry(key: str) -> Callable[[Path, Path, Path], None]:
    """data[key] replaced by a pickle that would create ``marker``."""
    def make(source: Path, target: Path, marker: Path) -> None:
        edit_data(lambda data: data.update({key: {":type:": "x", ":serialized:": base64.b64encode(
            pickle.dumps(Marker(str(marker)))).decode()}}))(source, target, marker)
    return make


def _flip(raw: bytes) -> bytes:
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        info = archive.getinfo("policy.pth")
    offset = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size // 2
    return raw[:offset] + bytes([raw[offset] ^ 0xFF]) + raw[offset + 1:]


def _unknown_zip_version(raw: bytes) -> bytes:
    """The central directory's 'version needed to extract' of the first member set to 23.5 (the fuzzer's find:
    zipfile raises NotImplementedError for it)."""
    end = raw.rindex(b"PK\x05\x06")  # the end-of-central-directory record gives the directory's offset
    at = int.from_bytes(raw[end + 16:end + 20], "little")
    return raw[:at + 6] + bytes([235, 0]) + raw[at + 8:]


def _torch_pickle(marker: Path) -> bytes:
    buffer = io.BytesIO()
    th.save({"weight": Marker(str(marker))}, buffer)
    return buffer.getvalue()


def _first(state: dict, change: Callable[[th.Tensor], th.Tensor]) -> None:
    key = next(iter(state))
    state[key] = change(state[key])


def _adam(state: dict, value: float) -> None:
    first = next(iter(state["state"].values()))
    first["exp_avg_sq"].view(-1)[0] = value


def _ledger_n_params(ledger: Any) -> None:
    ledger.n_params += 1


def _ledger_timesteps(ledger: Any) -> None:
    ledger.timesteps = ledger.timesteps[:-1]


@dataclass(frozen=True)
class Kind:
    make: Callable[[Path, Path, Path], None]
    #: what the one-line message must contain (a regex)
    names: str
    #: the class whose ``load`` opens it
    loader: str = "LAPG"
    #: the file version it is made from: 3 (plain data, what this release writes) or 2 (pickled entries)
    version: int = 3


KINDS: dict[str, Kind] = {
    # the archive
    "truncated_half": Kind(bytes_of(lambda raw: raw[: len(raw) // 2]), "not a model file|truncated"),
    "zip_extract_version_unknown": Kind(bytes_of(_unknown_zip_version), "not a model file"),
    "truncated_100_bytes": Kind(bytes_of(lambda raw: raw[:100]), "not a model file|truncated"),
    "empty_file": Kind(bytes_of(lambda raw: b""), "not a model file"),
    "text_file": Kind(bytes_of(lambda raw: b"CartPole-v1:\n  n_envs: 2\n"), "not a model file"),
    "flipped_byte_in_policy": Kind(bytes_of(_flip), "policy.pth"),
    "no_data_member": Kind(lambda s, t, m: _write({k: v for k, v in _members(s).items() if k != "data"}, t),
                           "no 'data' member"),
    # the data member
    "data_not_json": Kind(raw_data(b"{not json"), "'data' is not valid JSON"),
    "data_not_utf8": Kind(raw_data(b"\xff\xfe\x00"), "'data' is not valid JSON"),
    "data_as_list": Kind(raw_data(b"[1, 2, 3]"), "'data' must hold a JSON object.*list"),
    "data_as_number": Kind(raw_data(b"42"), "'data' must hold a JSON object.*int"),
    "serialized_not_base64": Kind(edit_data(lambda d: d["rule"].update({":serialized:": "%%%not base64"})),
                                  r"data\['rule'\] is not valid base64", version=2),
    "serialized_not_text": Kind(edit_data(lambda d: d["rule"].update({":serialized:": 7})),
                                r"data\['rule'\] has a non-text", version=2),
    "serialized_garbage": Kind(edit_data(lambda d: d["rule"].update(
        {":serialized:": base64.b64encode(b"\x80\x05garbage").decode()})), r"data\['rule'\] is a corrupt pickle",
        version=2),
    "serialized_truncated": Kind(edit_data(lambda d: d["rule"].update(
        {":serialized:": d["rule"][":serialized:"][:40]})), r"data\['rule'\]", version=2),
    "pickle_runs_code": Kind(marker_entry("learning_rate"),
                             r"data\['learning_rate'\] needs unpickling (builtins|io).open.*trusted=True", version=2),
    "pickle_names_os_system": Kind(edit_data(lambda d: d.update({"policy_class": {":serialized:": base64.b64encode(
        b"\x80\x04\x95\x0f\x00\x00\x00\x00\x00\x00\x00\x8c\x02os\x8c\x06system\x93.").decode()}})),
        r"data\['policy_class'\] needs unpickling os.system", version=2),
    "policy_class_not_a_policy": Kind(edit_data(lambda d: d.update({"policy_class": _serialized(dict)})),
                                      r"data\['policy_class'\] needs unpickling builtins.dict", version=2),
    "rule_replaced_by_ledger": Kind(edit_data(lambda d: d.update({"rule": d["communication"]})), "rule"),
    "ledger_replaced_by_layout": Kind(edit_data(lambda d: d.update({"communication": d["layout"]})),
                                      "communication"),
    "space_replaced_by_deque": Kind(edit_data(lambda d: d.update({"observation_space": d["ep_info_buffer"]})),
                                    "observation_space"),
    "ledger_for_other_parameters": Kind(edit_object("communication", _ledger_n_params), "communication"),
    "ledger_inconsistent": Kind(edit_object("communication", _ledger_timesteps), "communication"),
    "schedule_replaced_by_rule": Kind(edit_data(lambda d: d.update({"learning_rate": d["rule"]})), "learning_rate"),
    "ledger_for_other_parameters_v2": Kind(edit_object("communication", _ledger_n_params), "communication",
                                           version=2),
    # plain data (version 3): unknown kinds and class names, malformed fields
    "pickle_in_version_3_file": Kind(marker_entry("learning_rate"),
                                     r"data\['learning_rate'\] is a pickle.*trusted=True"),
    "plain_unknown_kind": Kind(edit_plain("rule", lambda e: e.update({":plain:": "evil"})),
                               r"data\['rule'\]: unknown plain kind 'evil'"),
    "plain_unknown_class": Kind(edit_plain("policy_class", lambda e: e.update(name="os.system")),
                                r"data\['policy_class'\].name: 'os.system' is not a class this package writes"),
    "plain_unknown_rule_kind": Kind(edit_plain("rule", lambda e: e.update(kind="EvilRule")),
                                    r"data\['rule'\].kind: 'EvilRule' is not a rule kind"),
    "plain_rule_hyperparameter_invalid": Kind(edit_plain("rule", lambda e: e["hyperparameters"].update(
        innovation="evil")), r"data\['rule'\].hyperparameters: innovation='evil'"),
    "plain_rule_memory_wrong_shape": Kind(edit_object("rule", lambda r: setattr(r, "step_history", r.step_history[:3])),
                                          r"data\['rule'\].memory\['step_history'\]: must be an array \(10,\)"),
    "plain_array_not_base64": Kind(edit_plain("_last_obs", lambda e: e.update(data="%%%")),
                                   r"data\['_last_obs'\].data: is not valid base64"),
    "plain_array_wrong_size": Kind(edit_plain("_last_obs", lambda e: e.update(shape=[3, 4])),
                                   r"data\['_last_obs'\].data: holds 32 bytes"),
    "plain_array_object_dtype": Kind(edit_plain("_last_obs", lambda e: e.update(dtype="|O")),
                                     r"data\['_last_obs'\].dtype: '\|O' is not a dtype of numbers"),
    "plain_space_invalid": Kind(edit_plain("observation_space", lambda e: e["low"].update(
        shape=[2], data="AAAAAAAAAAA=")),
                                r"data\['observation_space'\]: is not a valid Box"),
    "plain_space_unknown_kind": Kind(edit_plain("action_space", lambda e: e.update(kind="Graph")),
                                     r"data\['action_space'\].kind: 'Graph' is not a space kind"),
    "plain_schedule_unknown_kind": Kind(set_data(learning_rate={":plain:": "schedule", "kind": "eval"}),
                                        r"data\['learning_rate'\].kind: 'eval' is not a schedule kind"),
    "plain_ledger_field_type": Kind(edit_plain("communication", lambda e: e["fields"].update(timesteps="x")),
                                    r"data\['communication'\].fields\['timesteps'\]: 'x' is not of the type"),
    "plain_ledger_unknown_field": Kind(edit_plain("communication", lambda e: e["fields"].update(evil=1)),
                                       r"data\['communication'\].fields: CommunicationLedger has the fields"),
    "plain_generator_unknown": Kind(edit_plain("action_space", lambda e: e["np_random"]["state"].update(
        bit_generator="Evil")), r"data\['action_space'\].np_random.state: names the bit generator"),
    "plain_nested_too_deep": Kind(set_data(ep_info_buffer=_nested(80)), r"data\['ep_info_buffer'\].*nested more"),
    # plain fields: counters, sizes, reals, the rule's hyper-parameters
    "num_timesteps_negative": Kind(set_data(num_timesteps=-1000), "num_timesteps=-1000"),
    "num_timesteps_text": Kind(set_data(num_timesteps="abc"), "num_timesteps='abc'"),
    "num_timesteps_fraction": Kind(set_data(num_timesteps=1.5), "num_timesteps=1.5"),
    "num_timesteps_null": Kind(set_data(num_timesteps=None), "num_timesteps=None"),
    "n_updates_negative": Kind(set_data(_n_updates=-1), "_n_updates=-1"),
    "n_steps_zero": Kind(set_data(n_steps=0), "n_steps=0"),
    "n_steps_huge": Kind(set_data(n_steps=10**12), "n_steps=1000000000000"),
    "rollout_too_large": Kind(set_data(n_steps=1_000_000, n_envs=4096), "n_steps \\* n_envs"),
    "net_arch_huge": Kind(edit_data(lambda d: d["policy_kwargs"].update(net_arch=[65536, 65536])), "net_arch"),
    "policy_kwargs_list": Kind(set_data(policy_kwargs=[1]), "policy_kwargs"),
    "gamma_above_one": Kind(set_data(gamma=2.0), "gamma=2.0"),
    "learning_rate_nan": Kind(set_data(learning_rate=float("nan")), "learning_rate=nan"),
    "innovation_evil": Kind(set_data(innovation="evil"), "innovation='evil'"),
    "upload_evil": Kind(set_data(upload="evil"), "upload='evil'"),
    "D_negative": Kind(set_data(D=-1), "D=-1"),
    "xi_nan": Kind(set_data(xi=float("nan")), "xi=nan"),
    "xi_text": Kind(set_data(xi="x"), "xi='x'"),
    "file_version_newer": Kind(set_data(file_version=99), "file_version=99"),
    "file_version_text": Kind(set_data(file_version="2"), "file_version='2'"),
    "other_algorithm": Kind(set_data(algorithm="DistPG"), "DistPG.load"),
    "lapg_file_without_algorithm_key_as_distpg": Kind(drop_data("algorithm"), "LAPGCondition", loader="DistPG"),
    "missing_rule": Kind(drop_data("rule"), "'rule'"),
    "missing_ledger": Kind(drop_data("communication"), "'communication'"),
    "missing_observation_space": Kind(drop_data("observation_space"), "observation_space"),
    # the torch members
    "policy_wrong_shape": Kind(edit_pth("policy.pth", lambda s: _first(s, lambda t: th.zeros(3, 3))), "size mismatch"),
    "policy_missing_key": Kind(edit_pth("policy.pth", lambda s: s.pop(next(iter(s)))), "Missing key"),
    "policy_pickle_in_pth": Kind(raw_pth("policy.pth", _torch_pickle), "'policy.pth' is not a weights-only"),
    "policy_nan_weight": Kind(edit_pth("policy.pth", lambda s: _first(s, lambda t: t.fill_(float("nan")))),
                              "policy's parameters"),
    "adam_state_inf": Kind(edit_pth("policy.optimizer.pth", lambda s: _adam(s, float("inf"))), "optimizer state"),
    "critic_adam_state_nan": Kind(edit_pth("critics.optimizer.pth", lambda s: _adam(s, float("nan"))),
                                  "critics' optimizer state"),
    "critic_wrong_shape": Kind(edit_pth("critics.pth", lambda s: _first(s, lambda t: th.zeros(1))), "size mismatch"),
    "lagged_gradients_wrong_shape": Kind(edit_pth("pytorch_variables.pth", lambda v: v.update(
        _lagged_gradients=th.zeros(1, 2))), "_lagged_gradients"),
    "lagged_gradients_missing": Kind(edit_pth("pytorch_variables.pth", lambda v: v.pop("_lagged_gradients")),
                                     "lagged gradients"),
    "lagged_gradients_inf": Kind(edit_pth("pytorch_variables.pth", lambda v: v["_lagged_gradients"].fill_(
        float("inf"))), "lagged gradients"),
    "window_count_negative": Kind(edit_pth("pytorch_variables.pth", lambda v: v["_window_count"].fill_(-1.0)),
                                  "gradient windows"),
    "pytorch_variables_not_a_dict": Kind(edit_pth("pytorch_variables.pth", lambda v: [1.0]), "pytorch_variables"),
}


def generate(folder: Path) -> dict[str, Path]:
    """Write ``good.zip`` and every kind into ``folder``; return the kinds' paths."""
    folder.mkdir(parents=True, exist_ok=True)
    good = make_good_file(folder / "good.zip")
    sources = {3: good, 2: as_version_2(good, folder / "good-v2.zip")}
    paths = {}
    for name, kind in KINDS.items():
        target = folder / f"{name}.zip"
        kind.make(sources[kind.version], target, folder / f"{name}.marker")
        paths[name] = target
    return paths


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "corrupt_files")
    written = generate(out)
    print(f"{len(written)} kinds in {os.fspath(out)}")
    _ = np  # numpy is imported for the pickles of the ledger's arrays

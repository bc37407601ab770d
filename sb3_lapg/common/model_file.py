"""Reading a model file without running code from it.

SB3 stores what JSON cannot hold (the policy class, the spaces, the schedule, the ledger, the rule) as cloudpickle in
the zip's ``data`` member, and unpickles it on load: a crafted file runs arbitrary code. :func:`read_safely` opens
the archive itself, with sizes bounded before anything is decompressed, and rebuilds those entries with an
allow-list unpickler in the manner of ``torch.load(weights_only=True)``: a pickle may name only the classes listed
in :data:`ALLOWED` (this package's policies, rules, ledger and layout; SB3's schedules and rollout buffers;
gymnasium's spaces; numpy arrays and random generators; ``collections.deque``), may call only the reconstructors
in :data:`CALLABLE`, and may build instances only of plain-state classes. Anything else (a function, a module
attribute, a class of another package) refuses the file in one line naming the entry and the opt-in,
``trusted=True`` (``--trust-file`` on the command lines), which is SB3's own behaviour, with its risk.

Every ``.pth`` member is read with ``torch.load(weights_only=True)``; a member that is not one gives one line too.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import os
import pickle
import zipfile
from typing import Any

import torch as th

from sb3_lapg.common.plain_data import MARK, POLICY_KWARGS_CLASSES, PlainDataError, decode, has_mark

#: the first file version whose ``data`` is plain data (:mod:`sb3_lapg.common.plain_data`), never a pickle
PLAIN_FILE_VERSION = 3

#: largest decompressed member of a model file (parameters included), and largest ``data`` member
MAX_MEMBER_BYTES = 4 << 30
MAX_DATA_BYTES = 256 << 20

TRUST_HINT = ("load it with trusted=True (--trust-file on the command line) only if you trust where the file comes "
              "from: that unpickles it as SB3 does, which can run any code")

_RULES = ("AlwaysUpload", "LAPGCondition", "CommunicationRule", "UploadWindow")
_SPACES = ("box.Box", "discrete.Discrete", "multi_discrete.MultiDiscrete", "multi_binary.MultiBinary",
           "dict.Dict", "tuple.Tuple")
_NUMPY_CORE = ("numpy._core.numeric", "numpy.core.numeric", "numpy._core.multiarray", "numpy.core.multiarray")
#: (module, name) a pickle in a model file may name
ALLOWED: frozenset[tuple[str, str]] = frozenset(
    {("sb3_lapg.common.rules", name) for name in _RULES}
    | {("sb3_lapg.common.adaptive_rule", "AdaptiveLAPG")}
    | {("sb3_lapg.common.ledger", "CommunicationLedger"), ("sb3_lapg.common.layout", "LearnerLayout"),
       ("sb3_lapg.common.policies", "ActorPolicy"), ("sb3_lapg.common.policies", "ActorCnnPolicy"),
       ("sb3_lapg.common.policies", "MultiInputActorPolicy"),
       ("sb3_lapg.common.multi_agent_policy", "MultiAgentPolicy"),
       ("sb3_lapg.common.multi_agent_cnn", "MultiAgentCnnPolicy"),
       ("stable_baselines3.common.utils", "FloatSchedule"), ("stable_baselines3.common.utils", "ConstantSchedule"),
       ("stable_baselines3.common.utils", "LinearSchedule"),
       ("stable_baselines3.common.buffers", "RolloutBuffer"), ("stable_baselines3.common.buffers", "DictRolloutBuffer"),
       ("collections", "deque"), ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset"),
       ("builtins", "complex"), ("numpy", "dtype"), ("numpy", "ndarray"),
       ("numpy.random._pickle", "__generator_ctor"), ("numpy.random._pickle", "__bit_generator_ctor"),
       ("numpy.random._pcg64", "PCG64"), ("numpy.random._mt19937", "MT19937"),
       ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"), ("numpy.random.bit_generator", "SeedSequence")}
    | {(f"gymnasium.spaces.{m.split('.')[0]}", m.split(".")[1]) for m in _SPACES}
    | {(m, n) for m in _NUMPY_CORE for n in ("_frombuffer", "_reconstruct", "scalar")}
)
#: what a pickle may call (REDUCE): reconstructors that build data from data, never user code
CALLABLE: frozenset[tuple[str, str]] = frozenset(
    {("collections", "deque"), ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset"),
     ("builtins", "complex"), ("numpy", "dtype"),
     ("numpy.random._pickle", "__generator_ctor"), ("numpy.random._pickle", "__bit_generator_ctor"),
     ("numpy.random._pcg64", "PCG64"), ("numpy.random._mt19937", "MT19937"),
     ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence")}
    | {(m, n) for m in _NUMPY_CORE for n in ("_frombuffer", "_reconstruct", "scalar")}
)


_POLICY_CLASSES: set[tuple[str, str]] = set()


def allowed_names() -> frozenset[tuple[str, str]]:
    """:data:`ALLOWED`, :data:`POLICY_KWARGS_CLASSES` and SB3's feature extractors."""
    if not _POLICY_CLASSES:
        from stable_baselines3.common import torch_layers

        classes = [*POLICY_KWARGS_CLASSES, torch_layers.FlattenExtractor, torch_layers.NatureCNN,
                   torch_layers.CombinedExtractor]
        _POLICY_CLASSES.update((c.__module__, c.__qualname__) for c in classes)
    return ALLOWED | _POLICY_CLASSES


class RefusedPickle(Exception):
    """A pickle names or calls something outside the allow-list."""


class _AllowListUnpickler(pickle._Unpickler):  # the Python unpickler: its REDUCE and NEWOBJ can be checked
    dispatch = dict(pickle._Unpickler.dispatch)

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in allowed_names():
            raise RefusedPickle(f"{module}.{name}")
        obj = super().find_class(module, name)
        self._names[id(obj)] = (module, name)
        return obj

    def load_reduce(self) -> None:
        func = self.stack[-2]
        if self._names.get(id(func)) not in CALLABLE:
            raise RefusedPickle(f"a call of {getattr(func, '__qualname__', type(func).__name__)}")
        super().load_reduce()

    def _check_new(self, cls: Any) -> None:
        # instances of the allowed classes are built from their state (object.__new__, then __setstate__/__dict__)
        if not isinstance(cls, type) or id(cls) not in self._names or cls.__new__ is not object.__new__ and \
                self._names[id(cls)] not in CALLABLE:
            raise RefusedPickle(f"an instance of {getattr(cls, '__qualname__', type(cls).__name__)}")

    def load_newobj(self) -> None:
        self._check_new(self.stack[-2])
        super().load_newobj()

    def load_newobj_ex(self) -> None:
        self._check_new(self.stack[-3])
        super().load_newobj_ex()

    dispatch[pickle.REDUCE[0]] = load_reduce
    dispatch[pickle.NEWOBJ[0]] = load_newobj
    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex
    for _op in (pickle.INST, pickle.OBJ, pickle.EXT1, pickle.EXT2, pickle.EXT4, pickle.PERSID, pickle.BINPERSID):
        dispatch[_op[0]] = lambda self, _op=_op: (_ for _ in ()).throw(RefusedPickle(f"opcode {_op!r}"))

    def __init__(self, file: io.BytesIO) -> None:
        super().__init__(file)
        self._names: dict[int, tuple[str, str]] = {}


def safe_unpickle(raw: bytes) -> Any:
    """``raw`` unpickled with the allow-list (:class:`RefusedPickle` for anything outside it)."""
    return _AllowListUnpickler(io.BytesIO(raw)).load()


def file_label(path: Any) -> str:
    """How messages name a model file: its path quoted, the file name kept whole when a long folder is cut."""
    if not isinstance(path, (str, os.PathLike)):
        return f"the {type(path).__name__} given"
    text = os.fspath(path)
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    if len(text) > 100:
        base = os.path.basename(text)[-80:]
        text = f"...{os.sep}{base}"
    return repr(text)


def _with_zip_suffix(path: Any) -> Any:
    """``path`` as SB3's ``open_path`` opens it: with ``.zip`` added where only that file exists."""
    if isinstance(path, (str, os.PathLike)) and not os.fspath(path).endswith(".zip") and \
            not os.path.exists(path) and os.path.exists(f"{os.fspath(path)}.zip"):
        return f"{os.fspath(path)}.zip"
    return path


def read_safely(path: Any, custom_objects: dict[str, Any] | None = None) -> dict[str, Any]:
    """Check the model file ``path`` and rebuild its pickled ``data`` entries without running code from it.

    :return: the entries rebuilt, to be passed to SB3's ``load`` as ``custom_objects`` (with the caller's own
        ``custom_objects`` in their place: those are never read from the file), so that SB3 unpickles nothing.
    :raise ValueError: one line naming the file and the member or entry, for a file that is not a model file, is
        truncated, too large, holds a member that is not weights-only, or needs unpickling outside the allow-list.
    """
    name = file_label(path)
    path = _with_zip_suffix(path)
    custom_objects = dict(custom_objects or {})
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as error:  # 'zip file version'
        # "wasn't a zip-file": SB3's own words for it, which users' code may match
        raise ValueError(f"{name} is not a model file: it wasn't a zip-file, or is truncated ({error})") from None
    with archive:
        infos = archive.infolist()
        for info in infos:
            if info.file_size > MAX_MEMBER_BYTES:
                raise ValueError(f"{name}: member {info.filename!r} would decompress to {info.file_size} bytes, more "
                                 f"than the limit of {MAX_MEMBER_BYTES}; the file is corrupt or hostile")
        names = [info.filename for info in infos]
        if "data" not in names:
            raise ValueError(f"{name} is not a model file: it has no 'data' member")
        data_info = archive.getinfo("data")
        if data_info.file_size > MAX_DATA_BYTES:
            raise ValueError(f"{name}: member 'data' is {data_info.file_size} bytes, more than the limit of "
                             f"{MAX_DATA_BYTES}")
        try:
            for member in names:  # reads every member whole: checks the CRCs (truncation, bit flips)
                raw = archive.read(member)
                if member.endswith(".pth"):
                    _check_weights_only(raw, name, member)
                elif member == "data":
                    text = raw
        except (zipfile.BadZipFile, EOFError, OSError, RuntimeError, NotImplementedError) as error:
            raise ValueError(f"{name}: member {member!r} cannot be read (truncated or corrupt: {error})") from None
    try:
        data = json.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise ValueError(f"{name}: member 'data' is not valid JSON ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{name}: member 'data' must hold a JSON object of the model's attributes; got a "
                         f"{type(data).__name__}")
    _check_plain_fields(data, name)
    rebuilt: dict[str, Any] = {}
    for key, item in data.items():
        if key in custom_objects:
            continue
        if key in REBUILT_ON_LOAD:  # never read: SB3's _setup_model makes it again from learning_rate
            rebuilt[key] = None
            continue
        if isinstance(item, dict) and ":serialized:" in item:
            if data.get("file_version") == PLAIN_FILE_VERSION:  # no unpickler at all for a file of this release
                raise ValueError(f"{name}: data[{key!r}] is a pickle{_pickle_names(item)}, which a version-"
                                 f"{PLAIN_FILE_VERSION} file of sb3-lapg holds only for a value of your own (a "
                                 f"lambda, a class); {TRUST_HINT}")
            rebuilt[key] = _rebuild(item, key, name)
        elif has_mark(item):  # plain data (file version 3): rebuilt from its kinds, nothing is unpickled
            rebuilt[key] = _rebuild_plain(item, key, name)
    for key, what in REQUIRED.items():
        if key not in data and key not in custom_objects:
            raise ValueError(f"{name}: the model file lacks its {what} ({key!r}); the file is corrupt or was not "
                             "written by sb3-lapg")
    for key, obj in rebuilt.items():
        _check_entry_type(key, obj, name)
    return {**rebuilt, **custom_objects}


def _pickle_names(item: dict[str, Any]) -> str:
    """What a pickle names (its GLOBAL and STACK_GLOBAL opcodes), read with pickletools, which parses the opcodes
    and runs none of them: for the message only."""
    import pickletools

    names: list[str] = []
    strings: list[str] = []
    try:
        raw = base64.b64decode(str(item[":serialized:"]).encode(), validate=True)
        for opcode, arg, _ in pickletools.genops(raw):
            if opcode.name == "GLOBAL":
                names.append(str(arg).replace(" ", "."))
            elif opcode.name == "STACK_GLOBAL" and len(strings) >= 2:
                names.append(f"{strings[-2]}.{strings[-1]}")
            elif isinstance(arg, str):
                strings.append(arg)
    except Exception:  # noqa: BLE001, S110 - a malformed pickle: whatever was read before is named
        pass
    return f" (naming {', '.join(dict.fromkeys(names))})"[:300] if names else ""


def _rebuild_plain(item: Any, key: str, name: str) -> Any:
    try:
        return decode(item, f"data[{key!r}]")
    except (PlainDataError, OverflowError, TypeError, MemoryError) as error:  # the last ones: a safety net
        raise ValueError(f"{name}: {' '.join(str(error).split())[:400]}; the file is corrupt") from None


def read_plain_entries(path: Any, custom_objects: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """For ``trusted=True``: the plain-data entries of ``path`` rebuilt (SB3 would take them for plain dicts), with
    the caller's ``custom_objects`` in their place; SB3 unpickles the rest. A file this cannot read is left to SB3."""
    path = _with_zip_suffix(path)
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except Exception:  # noqa: BLE001 - SB3's own load reports what is wrong with the file
        return custom_objects
    if not isinstance(data, dict):
        return custom_objects
    name, custom_objects = file_label(path), dict(custom_objects or {})
    rebuilt = {key: _rebuild_plain(item, key, name) for key, item in data.items()
               if key not in custom_objects and not (isinstance(item, dict) and ":serialized:" in item)
               and has_mark(item)}
    return {**rebuilt, **custom_objects}


#: entries SB3 rebuilds on load whatever the file holds (``lr_schedule`` from ``learning_rate``): not unpickled
REBUILT_ON_LOAD = frozenset({"lr_schedule"})
#: the entries every file of this package has (a trained model without its rule or ledger cannot be resumed)
REQUIRED = {"policy_class": "policy class", "observation_space": "observation space",
            "action_space": "action space", "rule": "communication rule", "communication": "communication ledger"}
#: the names pytorch_variables.pth may hold (SB3 sets each on the model; anything else is refused)
TORCH_VARIABLES = frozenset({"_lagged_gradients", "_anchor_parameters", "_window_sum", "_window_count",
                             "_codec_residual", "_codec_encoded", "learner_local_states", "learner_critic_states"})


def _expected_types() -> dict[str, tuple[Any, str]]:
    from collections import deque

    import numpy as np
    from gymnasium import spaces
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    from sb3_lapg.common.layout import LearnerLayout
    from sb3_lapg.common.ledger import CommunicationLedger
    from sb3_lapg.common.rules import CommunicationRule

    def subclass(base: type) -> Any:
        return lambda obj: isinstance(obj, type) and issubclass(obj, base)

    def instance(*types: type) -> Any:
        return lambda obj: isinstance(obj, types)

    return {"policy_class": (subclass(BasePolicy), "a policy class"),
            "rollout_buffer_class": (subclass(RolloutBuffer), "a rollout buffer class"),
            "observation_space": (instance(spaces.Space), "a gymnasium space"),
            "action_space": (instance(spaces.Space), "a gymnasium space"),
            "rule": (instance(CommunicationRule), "a communication rule"),
            "communication": (instance(CommunicationLedger), "a communication ledger"),
            "layout": (instance(LearnerLayout), "a learner layout"),
            "lr_schedule": (instance(FloatSchedule, ConstantSchedule, LinearSchedule), "a schedule"),
            "learning_rate": (instance(FloatSchedule, ConstantSchedule, LinearSchedule), "a schedule"),
            "ep_info_buffer": (lambda obj: isinstance(obj, deque) and all(isinstance(e, dict) for e in obj),
                               "a deque of episode records"),
            "ep_success_buffer": (instance(deque), "a deque"),
            "_last_obs": (instance(np.ndarray, dict), "an array"),
            "_last_episode_starts": (instance(np.ndarray), "an array")}


def _check_entry_type(key: str, obj: Any, name: str) -> None:
    expected = _expected_types().get(key)
    if expected is not None and obj is not None and not expected[0](obj):
        raise ValueError(f"{name}: data[{key!r}] is {type(obj).__name__ if not isinstance(obj, type) else obj!r}, "
                         f"not {expected[1]}; the file is corrupt")


#: plain fields of ``data``: (low, high) of a real number (None: unbounded); checked before anything is built
REAL_FIELDS: dict[str, tuple[float | None, float | None]] = {
    "gamma": (0.0, 1.0), "gae_lambda": (0.0, 1.0), "ent_coef": (None, None), "vf_coef": (None, None),
    "learning_rate": (0.0, None), "max_grad_norm": (0.0, math.inf)}


def _check_plain_fields(data: dict[str, Any], name: str) -> None:
    """The plain values SB3 and the constructors would act on before any check: counters, sizes (before the policy
    and the rollout buffer are allocated), reals, ``policy_kwargs``."""
    from sb3_lapg import limits

    def bad(field: str, allowed: str) -> ValueError:
        return ValueError(f"{name}: {field}={_short(data[field])} is invalid: it must be {allowed}; the file is "
                          "corrupt")

    for field in COUNTERS:
        value = data.get(field)
        if field in data and value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                                      or value < 0):
            raise bad(field, "an integer >= 0")
    for field, top in (("n_steps", limits.MAX_N_STEPS), ("n_envs", limits.MAX_SUB_ENVS)):
        if isinstance(data.get(field), int) and not 1 <= data[field] <= top:
            raise bad(field, f"an integer in [1, {top}]")
    if isinstance(data.get("n_steps"), int) and isinstance(data.get("n_envs"), int) and \
            data["n_steps"] * data["n_envs"] > limits.MAX_ROLLOUT_ROWS:
        raise ValueError(f"{name}: n_steps * n_envs = {data['n_steps'] * data['n_envs']} rollout rows, more than "
                         f"the limit of {limits.MAX_ROLLOUT_ROWS}; the file is corrupt")
    for field, (low, high) in REAL_FIELDS.items():
        if field not in data or isinstance(data[field], dict) and (":serialized:" in data[field] or
                                                                   MARK in data[field]):
            continue  # a schedule object as learning_rate: rebuilt, and its type checked, below
        value = data[field]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) or \
                (high is not math.inf and not math.isfinite(value)) or (low is not None and value < low) or \
                (high is not None and value > high):
            raise bad(field, "a finite number" + (f" in [{low}, {high}]" if low is not None and high is not None
                                                  else f" >= {low}" if low is not None else ""))
    kwargs = data.get("policy_kwargs", {})
    if kwargs is not None and not isinstance(kwargs, dict):
        raise bad("policy_kwargs", "a mapping")
    arch = (kwargs or {}).get("net_arch")
    if arch is not None:
        nets = arch.values() if isinstance(arch, dict) else [arch]
        for layers in nets:
            if not isinstance(layers, list) or len(layers) > limits.MAX_LAYERS or not all(
                    isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= limits.MAX_LAYER_WIDTH
                    for w in layers) or any(a * b > limits.MAX_HIDDEN_WEIGHTS for a, b in
                                                   zip(layers, layers[1:], strict=False)):
                raise ValueError(f"{name}: policy_kwargs net_arch={_short(arch)} is invalid: it must be lists of at "
                                 f"most {limits.MAX_LAYERS} widths in [1, {limits.MAX_LAYER_WIDTH}] (at most "
                                 f"{limits.MAX_HIDDEN_WEIGHTS} weights between two layers)")


def _short(value: Any) -> str:
    from sb3_lapg.validation import short

    return short(value)


def _check_weights_only(raw: bytes, name: str, member: str) -> None:
    try:
        obj = th.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - whatever torch raises for a bad member, the file is refused
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ValueError(f"{name}: member {member!r} is not a weights-only torch file ({first[:200]}); "
                         f"{TRUST_HINT}" if "weights_only" in str(error) or "Unsupported" in str(error)
                         else f"{name}: member {member!r} cannot be read ({first[:200]})") from None
    if not isinstance(obj, dict) or not all(isinstance(k, str) for k in obj):
        raise ValueError(f"{name}: member {member!r} must hold a dict of named tensors; got {type(obj).__name__}")
    if member in ("pytorch_variables.pth", "tensors.pth"):
        for key, value in obj.items():
            if key not in TORCH_VARIABLES:
                raise ValueError(f"{name}: member {member!r} holds {_short(key)}, which is not a variable of this "
                                 f"package ({sorted(TORCH_VARIABLES)})")
            if value is not None and not isinstance(value, th.Tensor):
                raise ValueError(f"{name}: member {member!r}: {key} is a {type(value).__name__}, not a tensor")


def _rebuild(item: dict[str, Any], key: str, name: str) -> Any:
    serialized = item[":serialized:"]
    if not isinstance(serialized, str):
        raise ValueError(f"{name}: data[{key!r}] has a non-text ':serialized:' value; the file is corrupt")
    try:
        raw = base64.b64decode(serialized.encode(), validate=True)
    except (binascii.Error, ValueError):
        raise ValueError(f"{name}: data[{key!r}] is not valid base64; the file is corrupt") from None
    try:
        return safe_unpickle(raw)
    except RefusedPickle as refused:
        raise ValueError(f"{name}: data[{key!r}] needs unpickling {refused}, which is not one of the types this "
                         f"package writes; {TRUST_HINT}") from None
    except RecursionError:
        raise ValueError(f"{name}: data[{key!r}] is nested too deeply; the file is corrupt") from None
    except Exception as error:  # noqa: BLE001 - a malformed pickle raises anything; the file is refused
        raise ValueError(f"{name}: data[{key!r}] is a corrupt pickle ({type(error).__name__}: "
                         f"{str(error).splitlines()[0][:200] if str(error) else ''})") from None


#: the counters of a model file: integer attributes that must be >= 0
COUNTERS = ("num_timesteps", "_total_timesteps", "_num_timesteps_at_start", "_episode_num", "_n_updates", "n_steps",
            "n_envs", "n_learners", "n_params")


#: the counters every loaded model has as integers (None in a file is corrupt: the checks below compare them)
ALWAYS_COUNTED = frozenset({"num_timesteps", "_n_updates"})


def _non_finite(tensors: Any) -> int:
    if isinstance(tensors, th.Tensor):
        return int((~th.isfinite(tensors)).sum()) if tensors.is_floating_point() else 0
    if isinstance(tensors, dict):
        return sum(_non_finite(v) for v in tensors.values())
    if isinstance(tensors, (list, tuple)):
        return sum(_non_finite(v) for v in tensors)
    return 0


def check_loaded_model(model: Any, name: str) -> None:
    """``ValueError`` (one line naming ``name`` and the field) unless the loaded ``model`` is consistent: counters
    are integers >= 0, θ, the optimizers' states, the lagged gradients and anchors are finite, the ledger matches
    the learners and parameters, and a trained model has its rule, lagged gradients and windows."""
    from stable_baselines3.common.policies import BasePolicy

    for field in COUNTERS:
        value = model.__dict__.get(field)
        if value is None and field not in ALWAYS_COUNTED:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name}: {field}={value!r} must be an integer >= 0; the file is corrupt")
    if not (isinstance(model.policy_class, type) and issubclass(model.policy_class, BasePolicy)):
        raise ValueError(f"{name}: policy_class {model.policy_class!r} is not a policy class")
    ledger = model.communication
    if (ledger.n_learners, ledger.n_params) != (model.n_learners, model.n_params) or \
            len(ledger.timesteps) != ledger.n_iterations or len(ledger._per_learner) != ledger.n_learners:
        raise ValueError(f"{name}: the communication ledger ('communication') is for {ledger.n_learners} learners "
                         f"and {ledger.n_params} parameters, or inconsistent; the model has {model.n_learners} and "
                         f"{model.n_params}: the file is corrupt")
    if model.num_timesteps > 0 and ledger.n_iterations == 0 and model._n_updates > 0:
        raise ValueError(f"{name}: _n_updates={model._n_updates} but the communication ledger is empty; the file is "
                         "corrupt")
    shapes = {"_lagged_gradients": (model._lagged_gradients, (model.n_learners, model.n_params)),
              "_anchor_parameters": (model._anchor_parameters, (model.n_learners, model.n_params))}
    if model.rule.window is not None:
        shapes["_window_sum"] = (model.rule.window.sum, (model.n_learners, model.n_params))
        shapes["_window_count"] = (model.rule.window.count, (model.n_learners,))
    for field, (tensor, shape) in shapes.items():
        if tuple(tensor.shape) != shape or not tensor.is_floating_point():
            raise ValueError(f"{name}: {field} (pytorch_variables.pth) has shape {tuple(tensor.shape)} "
                             f"{tensor.dtype}; the model needs a float tensor of shape {shape}")
    if th.isnan(model._lagged_gradients).any():
        raise ValueError(f"{name} has trained but lacks its lagged gradients (pytorch_variables.pth); it cannot be "
                         "resumed")
    if model.rule.uses_anchor and th.isnan(model._anchor_parameters).any():
        raise ValueError(f"{name} has trained with a rule that tests at θ̂_m ({type(model.rule).__name__}"
                         f" {model.rule.hyperparameters()}) but lacks the learners' upload points θ̂_m "
                         "(pytorch_variables.pth); it cannot be resumed")
    model.rule.check_loaded(name)
    checks = {"the policy's parameters (policy.pth)": model.policy.state_dict(),
              "the policy's optimizer state (policy.optimizer.pth)": model.policy.optimizer.state_dict()["state"],
              "the lagged gradients (_lagged_gradients)": model._lagged_gradients}
    if model.rule.uses_anchor:
        checks["the upload points (_anchor_parameters)"] = model._anchor_parameters
    if model.critics is not None:
        checks["the critics (critics.pth)"] = model.critics.state_dict()
        checks["the critics' optimizer state (critics.optimizer.pth)"] = model.critics.optimizer.state_dict()["state"]
    for what, tensors in checks.items():
        bad = _non_finite(tensors)
        if bad:
            raise ValueError(f"{name}: {what} holds {bad} non-finite value(s); the file is corrupt")
    try:
        rate = float(model.lr_schedule(model._current_progress_remaining))
    except Exception as error:  # noqa: BLE001 - a schedule of a corrupt file may raise anything
        raise ValueError(f"{name}: lr_schedule cannot be evaluated ({type(error).__name__}); the file is corrupt"
                         ) from None
    if not (math.isfinite(rate) and rate >= 0):
        raise ValueError(f"{name}: lr_schedule gives the learning rate {rate}, not a finite number >= 0")

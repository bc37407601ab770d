"""Model files as plain data (file version 3): what SB3 would cloudpickle, written as JSON that names kinds.

SB3's ``save`` cloudpickles every attribute JSON cannot hold, and even an allow-list unpickler
(:func:`sb3_lapg.common.model_file.safe_unpickle`) is a pickle machine reading bytes from the file. A version-3 file
holds none: :func:`encode` turns each value into JSON in which the only non-JSON things are dicts tagged ``":plain:"``
with a closed set of kinds, and :func:`decode` rebuilds them from those kinds alone:

- classes (the policy, the rollout buffer, the activations, optimizers and feature extractors of
  ``policy_kwargs``) by dotted name from :func:`plain_classes`;
- gymnasium spaces by their constructor arguments, with their random generator's plain state;
- SB3's schedules (``ConstantSchedule``, ``LinearSchedule``, ``FloatSchedule``) by their parameters;
- the rule as its kind, ``n_learners``, hyper-parameters (through its constructor, which validates them) and
  memory arrays (each checked against the shape and dtype the constructor made); the ledger and the layout as their
  fields, each of a checked type;
- numpy arrays as dtype, shape and base64 bytes; numpy random generators as their bit generator's state; tuples,
  deques and dicts with other keys as tagged lists.

A value with no plain form (a lambda schedule, a rule or policy class of the user's own) raises :class:`NotPlain`
in :func:`encode`: :func:`save_model` then leaves that one entry to SB3's cloudpickle, and opening the file needs
``trusted=True`` (as a class of one's own already did). Anything malformed raises :class:`PlainDataError`, a
``ValueError`` naming the field.
"""

from __future__ import annotations

import base64
import binascii
import importlib
import math
from collections import OrderedDict, deque
from typing import Any

import numpy as np
import torch as th

from sb3_lapg.limits import MAX_HISTORY, MAX_LEARNERS

#: the key that marks an encoded value (SB3's own entries use ``":serialized:"``; a plain JSON value never has it)
MARK = ":plain:"
#: the deepest nesting :func:`decode` follows (the package's own files nest about 6 deep)
MAX_DEPTH = 64
#: dtypes an encoded array may have: numbers and booleans (never ``object``, whose bytes would be pointers)
ARRAY_KINDS = frozenset("biuf")


class NotPlain(Exception):  # noqa: N818 - a signal to save_model, never seen by a user
    """The value has no plain form (see the module): SB3 pickles it."""


class PlainDataError(ValueError):
    """A plain-data entry that is malformed; ``field`` names where, from the entry down."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}" if field else problem)
        self.field, self.problem = field, problem


def _dotted(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


_TABLES: dict[str, dict[str, Any]] = {}


#: the classes a file may name, by dotted name: this package's policies, SB3's rollout buffers and feature
#: extractors. Names, resolved on first use by importing exactly these modules: the policy modules import this one
#: (through their save and load), so it cannot import them.
PLAIN_CLASS_NAMES: tuple[str, ...] = (
    "sb3_lapg.common.policies.ActorPolicy", "sb3_lapg.common.policies.ActorCnnPolicy",
    "sb3_lapg.common.policies.MultiInputActorPolicy", "sb3_lapg.common.multi_agent_policy.MultiAgentPolicy",
    "sb3_lapg.common.multi_agent_cnn.MultiAgentCnnPolicy",
    "stable_baselines3.common.buffers.RolloutBuffer", "stable_baselines3.common.buffers.DictRolloutBuffer",
    "stable_baselines3.common.torch_layers.FlattenExtractor", "stable_baselines3.common.torch_layers.NatureCNN",
    "stable_baselines3.common.torch_layers.CombinedExtractor")
#: the classes ``policy_kwargs`` may hold, as class references (a file can name them, never call them): the
#: activations and optimizers a config may name (sb3_lapg.config.ACTIVATIONS and OPTIMIZERS, kept equal by
#: tests/test_safe_loading.py)
POLICY_KWARGS_CLASSES: tuple[type, ...] = (
    th.nn.ReLU, th.nn.Tanh, th.nn.ELU, th.nn.LeakyReLU, th.nn.GELU, th.nn.SiLU, th.nn.SELU, th.nn.Sigmoid,
    th.nn.Softplus, th.optim.SGD, th.optim.Adam, th.optim.AdamW, th.optim.RMSprop)


def plain_classes() -> dict[str, type]:
    """The classes a file may name, by dotted name (:data:`PLAIN_CLASS_NAMES` and :data:`POLICY_KWARGS_CLASSES`)."""
    if "classes" not in _TABLES:
        classes = {}
        for name in PLAIN_CLASS_NAMES:
            module, _, attribute = name.rpartition(".")
            classes[name] = getattr(importlib.import_module(module), attribute)
        classes.update({_dotted(c): c for c in POLICY_KWARGS_CLASSES})
        _TABLES["classes"] = classes
    return _TABLES["classes"]


def _rules() -> dict[str, type]:
    if "rules" not in _TABLES:
        from sb3_lapg.common.adaptive_rule import AdaptiveLAPG
        from sb3_lapg.common.rules import AlwaysUpload, LAPGCondition

        _TABLES["rules"] = {c.__name__: c for c in (AlwaysUpload, LAPGCondition, AdaptiveLAPG)}
    return _TABLES["rules"]


def _schedules() -> dict[str, tuple[type, tuple[str, ...]]]:
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    return {"ConstantSchedule": (ConstantSchedule, ("val",)), "FloatSchedule": (FloatSchedule, ("value_schedule",)),
            "LinearSchedule": (LinearSchedule, ("start", "end", "end_fraction"))}


_BIT_GENERATORS = {c.__name__: c for c in (np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937,
                                           np.random.Philox, np.random.SFC64)}


# --------------------------------------------------------------------------------------------- encoding
def encode(value: Any) -> Any:
    """``value`` as JSON-able plain data (:class:`NotPlain` if it has none)."""
    from gymnasium import spaces

    if value is None or isinstance(value, (bool, str)) or type(value) in (int, float):
        return value
    if isinstance(value, np.ndarray):
        return _encode_array(value)
    if isinstance(value, np.generic):
        return {**_encode_array(np.asarray(value)), MARK: "scalar"}
    if isinstance(value, th.Tensor):
        return {MARK: "tensor", "array": _encode_array(value.detach().cpu().numpy())}
    if isinstance(value, list):
        return [encode(v) for v in value]
    if isinstance(value, tuple) and type(value) is tuple:
        return {MARK: "tuple", "items": [encode(v) for v in value]}
    if isinstance(value, deque):
        return {MARK: "deque", "maxlen": value.maxlen, "items": [encode(v) for v in value]}
    if type(value) is OrderedDict:  # a VecEnv's Dict observations
        return {MARK: "ordered_dict", "items": [[encode(k), encode(v)] for k, v in value.items()]}
    if type(value) is dict:
        if all(isinstance(k, str) for k in value) and MARK not in value:
            return {k: encode(v) for k, v in value.items()}
        return {MARK: "dict", "items": [[encode(k), encode(v)] for k, v in value.items()]}
    if isinstance(value, type):
        if plain_classes().get(_dotted(value)) is not value:
            raise NotPlain(f"the class {_dotted(value)}")
        return {MARK: "class", "name": _dotted(value)}
    if isinstance(value, np.random.Generator):
        return {MARK: "generator", "state": encode(value.bit_generator.state)}
    if isinstance(value, spaces.Space):
        return _encode_space(value)
    name = type(value).__name__
    if name in _schedules() and type(value) is _schedules()[name][0]:
        return {MARK: "schedule", "kind": name, **{f: encode(getattr(value, f)) for f in _schedules()[name][1]}}
    if _rules().get(name) is type(value):
        return _encode_rule(value)
    if _objects().get(name, (None,))[0] is type(value):
        fields = dict(vars(value))
        return {MARK: "object", "kind": name, "fields": {k: encode(v) for k, v in fields.items()}}
    raise NotPlain(f"a {_dotted(type(value))}")


def _encode_array(array: np.ndarray) -> dict[str, Any]:
    if array.dtype.kind not in ARRAY_KINDS:
        raise NotPlain(f"an array of dtype {array.dtype}")
    return {MARK: "ndarray", "dtype": array.dtype.str, "shape": list(array.shape),
            "data": base64.b64encode(np.ascontiguousarray(array).tobytes()).decode()}


def _encode_space(space: Any) -> dict[str, Any]:
    from gymnasium import spaces

    kind = type(space).__name__
    if getattr(spaces, kind, None) is not type(space) or kind not in _SPACE_FIELDS:
        raise NotPlain(f"the space {_dotted(type(space))}")
    if kind == "Dict":
        fields: dict[str, Any] = {"items": [[k, _encode_space(s)] for k, s in space.spaces.items()]}
    elif kind == "Tuple":
        fields = {"spaces": [_encode_space(s) for s in space.spaces]}
    else:
        fields = {f: encode(getattr(space, f)) for f in _SPACE_FIELDS[kind]}
        if kind != "MultiBinary":  # always int8: its constructor takes no dtype
            fields["dtype"] = encode(np.dtype(space.dtype).str)
    rng = space.__dict__.get("_np_random")
    return {MARK: "space", "kind": kind, **fields, "np_random": None if rng is None else encode(rng)}


def _takes_dtype(kind: str) -> bool:
    """Whether the installed gymnasium's ``kind`` constructor has a ``dtype`` argument (Discrete: from 1.2.2)."""
    import inspect

    from gymnasium import spaces

    return "dtype" in inspect.signature(getattr(spaces, kind).__init__).parameters


#: the constructor arguments each space is rebuilt from (``dtype`` too, except MultiBinary, Dict and Tuple)
_SPACE_FIELDS: dict[str, tuple[str, ...]] = {"Box": ("low", "high"), "Discrete": ("n", "start"),
                                             "MultiDiscrete": ("nvec", "start"), "MultiBinary": ("n",),
                                             "Dict": (), "Tuple": ()}


def _encode_rule(rule: Any) -> dict[str, Any]:
    state = rule.__getstate__()
    memory = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    other = set(state) - set(memory) - {"n_learners", *type(rule).HYPERPARAMETERS}
    if other:  # a field this encoding does not know: keep the pickle (SB3's), which keeps it
        raise NotPlain(f"the rule's fields {sorted(other)}")
    return {MARK: "rule", "kind": type(rule).__name__, "n_learners": encode(state["n_learners"]),
            "hyperparameters": {k: encode(getattr(rule, k)) for k in type(rule).HYPERPARAMETERS},
            "memory": {k: _encode_array(v) for k, v in memory.items()}}


# --------------------------------------------------------------------------------------------- decoding
def has_mark(value: Any, depth: int = 0) -> bool:
    """Whether ``value`` (JSON) holds an encoded value anywhere, i.e. needs :func:`decode`."""
    if depth > MAX_DEPTH:
        return True  # decode names the depth
    if isinstance(value, dict):
        return MARK in value or any(has_mark(v, depth + 1) for v in value.values())
    if isinstance(value, list):
        return any(has_mark(v, depth + 1) for v in value)
    return False


def decode(value: Any, field: str = "", depth: int = 0) -> Any:
    """The value :func:`encode` gave ``value`` for (:class:`PlainDataError` naming the field if malformed)."""
    if depth > MAX_DEPTH:
        raise PlainDataError(field, f"nested more than {MAX_DEPTH} deep")
    if isinstance(value, list):
        return [decode(v, f"{field}[{i}]", depth + 1) for i, v in enumerate(value)]
    if not isinstance(value, dict):
        return value
    if MARK not in value:
        return {k: decode(v, f"{field}[{k!r}]", depth + 1) for k, v in value.items()}
    kind = value[MARK]
    decoder = _DECODERS.get(kind) if isinstance(kind, str) else None
    if decoder is None:
        raise PlainDataError(field, f"unknown plain kind {_short(kind)} (known: {sorted(_DECODERS)})")
    return decoder(_Fields(value, field, depth))


class _Fields:
    """An encoded value's fields, read with their types checked and their names in every message."""

    def __init__(self, value: dict[str, Any], field: str, depth: int) -> None:
        self.value, self.field, self.depth = value, field, depth

    def where(self, name: str) -> str:
        return f"{self.field}.{name}"

    def raw(self, name: str, types: type | tuple[type, ...], what: str) -> Any:
        if name not in self.value:
            raise PlainDataError(self.field, f"the {self.value[MARK]} lacks its field {name!r}")
        item = self.value[name]
        if isinstance(item, bool) and bool not in (types if isinstance(types, tuple) else (types,)) or \
                not isinstance(item, types):
            raise PlainDataError(self.where(name), f"{_short(item)} is not {what}")
        return item

    def decoded(self, name: str) -> Any:
        if name not in self.value:
            raise PlainDataError(self.field, f"the {self.value[MARK]} lacks its field {name!r}")
        return decode(self.value[name], self.where(name), self.depth + 1)

    def fail(self, problem: str, name: str | None = None) -> PlainDataError:
        return PlainDataError(self.where(name) if name else self.field, problem)


def _short(value: Any) -> str:
    from sb3_lapg.validation import short

    return short(value)


def _decode_array(f: _Fields) -> np.ndarray:
    dtype_text = f.raw("dtype", str, "a dtype")
    try:
        dtype = np.dtype(dtype_text)
    except (TypeError, ValueError):
        raise f.fail(f"{_short(dtype_text)} is not a numpy dtype", "dtype") from None
    if dtype.kind not in ARRAY_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise f.fail(f"{_short(dtype_text)} is not a dtype of numbers or booleans", "dtype")
    shape = f.raw("shape", list, "a list of sizes")
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape) or len(shape) > 32:
        raise f.fail(f"{_short(shape)} is not a list of at most 32 sizes >= 0", "shape")
    text = f.raw("data", str, "base64 text")
    try:
        raw = base64.b64decode(text.encode(), validate=True)
    except (binascii.Error, ValueError):
        raise f.fail("is not valid base64", "data") from None
    if len(raw) != math.prod(shape) * dtype.itemsize:
        raise f.fail(f"holds {len(raw)} bytes; shape {shape} of {dtype} needs {math.prod(shape) * dtype.itemsize}",
                     "data")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def _decode_scalar(f: _Fields) -> np.generic:
    array = _decode_array(f)
    if array.shape != ():
        raise f.fail(f"a scalar has shape (), not {array.shape}", "shape")
    return array[()]


def _decode_tensor(f: _Fields) -> th.Tensor:
    array = f.decoded("array")
    if not isinstance(array, np.ndarray):
        raise f.fail("is not an array", "array")
    return th.from_numpy(array)


def _decode_tuple(f: _Fields) -> tuple[Any, ...]:
    f.raw("items", list, "a list")
    return tuple(f.decoded("items"))


def _decode_deque(f: _Fields) -> deque:
    maxlen = f.raw("maxlen", (int, type(None)), "None or an integer >= 0")
    if maxlen is not None and not 0 <= maxlen <= MAX_HISTORY:  # SB3's stats_window_size, bounded as on the CLI
        raise f.fail(f"{maxlen} is not None or an integer in [0, {MAX_HISTORY}]", "maxlen")
    f.raw("items", list, "a list")
    return deque(f.decoded("items"), maxlen=maxlen)


def _decode_dict(f: _Fields) -> dict[Any, Any]:
    f.raw("items", list, "a list of [key, value] pairs")
    out = {}
    for i, pair in enumerate(f.decoded("items")):
        if not isinstance(pair, list) or len(pair) != 2:
            raise f.fail(f"item {i} is not a [key, value] pair", "items")
        try:
            out[pair[0]] = pair[1]
        except TypeError:
            raise f.fail(f"item {i}'s key {_short(pair[0])} cannot be a key", "items") from None
    return out


def _decode_ordered_dict(f: _Fields) -> OrderedDict:
    return OrderedDict(_decode_dict(f))


def _decode_class(f: _Fields) -> type:
    name = f.raw("name", str, "a dotted class name")
    cls = plain_classes().get(name)
    if cls is None:
        raise f.fail(f"{_short(name)} is not a class this package writes (known: {sorted(plain_classes())}); a "
                     "class of your own needs trusted=True or custom_objects", "name")
    return cls


def _decode_generator(f: _Fields) -> np.random.Generator:
    state = f.decoded("state")
    name = state.get("bit_generator") if isinstance(state, dict) else None
    cls = _BIT_GENERATORS.get(name) if isinstance(name, str) else None
    if cls is None:
        raise f.fail(f"names the bit generator {_short(name)}, not one of {sorted(_BIT_GENERATORS)}", "state")
    bit_generator = cls()
    try:
        bit_generator.state = state
    except (TypeError, ValueError, KeyError, OverflowError) as error:
        raise f.fail(f"is not a {name} state ({type(error).__name__}: {str(error)[:100]})", "state") from None
    return np.random.Generator(bit_generator)


def _decode_space(f: _Fields) -> Any:
    from gymnasium import spaces

    kind = f.raw("kind", str, "a space kind")
    if kind not in _SPACE_FIELDS:
        raise f.fail(f"{_short(kind)} is not a space kind (known: {sorted(_SPACE_FIELDS)})", "kind")
    if kind == "Dict":
        pairs = f.decoded("items")
        if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 and isinstance(p[0], str)
                                                  and isinstance(p[1], spaces.Space) for p in pairs):
            raise f.fail("is not a list of [name, space] pairs", "items")
        args: dict[str, Any] = {"spaces": [tuple(p) for p in pairs]}
    elif kind == "Tuple":
        items = f.decoded("spaces")
        if not isinstance(items, list) or not all(isinstance(s, spaces.Space) for s in items):
            raise f.fail("is not a list of spaces", "spaces")
        args = {"spaces": items}
    else:
        args = {name: f.decoded(name) for name in _SPACE_FIELDS[kind]}
        for name, item in args.items():
            if not isinstance(item, (int, np.ndarray, np.integer, tuple)) or isinstance(item, bool):
                raise f.fail(f"{_short(item)} is not a number or an array", name)
        if kind != "MultiBinary":
            args["dtype"] = f.raw("dtype", str, "a dtype")
    # Discrete takes a dtype from gymnasium 1.2.2 on; before, it is always int64, which the saved one must then be
    fixed_dtype = args.pop("dtype") if "dtype" in args and not _takes_dtype(kind) else None
    try:
        space = getattr(spaces, kind)(**args)
        if fixed_dtype is not None and np.dtype(space.dtype) != np.dtype(fixed_dtype):
            raise ValueError(f"dtype {fixed_dtype!r}: this gymnasium's {kind} is always {np.dtype(space.dtype)}")
    except Exception as error:  # noqa: BLE001 - gymnasium checks the arguments with assertions and anything else
        raise f.fail(f"is not a valid {kind} ({type(error).__name__}: {str(error)[:150]})") from None
    rng = f.decoded("np_random")
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise f.fail("is not a random generator", "np_random")
    space._np_random = rng
    return space


def _decode_schedule(f: _Fields) -> Any:
    kind = f.raw("kind", str, "a schedule kind")
    if kind not in _schedules():
        raise f.fail(f"{_short(kind)} is not a schedule kind (known: {sorted(_schedules())})", "kind")
    cls, names = _schedules()[kind]
    args = {name: f.decoded(name) for name in names}
    for name, item in args.items():
        ok = callable(item) and type(item).__name__ in _schedules() if kind == "FloatSchedule" else \
            isinstance(item, (int, float)) and not isinstance(item, bool) and math.isfinite(item)
        if not ok:
            raise f.fail(f"{_short(item)} is not {'a schedule' if kind == 'FloatSchedule' else 'a finite number'}",
                         name)
    return cls(**args)


def _decode_rule(f: _Fields) -> Any:
    kind = f.raw("kind", str, "a rule kind")
    cls = _rules().get(kind)
    if cls is None:
        raise f.fail(f"{_short(kind)} is not a rule kind of this package (known: {sorted(_rules())}); a rule "
                     "class of your own needs trusted=True", "kind")
    n_learners = f.raw("n_learners", int, "an integer")
    if not 1 <= n_learners <= MAX_LEARNERS:  # before the constructor allocates (M,) and (D·M,) arrays
        raise f.fail(f"{n_learners} is not in [1, {MAX_LEARNERS}]", "n_learners")
    hyperparameters = f.decoded("hyperparameters")
    if not isinstance(hyperparameters, dict) or set(hyperparameters) != set(cls.HYPERPARAMETERS):
        names = sorted(hyperparameters) if isinstance(hyperparameters, dict) else _short(hyperparameters)
        raise f.fail(f"{names} are not the hyper-parameters of {kind} ({list(cls.HYPERPARAMETERS)})",
                     "hyperparameters")
    try:  # the constructor validates every value, as for a model built in code
        rule = cls(n_learners, **hyperparameters)
    except (ValueError, TypeError) as error:
        raise f.fail(" ".join(str(error).split())[:300], "hyperparameters") from None
    memory = f.raw("memory", dict, "a mapping of arrays")
    for name in memory:
        template = rule.__dict__.get(name)
        array = decode(memory[name], f.where(f"memory[{name!r}]"), f.depth + 1)
        if not isinstance(template, np.ndarray):
            raise f.fail(f"{_short(name)} is not part of the memory of {kind}", "memory")
        if not isinstance(array, np.ndarray) or array.shape != template.shape or array.dtype != template.dtype:
            raise f.fail(f"must be an array {template.shape} of {template.dtype}", f"memory[{name!r}]")
        setattr(rule, name, array)
    return rule


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_real(x: Any) -> bool:
    return _is_int(x) or isinstance(x, (float, np.floating))


def _count(x: Any) -> bool:
    return _is_int(x) and x >= 0


def _list_of(check: Any) -> Any:
    return lambda x: isinstance(x, list) and all(check(v) for v in x)


def _array(kind: str, counts: bool = False) -> Any:
    return lambda x: isinstance(x, np.ndarray) and x.dtype.kind == kind and (not counts or bool((x >= 0).all()))


def _refusal(x: Any) -> bool:  # a refused upload of the ledger: (iteration, learner, norm, median)
    return isinstance(x, tuple) and len(x) == 4 and _is_int(x[0]) and _is_int(x[1]) and _is_real(x[2]) and \
        _is_real(x[3])


def _objects() -> dict[str, tuple[type, dict[str, Any], frozenset[str]]]:
    """The objects kept as fields: class, each field's check, the fields that may be absent."""
    if "objects" not in _TABLES:
        from sb3_lapg.common.layout import LearnerLayout
        from sb3_lapg.common.ledger import CommunicationLedger

        ledger = {"n_learners": _count, "n_params": _count, "_uploads": _list_of(_array("b")),
                  "timesteps": _list_of(_count), "mean_returns": _list_of(_is_real),
                  "_per_learner": _array("i", counts=True), "_cumulative": _list_of(_count), "_silent": _count,
                  "_staleness": _array("i", counts=True), "_bytes": _count, "_upload_nbytes": _count,
                  "refused": _list_of(_refusal)}
        layout = {"setting": lambda x: x in ("parallel", "multi_agent"), "n_envs": lambda x: _is_int(x) and x >= 1,
                  "n_agents": lambda x: _is_int(x) and x >= 1}
        _TABLES["objects"] = {
            "CommunicationLedger": (CommunicationLedger, ledger, frozenset({"_bytes", "_upload_nbytes", "refused"})),
            "LearnerLayout": (LearnerLayout, layout, frozenset())}
    return _TABLES["objects"]


def _decode_object(f: _Fields) -> Any:
    kind = f.raw("kind", str, "an object kind")
    if kind not in _objects():
        raise f.fail(f"{_short(kind)} is not an object kind (known: {sorted(_objects())})", "kind")
    cls, checks, optional = _objects()[kind]
    fields = f.raw("fields", dict, "a mapping")
    unknown, missing = set(fields) - set(checks), set(checks) - set(fields) - optional
    if unknown or missing:
        raise f.fail(f"{kind} has the fields {sorted(checks)}; got {sorted(unknown)} too many and "
                     f"{sorted(missing)} missing", "fields")
    values = {}
    for name, item in fields.items():
        values[name] = decode(item, f.where(f"fields[{name!r}]"), f.depth + 1)
        if not checks[name](values[name]):
            raise f.fail(f"{_short(values[name])} is not of the type {kind}.{name} has", f"fields[{name!r}]")
    if kind == "LearnerLayout" and values["n_envs"] % values["n_agents"]:
        raise f.fail(f"n_envs={values['n_envs']} is not a whole number of copies of n_agents={values['n_agents']}",
                     "fields")
    obj = cls.__new__(cls)
    obj.__dict__.update(values)  # what unpickling does (for a frozen dataclass too): no constructor runs
    return obj


_DECODERS = {"ndarray": _decode_array, "scalar": _decode_scalar, "tensor": _decode_tensor, "tuple": _decode_tuple,
             "deque": _decode_deque, "dict": _decode_dict, "ordered_dict": _decode_ordered_dict,
             "class": _decode_class, "generator": _decode_generator, "space": _decode_space,
             "schedule": _decode_schedule, "rule": _decode_rule, "object": _decode_object}

"""Safe loader of RL-Zoo-style YAML experiment files for :class:`~sb3_lapg.LAPG` and :class:`~sb3_lapg.DistPG`.

A file maps entry names (Gymnasium env ids, or experiment names with an ``env_id`` key) to hyper-parameters in
RL Baselines3 Zoo's format. The file is read with a ``yaml.SafeLoader`` that also refuses anchors and aliases
(:class:`NoAliasSafeLoader`), and nothing in it is ever ``eval``-ed or called before it is checked:

* ``policy_kwargs`` is a mapping, or RL Zoo's string form restricted to ``dict(...)``, literals, ``nn.<Activation>``
  and ``th.optim.<Optimizer>`` (parsed with :mod:`ast`, see :func:`parse_policy_kwargs`);
* activation functions and optimizers are looked up by name in an allow-list;
* ``callback``, ``env_wrapper`` and ``vec_env_wrapper`` are dotted paths under allow-listed packages
  (:data:`IMPORT_PREFIXES`) that must name a subclass of ``BaseCallback``, ``gymnasium.Wrapper`` or
  ``VecEnvWrapper`` respectively (or one of :data:`VEC_ENV_FACTORIES`), and their keyword arguments are checked
  against the class's signature;
* the types of the algorithm's arguments are checked before the algorithm is built, sizes are capped
  (:data:`MAX_N_ENVS` and the others), and the constructor's own checks become a :class:`ConfigError` naming the key;
* unknown keys are an error naming the file, the line and the valid keys.

Every message shows untrusted values through :func:`sb3_lapg.validation.short` (a few dozen characters at most).
"""

from __future__ import annotations

import ast
import importlib
import inspect
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecFrameStack, VecNormalize

from sb3_lapg.common import normalization
from sb3_lapg.common.base_class import AggregatedPolicyGradient, baseline_kind
from sb3_lapg.common.critics import resolve_critic_kwargs
from sb3_lapg.common.normalization import GYM_RUNNING
from sb3_lapg.distpg import DistPG
from sb3_lapg.envs import COOPERATIVE_NAVIGATION_ID, cooperative_navigation_v0
from sb3_lapg.lapg import LAPG
from sb3_lapg.limits import (
    MAX_CONFIG_BYTES,
    MAX_HIDDEN_WEIGHTS,
    MAX_HISTORY,
    MAX_LAYER_WIDTH,
    MAX_LAYERS,
    MAX_N_STEPS,
    MAX_N_TIMESTEPS,
    MAX_ROLLOUT_ROWS,
    MAX_YAML_NODES,
)
from sb3_lapg.limits import MAX_LEARNERS as MAX_N_ENVS  # size caps (docs/configs.md), each defined once there
from sb3_lapg.validation import check_bool, check_int, check_real, short

ALGOS: dict[str, type[AggregatedPolicyGradient]] = {"lapg": LAPG, "distpg": DistPG}

#: activation functions by (case-insensitive) name
ACTIVATIONS: dict[str, type[th.nn.Module]] = {
    "relu": th.nn.ReLU, "tanh": th.nn.Tanh, "elu": th.nn.ELU, "leakyrelu": th.nn.LeakyReLU, "gelu": th.nn.GELU,
    "silu": th.nn.SiLU, "selu": th.nn.SELU, "sigmoid": th.nn.Sigmoid, "softplus": th.nn.Softplus,
}
#: optimizers by (case-insensitive) name
OPTIMIZERS: dict[str, type[th.optim.Optimizer]] = {
    "sgd": th.optim.SGD, "adam": th.optim.Adam, "adamw": th.optim.AdamW, "rmsprop": th.optim.RMSprop,
}
#: packages whose classes a YAML file may name (wrappers, callbacks) by dotted path
IMPORT_PREFIXES = ("sb3_lapg.", "gymnasium.wrappers.", "stable_baselines3.common.", "rl_zoo3.wrappers.")
#: what each dotted-path key must name: a subclass of this class
IMPORT_KINDS: dict[str, type] = {"callback": BaseCallback, "env_wrapper": gym.Wrapper,
                                 "vec_env_wrapper": VecEnvWrapper}
#: functions (not classes) allowed as ``vec_env_wrapper``: they build the paper's two settings from a VecEnv
VEC_ENV_FACTORIES = ("sb3_lapg.zoo.wrappers.learner_reward_scales", "sb3_lapg.zoo.wrappers.agent_learners")
#: wrapper classes refused although they are of the right kind: they normalise with running statistics, as the
#: refused key ``normalize`` would (:mod:`sb3_lapg.common.normalization` says why; the constructor refuses them
#: too). A ``VecNormalize`` with ``training: false`` (a fixed transform) is accepted; frame stacking is accepted.
REFUSED_WRAPPERS: tuple[type, ...] = (VecNormalize, *GYM_RUNNING)
#: largest ``frame_stack`` (RL Zoo's key: a ``VecFrameStack`` of this many frames around the VecEnv)
MAX_FRAME_STACK = 64

#: keys of an entry that are not constructor arguments of the algorithm
RUN_KEYS = ("env_id", "n_envs", "n_timesteps", "policy", "policy_kwargs", "env_kwargs", "env_wrapper",
            "vec_env_wrapper", "callback", "frame_stack")
#: RL Zoo keys that this package refuses (they would change the data the estimators see; ``normalize``: see
#: :mod:`sb3_lapg.common.normalization`)
UNSUPPORTED_KEYS = ("normalize", "monitor_kwargs", "replay_buffer_class", "replay_buffer_kwargs")
#: constructor arguments set by the runner, never by the file
RESERVED_ARGS = ("self", "policy", "env", "n_envs", "tensorboard_log", "policy_kwargs", "verbose", "seed", "device",
                 "_init_setup_model")
#: ``gymnasium.make`` arguments that are valid ``env_kwargs`` for every env
MAKE_KWARGS = ("max_episode_steps", "disable_env_checker", "render_mode", "autoreset", "apply_api_compatibility")
_FLOAT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")

#: type of each known algorithm argument: ``int``, ``real``, ``bool``, ``str``, ``rate`` (a number or a schedule),
#: ``real_or_none`` (``xi``) and ``real_or_batch`` (``sigma2``); ranges are checked by the constructors
HYPERPARAM_TYPES: dict[str, str] = {
    "learning_rate": "rate", "n_steps": "int", "gamma": "real", "estimator": "str", "baseline": "baseline",
    "setting": "str", "stats_window_size": "int", "D": "int", "xi": "real_or_none", "sigma2": "real_or_batch",
    "sigma2_coef": "real", "critic_kwargs": "critic", "n_episodes": "episodes", "movement": "str",
    "max_staleness": "int_or_none", "innovation": "str", "is_clip": "real_or_none", "upload": "str",
    "max_grad_norm": "real", "ent_coef": "real",
    "trigger": "str", "upload_budget": "real_or_none", "xi_max": "real_or_none", "upload_codec": "str",
    "codec_rounding": "str", "error_feedback": "bool",
}
_CAPS = {"n_steps": MAX_N_STEPS, "D": MAX_HISTORY, "stats_window_size": MAX_HISTORY, "n_episodes": MAX_N_STEPS}


class ConfigError(ValueError):
    """A mistake in a config file or on the command line; the message is one line naming the culprit."""


# ------------------------------------------------------------------------------------------------ file reading
class NoAliasSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses anchors (``&a``) and aliases (``*a``): a few hundred bytes of nested aliases
    (a "billion laughs" file) expand to gigabytes once constructed, and a config file has no need for them."""

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        self._n_nodes = getattr(self, "_n_nodes", 0) + 1
        if self._n_nodes > MAX_YAML_NODES:  # a long flat list costs seconds and hundreds of MB per MiB
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_YAML_NODES} YAML nodes (keys, values, "
                                              "list items): the cap of a config", self.peek_event().start_mark)
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise yaml.composer.ComposerError(None, None, "anchors and aliases (&name, *name, <<: *name) are not "
                                              "supported in config files", event.start_mark)
        return super().compose_node(parent, index)


def safe_load(text: str, where: str) -> tuple[Any, yaml.Node | None]:
    """``text`` parsed with :class:`NoAliasSafeLoader`: ``(data, node)``; a :class:`ConfigError` naming
    ``where`` (and the line) if it is not valid YAML, uses aliases or nests too deeply."""
    try:
        loader = NoAliasSafeLoader(text)  # the reader checks the characters here already
    except yaml.YAMLError as error:
        raise ConfigError(f"{where}: invalid YAML: {_one_line(getattr(error, 'problem', None) or error)}") from None
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f"{where}:{mark.line + 1}" if mark is not None else where
        problem = getattr(error, "problem", None) or str(error)
        raise ConfigError(f"{at}: invalid YAML: {_one_line(problem)}") from None
    except RecursionError:
        raise ConfigError(f"{where}: invalid YAML: nested too deeply") from None
    finally:
        loader.dispose()
    return data, node


def _one_line(text: str, limit: int = 200) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _mark(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _key_lines(node: yaml.Node, path: str) -> dict[str, Any]:
    """``{key: (line, child_lines)}`` of a mapping node, refusing duplicate keys."""
    out: dict[str, Any] = {}
    if not isinstance(node, yaml.MappingNode):
        return out
    for key, value in node.value:
        name = str(key.value)
        if name in out:
            raise ConfigError(f"{path}:{_mark(key)}: duplicate key {short(name)} (first at line {out[name][0]})")
        out[name] = (_mark(key), _key_lines(value, path) if isinstance(value, yaml.MappingNode) else {})
    return out


@dataclass
class ConfigFile:
    """A parsed YAML file: the data and the line of every key (for error messages).

    :param path: the file.
    :param data: ``yaml.safe_load`` of it, a mapping of entry names to mappings.
    :param lines: ``{entry: (line, {key: (line, ...)})}``.
    """

    path: str
    data: dict[str, Any]
    lines: dict[str, Any]

    def line(self, entry: str, key: str | None = None) -> int:
        line, children = self.lines.get(entry, (0, {}))
        return children.get(key, (line, {}))[0] if key is not None else line

    def where(self, entry: str, key: str | None = None) -> str:
        return f"{self.path}:{self.line(entry, key)}"


def read_config_file(path: str) -> ConfigFile:
    """Read ``path`` (at most :data:`MAX_CONFIG_BYTES`) with :func:`safe_load`, keeping the line of every key."""
    try:
        with open(path, "rb") as file:
            raw = file.read(MAX_CONFIG_BYTES + 1)
    except OSError as error:
        raise ConfigError(f"config file '{path}' cannot be read: {error.strerror or _one_line(error)}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file '{path}' is larger than {MAX_CONFIG_BYTES} bytes (the cap of a config file)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"config file '{path}' cannot be read: it is not UTF-8 text") from None
    data, node = safe_load(text, path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file maps entry names to mappings; got {type(data).__name__}")
    lines = _key_lines(node, path)
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}:{lines[str(name)][0]}: entry {short(name)} must be a mapping of "
                              "hyper-parameters")
    return ConfigFile(path, {str(k): v for k, v in data.items()}, lines)


# --------------------------------------------------------------------------------------------- policy kwargs
def resolve_activation(value: Any, where: str = "activation_fn") -> type[th.nn.Module]:
    """``"relu"``, ``"ReLU"``, ``"nn.ReLU"`` or the class itself → the class (allow-list :data:`ACTIVATIONS`)."""
    if isinstance(value, type) and value in ACTIVATIONS.values():
        return value
    key = str(value).split(".")[-1].lower().replace("_", "")
    if key not in ACTIVATIONS:
        raise ConfigError(f"{where}={short(value)} is invalid: allowed activations are {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[key]


def resolve_optimizer(value: Any, where: str = "optimizer_class") -> type[th.optim.Optimizer]:
    """``"SGD"``, ``"th.optim.Adam"`` or the class itself → the class (allow-list :data:`OPTIMIZERS`)."""
    if isinstance(value, type) and value in OPTIMIZERS.values():
        return value
    key = str(value).split(".")[-1].lower()
    if key not in OPTIMIZERS:
        raise ConfigError(f"{where}={short(value)} is invalid: allowed optimizers are {sorted(OPTIMIZERS)}")
    return OPTIMIZERS[key]


_DOTTED_PREFIXES = {"nn": "activation", "th.nn": "activation", "torch.nn": "activation",
                    "th.optim": "optimizer", "torch.optim": "optimizer", "optim": "optimizer"}


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def _literal(node: ast.expr, text: str) -> Any:
    """Evaluate the documented subset of Python expressions without ``eval``."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str, bool, type(None))):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _literal(node.operand, text)
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(item, text) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and all(k is not None for k in node.keys):
        return {_literal(k, text): _literal(v, text) for k, v in zip(node.keys, node.values, strict=True)}
    if isinstance(node, ast.Call) and _dotted(node.func) == "dict" and not node.args:
        if any(kw.arg is None for kw in node.keywords):
            raise ConfigError(f"policy_kwargs {short(text)}: '**' is not supported")
        return {kw.arg: _literal(kw.value, text) for kw in node.keywords}
    name = _dotted(node)
    if name is not None and "." in name:
        prefix, _, attr = name.rpartition(".")
        kind = _DOTTED_PREFIXES.get(prefix)
        if kind == "activation":
            return resolve_activation(attr, f"policy_kwargs {name}")
        if kind == "optimizer":
            return resolve_optimizer(attr, f"policy_kwargs {name}")
    snippet = ast.get_source_segment(text, node) or type(node).__name__
    raise ConfigError(
        f"policy_kwargs {short(text)}: unsupported expression {short(snippet)} (allowed: dict(...), {{...}}, "
        "lists, numbers, strings, True/False/None, nn.<Activation>, th.optim.<Optimizer>)"
    )


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """RL Zoo's string form, e.g. ``"dict(net_arch=[30, 10], activation_fn=nn.ReLU)"``, parsed with :mod:`ast`.

    RL Zoo itself ``eval``-s this string; here only ``dict(...)``/``{...}``, lists, tuples, numbers, strings,
    booleans, ``None``, ``nn.<Activation>`` (``th.nn.``/``torch.nn.``) and ``th.optim.<Optimizer>``
    (``torch.optim.``) are understood, and nothing is executed.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ConfigError(f"policy_kwargs {short(text)} is not a Python expression: {error.msg}") from None
    value = _literal(tree.body, text.strip())
    if not isinstance(value, dict):
        raise ConfigError(f"policy_kwargs {short(text)} must be dict(...) or {{...}}")
    return value


def policy_kwargs_keys(policy: str) -> list[str]:
    """The keyword arguments a policy alias accepts."""
    cls = LAPG.policy_aliases.get(policy, ActorCriticPolicy)
    names = set(inspect.signature(cls.__init__).parameters)
    if any(p.kind is p.VAR_KEYWORD for p in inspect.signature(cls.__init__).parameters.values()):
        names |= set(inspect.signature(ActorCriticPolicy.__init__).parameters)  # forwarded to every local policy
    names -= {"self", "observation_space", "action_space", "lr_schedule", "kwargs", "features_extractor_class"}
    return sorted(names)


def resolve_policy_kwargs(value: Any, policy: str = "MlpPolicy", where: str = "policy_kwargs") -> dict[str, Any]:
    """``policy_kwargs`` (a mapping or RL Zoo's string form) with classes resolved and keys checked."""
    if value is None:
        return {}
    if isinstance(value, str):
        value = parse_policy_kwargs(value)
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: policy_kwargs must be a mapping or RL Zoo's 'dict(...)' string; got "
                          f"{short(value)}")
    kwargs = dict(value)
    valid = policy_kwargs_keys(policy)
    for key in kwargs:
        if key not in valid:
            raise ConfigError(f"{where}: unknown policy_kwargs key {short(key)} for {policy}; valid keys: {valid}")
    if "activation_fn" in kwargs:
        kwargs["activation_fn"] = resolve_activation(kwargs["activation_fn"], f"{where}: activation_fn")
    if "optimizer_class" in kwargs:
        kwargs["optimizer_class"] = resolve_optimizer(kwargs["optimizer_class"], f"{where}: optimizer_class")
    if "optimizer_kwargs" in kwargs and not isinstance(kwargs["optimizer_kwargs"], dict):
        raise ConfigError(f"{where}: optimizer_kwargs must be a mapping; got {short(kwargs['optimizer_kwargs'])}")
    if "net_arch" in kwargs:
        check_net_arch(kwargs["net_arch"], where)
    return kwargs


def check_net_arch(arch: Any, where: str = "policy_kwargs") -> None:
    """``net_arch``: a list of layer widths, or ``dict(pi=[...], vf=[...])``, within the size caps
    (:data:`MAX_LAYER_WIDTH`, :data:`MAX_LAYERS`, :data:`MAX_HIDDEN_WEIGHTS`)."""
    nets = arch.items() if isinstance(arch, dict) else [("net_arch", arch)]
    for name, layers in nets:
        label = "net_arch" if name == "net_arch" else f"net_arch[{short(name)}]"
        if not isinstance(layers, list) or not all(isinstance(n, int) and not isinstance(n, bool) for n in layers):
            raise ConfigError(f"{where}: net_arch={short(arch)} must be a list of layer widths (or "
                              "dict(pi=[...], vf=[...]))")
        if len(layers) > MAX_LAYERS:
            raise ConfigError(f"{where}: {label} has {len(layers)} layers; at most {MAX_LAYERS} are allowed")
        for width in layers:
            if not 1 <= width <= MAX_LAYER_WIDTH:
                raise ConfigError(f"{where}: {label} width {short(width)} is invalid: it must be an integer in "
                                  f"[1, {MAX_LAYER_WIDTH}]")
        weights = sum(a * b for a, b in zip(layers, layers[1:], strict=False))
        if weights > MAX_HIDDEN_WEIGHTS:
            raise ConfigError(f"{where}: {label}={short(layers)} has {weights} weights between hidden layers; at "
                              f"most {MAX_HIDDEN_WEIGHTS} are allowed")


# -------------------------------------------------------------------------------------------- imports, values
def import_dotted(path: Any, kind: str, where: str, prefixes: tuple[str, ...], base: type) -> Any:
    """What the dotted ``path`` (the value of the entry key ``kind``) names: a string of public names under one of
    ``prefixes``, imported only after those checks (a ``ConfigError`` naming ``where``, the key and the value)."""
    if not isinstance(path, str) or "." not in path:
        raise ConfigError(f"{where}: {kind} {short(path)} is not a dotted path such as "
                          f"'{base.__module__}.{base.__qualname__}' (the config names classes, not objects)")
    if not path.startswith(prefixes):
        raise ConfigError(f"{where}: {kind} {short(path)} is outside the allowed packages {list(prefixes)}")
    if any(not part.isidentifier() or part.startswith("_") for part in path.split(".")):
        # private names and __main__ modules: importing sb3_lapg.zoo.__main__ would run a program
        raise ConfigError(f"{where}: {kind} {short(path)} is refused: only public names (no leading '_') are allowed")
    module, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise ConfigError(f"{where}: {kind} {short(path)} cannot be imported ({_one_line(error)})") from None


def import_class(path: Any, kind: str, where: str) -> Callable[..., Any]:
    """The class named by the dotted ``path`` for the entry key ``kind`` (``callback``, ``env_wrapper``,
    ``vec_env_wrapper``): under :data:`IMPORT_PREFIXES`, and a subclass of :data:`IMPORT_KINDS` ``[kind]`` (or, for
    ``vec_env_wrapper``, one of :data:`VEC_ENV_FACTORIES`), checked before anything from the file is called."""
    base = IMPORT_KINDS[kind]
    target = import_dotted(path, kind, where, IMPORT_PREFIXES, base)
    if kind == "vec_env_wrapper" and path in VEC_ENV_FACTORIES:
        return target
    if not (isinstance(target, type) and issubclass(target, base)):
        what = "a function" if inspect.isroutine(target) else type(target).__name__
        raise ConfigError(f"{where}: {kind} {short(path)} is refused: it is {what}, not a subclass of "
                          f"{base.__module__}.{base.__qualname__}")
    return target


def check_normaliser(target: Any, kwargs: dict[str, Any], kind: str, path: Any, where: str) -> None:
    """Refuse a wrapper that normalises with running statistics (as the constructor does, in the same words): a
    :data:`REFUSED_WRAPPERS` class, except a ``VecNormalize`` with ``training: false`` or nothing to normalise."""
    if not (isinstance(target, type) and issubclass(target, REFUSED_WRAPPERS)):
        return
    if issubclass(target, VecNormalize):
        given = {"training": True, "norm_obs": True, "norm_reward": True, **kwargs}
        if not (given["training"] and (given["norm_obs"] or given["norm_reward"])):
            return
        found = (f"VecNormalize(training={given['training']}, norm_obs={given['norm_obs']}, "
                 f"norm_reward={given['norm_reward']})")
    else:
        found = short(path)
    raise ConfigError(f"{where}: {kind} {found} is refused: {normalization.WHY}; {normalization.INSTEAD}")


def check_kwargs(target: Callable[..., Any], kwargs: dict[str, Any], positional: int, where: str) -> None:
    """Refuse keyword arguments that ``target`` does not take, and missing required ones; ``positional``: leading
    parameters the runner passes (the env of a wrapper)."""
    try:
        params = list(inspect.signature(target).parameters.values())
    except (TypeError, ValueError):  # no signature to check against: the call itself will tell
        return
    given = params[positional:]
    if not any(p.kind is p.VAR_KEYWORD for p in given):
        names = [p.name for p in given if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        for key in kwargs:
            if key not in names:
                raise ConfigError(f"{where}: unknown argument {short(key)} of {target.__qualname__}; valid: {names}")
    for p in given:
        required = p.default is p.empty and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        if required and p.name not in kwargs:
            raise ConfigError(f"{where}: {target.__qualname__} needs the argument {p.name!r}")


def resolve_wrappers(value: Any, kind: str, where: str) -> list[tuple[Callable[..., Any], dict[str, Any]]]:
    """RL Zoo's forms of ``kind`` (a path, ``{path: kwargs}``, or a list of them) → ``[(class, kwargs), ...]``,
    each class checked by :func:`import_class` and its keyword arguments by :func:`check_kwargs`."""
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, dict):
            if len(item) != 1:
                raise ConfigError(f"{where}: a {kind} with arguments is one {{path: {{kwargs}}}} mapping; "
                                  f"got {short(item)}")
            path, kwargs = next(iter(item.items()))
            if kwargs is None:
                kwargs = {}
            if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
                raise ConfigError(f"{where}: the arguments of {short(path)} must be a mapping of names; got "
                                  f"{short(kwargs)}")
        else:
            path, kwargs = item, {}
        target = import_class(path, kind, where)
        check_kwargs(target, kwargs, 0 if kind == "callback" else 1, f"{where}: {kind} {short(path)}")
        check_normaliser(target, kwargs, kind, path, where)
        out.append((target, dict(kwargs)))
    return out


def check_hyperparam(key: str, value: Any) -> Any:
    """``value`` if its type fits the algorithm argument ``key`` (:data:`HYPERPARAM_TYPES`) and it is within the
    size caps; else ``ValueError`` naming the key. Ranges (γ ≤ 1, D ≥ 1, ...) are the constructors' checks."""
    kind = HYPERPARAM_TYPES.get(key)
    if kind is None:
        return value
    if kind == "int" or (kind == "int_or_none" and value is not None):
        return check_int(key, value, None, _CAPS.get(key))  # the lower bound is the constructor's check
    if kind == "int_or_none":
        return value
    if kind == "episodes":  # "auto", null (a fixed n_steps) or a number of episodes
        if value is None or value == "auto":
            return value
        if isinstance(value, str):
            raise ValueError(f"{key}={short(value)} is invalid: it must be 'auto', null or an integer")
        return check_int(key, value, None, _CAPS.get(key))
    if kind == "bool":
        return check_bool(key, value)
    if kind == "baseline":
        baseline_kind(value)  # True, False, "none", "leave_one_out" or "critic"
        return value
    if kind == "critic":
        if not isinstance(value, dict) or "activation_fn" in value:
            raise ValueError(f"{key}={short(value)} is invalid: it must be a mapping of net_arch, learning_rate, "
                             "n_epochs, time_feature, leave_one_out, horizon")
        resolve_critic_kwargs(value)
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{key}={short(value)} is invalid: it must be a string")
        return value
    if kind == "rate" and (callable(value) or (isinstance(value, str) and value.startswith("lin_"))):
        return value  # a schedule, or RL Zoo's lin_<x> (parsed by build_experiment)
    if kind == "real_or_none" and value is None:
        return value
    if kind == "real_or_batch" and value == "batch":
        return value
    allowed = {"real": "a finite number", "rate": "a finite number or 'lin_<number>'",
               "real_or_none": "a finite number or null", "real_or_batch": "a finite number or 'batch'"}[kind]
    try:
        check_real(key, value)
    except ValueError:
        raise ValueError(f"{key}={short(value)} is invalid: it must be {allowed}") from None
    return value


def coerce_number(value: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` as a string; numbers written that way are meant as numbers, at any depth
    (``critic_kwargs: {learning_rate: 1e-3}`` too)."""
    if isinstance(value, dict):
        return {k: coerce_number(v) for k, v in value.items()}
    if isinstance(value, list):
        return [coerce_number(v) for v in value]
    if isinstance(value, str) and _FLOAT.match(value.strip()):
        number = float(value)
        return int(number) if number.is_integer() and "." not in value and "e" not in value.lower() else number
    return value


class LinearSchedule:
    """RL Zoo's ``lin_<x>``: the stepsize ``x * progress_remaining`` (picklable, for ``model.save``)."""

    def __init__(self, initial_value: float) -> None:
        self.initial_value = initial_value

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial_value

    def __repr__(self) -> str:
        return f"lin_{self.initial_value}"


def algo_arguments(algo: str) -> list[str]:
    """The constructor arguments of ``algo`` that a config entry may set."""
    params = inspect.signature(ALGOS[algo].__init__).parameters
    return sorted(name for name in params if name not in RESERVED_ARGS)


def env_arguments(env_id: str) -> list[str] | None:
    """Keyword arguments accepted by the env behind ``env_id`` (None: unknown or open-ended)."""
    try:
        entry = gym.spec(env_id).entry_point
    except gym.error.Error:
        return None
    if isinstance(entry, str):
        module, _, name = entry.partition(":")
        try:
            entry = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError):
            return None
    try:
        params = inspect.signature(entry).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return None
    return sorted({*params, *MAKE_KWARGS} - {"self"})


# ----------------------------------------------------------------------------------------------- experiment
class AlgoHyperparams:
    """``algo_class`` and ``n_steps`` of a run description with ``algo`` and ``hyperparams`` fields (shared by the
    single-process and the distributed configs)."""

    algo: str
    hyperparams: dict[str, Any]

    @property
    def algo_class(self) -> type[AggregatedPolicyGradient]:
        return ALGOS[self.algo]

    @property
    def n_steps(self) -> int:
        default = inspect.signature(self.algo_class.__init__).parameters["n_steps"].default
        return int(self.hyperparams.get("n_steps", default))


@dataclass
class ExperimentConfig(AlgoHyperparams):
    """One entry of a config file, validated and resolved.

    :param name: the entry name (an env id or an experiment name).
    :param algo: ``"lapg"`` or ``"distpg"``.
    :param env_id: the Gymnasium id every sub-env is made from.
    :param n_envs: sub-envs made from ``env_id``: the learners M in the parallel setting, the world copies in
        the multi-agent setting (whose learners are the agents, see :func:`sb3_lapg.zoo.wrappers.agent_learners`).
    :param n_timesteps: the budget, K · (VecEnv sub-envs) · n_steps.
    :param policy: the policy alias.
    :param policy_kwargs: resolved policy keyword arguments.
    :param env_kwargs: keyword arguments of ``gymnasium.make``.
    :param env_wrappers: gym wrappers for every sub-env, ``[(callable, kwargs), ...]``.
    :param vec_env_wrappers: VecEnv wrappers applied in order after the VecEnv is made.
    :param callbacks: extra callbacks, ``[(class, kwargs), ...]``.
    :param frame_stack: RL Zoo's ``frame_stack``: a ``VecFrameStack`` of this many frames around the VecEnv, after
        the VecEnv wrappers as RL Zoo applies it (``None``: none).
    :param hyperparams: the algorithm's own arguments (``learning_rate``, ``n_steps``, ``estimator``, ...).
    :param source: ``file:line`` of the entry.
    :param raw: the entry as read (what the run directory records).
    """

    name: str
    algo: str
    env_id: str
    n_envs: int = 1
    n_timesteps: int = 0
    policy: str = "MlpPolicy"
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    env_wrappers: list[tuple[Callable[..., Any], dict[str, Any]]] = field(default_factory=list)
    vec_env_wrappers: list[tuple[Callable[..., Any], dict[str, Any]]] = field(default_factory=list)
    callbacks: list[tuple[Callable[..., Any], dict[str, Any]]] = field(default_factory=list)
    frame_stack: int | None = None
    hyperparams: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict)

    def make_env(self, seed: int | None = None) -> VecEnv:
        """The training VecEnv: ``n_envs`` sub-envs of ``env_id`` (seeded ``seed + i``), then the VecEnv wrappers.

        Cooperative Navigation without env wrappers uses the vectorised ``cooperative_navigation_v0.vec_env``,
        which gives the same trajectories as the Gymnasium id sub-env by sub-env. A ``ValueError`` or
        ``TypeError`` of the env or of a wrapper (a bad ``env_kwargs`` value, say) becomes a :class:`ConfigError`
        naming the entry.
        """
        key = "env_kwargs"
        try:
            if self.env_id == COOPERATIVE_NAVIGATION_ID and not self.env_wrappers:
                env: VecEnv = cooperative_navigation_v0.vec_env(n_envs=self.n_envs, **self.env_kwargs)
                if seed is not None:
                    env.seed(seed)
            else:
                wrappers = self.env_wrappers

                def wrap(e: gym.Env) -> gym.Env:
                    for cls, kwargs in wrappers:
                        e = cls(e, **kwargs)
                    return e

                key = "env_kwargs or env_wrapper"
                env = make_vec_env(self.env_id, n_envs=self.n_envs, seed=seed, env_kwargs=self.env_kwargs,
                                   wrapper_class=wrap if wrappers else None)
            key = "vec_env_wrapper"
            for fn, kwargs in self.vec_env_wrappers:
                env = fn(env, **kwargs)
                if not isinstance(env, VecEnv):
                    raise TypeError(f"{fn.__qualname__} returned {type(env).__name__}, not a VecEnv")
            if self.frame_stack is not None:  # where RL Zoo stacks: after the VecEnv wrappers
                env = VecFrameStack(env, self.frame_stack)
        except (ValueError, TypeError, AssertionError, AttributeError, KeyError, IndexError,
                gym.error.Error) as error:  # Gymnasium checks with assert; a wrapper's wrong argument raises anything
            raise ConfigError(f"{self.source}: {key}: {_one_line(error) or type(error).__name__}") from None
        return env

    def make_callbacks(self) -> list[BaseCallback]:
        """The entry's ``callback`` classes, built with their keyword arguments."""
        out = []
        for cls, kwargs in self.callbacks:
            try:
                out.append(cls(**kwargs))
            except (ValueError, TypeError) as error:
                raise ConfigError(f"{self.source}: callback {cls.__qualname__}: {_one_line(error)}") from None
        return out

    def n_iterations(self, env: VecEnv, n_timesteps: int | None = None) -> int:
        """K: the iterations ``learn(n_timesteps)`` makes on ``env``."""
        budget = self.n_timesteps if n_timesteps is None else n_timesteps
        return max(1, math.ceil(budget / (env.num_envs * self.n_steps)))

    def make_model(self, env: VecEnv, seed: int | None = None, tensorboard_log: str | None = None,
                   verbose: int = 0, device: str = "auto", **overrides: Any) -> AggregatedPolicyGradient:
        """The algorithm on ``env`` with this entry's hyper-parameters (``overrides`` win); the constructor's
        ``ValueError`` or ``TypeError`` (which name the argument) becomes a :class:`ConfigError` naming the entry."""
        kwargs = {**self.hyperparams, **overrides}
        try:
            return self.algo_class(self.policy, env, policy_kwargs=dict(self.policy_kwargs), seed=seed,
                                   tensorboard_log=tensorboard_log, verbose=verbose, device=device, **kwargs)
        except (ValueError, TypeError) as error:
            raise ConfigError(f"{self.source}: {_one_line(error)}") from None


def _check_count(value: Any, key: str, where: str, cap: int) -> int:
    """A positive integer up to ``cap``; integer-valued floats (``n_timesteps: !!float 1e6``, RL Zoo's habit) too."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    try:
        return check_int(key, value, 1, cap)
    except ValueError as error:
        raise ConfigError(f"{where}: {error}") from None


def effective_entry(entry: dict[str, Any], overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The entry as run: its keys with ``overrides`` applied and numbers such as ``1e-3`` coerced."""
    return {k: coerce_number(v) for k, v in {**entry, **(overrides or {})}.items()}


def build_experiment(config: ConfigFile, name: str, algo: str, overrides: dict[str, Any] | None = None,
                     override_flag: str = "-params") -> ExperimentConfig:
    """Validate entry ``name`` of ``config`` for ``algo``; ``overrides`` (e.g. ``-params``) replace its keys.

    Errors name the file and line of a key, or ``override_flag`` for a key given by ``overrides``.
    """
    if algo not in ALGOS:
        raise ConfigError(f"--algo {short(algo)} is invalid: allowed values are {sorted(ALGOS)}")
    if name not in config.data:
        raise ConfigError(f"{config.path}: no entry {short(name)}; entries: {short(sorted(config.data))}")
    overrides = dict(overrides or {})
    entry = effective_entry(config.data[name], overrides)

    def at(key: str) -> str:
        return override_flag if key in overrides else config.where(name, key)

    valid = sorted({*RUN_KEYS, *algo_arguments(algo)})
    for key in entry:
        if key == "normalize":  # RL Zoo's VecNormalize(training=True): running statistics
            raise ConfigError(f"{at(key)}: normalize (RL Zoo's VecNormalize with running statistics) is refused: "
                              f"{normalization.WHY}; {normalization.INSTEAD}")
        if key in UNSUPPORTED_KEYS:
            raise ConfigError(f"{at(key)}: {short(key)} is not supported by sb3-lapg (it would change what the "
                              "learners see); remove it")
        if key not in valid:
            raise ConfigError(f"{at(key)}: unknown key {short(key)} in entry {short(name)} for --algo {algo}; "
                              f"valid keys: {valid}")

    env_id = entry.get("env_id", name)
    if not isinstance(env_id, str) or env_id not in gym.registry:
        hint = "" if "env_id" in entry else " (an experiment-named entry needs env_id: <gym id>)"
        raise ConfigError(f"{at('env_id')}: env id {short(env_id)} is not a registered Gymnasium env{hint}")
    policy = entry.get("policy", "MlpPolicy")
    if not isinstance(policy, str) or policy not in ALGOS[algo].policy_aliases:
        raise ConfigError(f"{at('policy')}: policy={short(policy)} is invalid: allowed "
                          f"{sorted(ALGOS[algo].policy_aliases)}")
    env_kwargs = entry.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ConfigError(f"{at('env_kwargs')}: env_kwargs must be a mapping; got {short(env_kwargs)}")
    accepted = env_arguments(env_id)
    for key in env_kwargs:
        if not isinstance(key, str) or (accepted is not None and key not in accepted):
            raise ConfigError(f"{at('env_kwargs')}: unknown env_kwargs key {short(key)} for {env_id}; valid keys: "
                              f"{accepted}")
    hyperparams = {k: v for k, v in entry.items() if k not in RUN_KEYS}
    lr = hyperparams.get("learning_rate")
    if isinstance(lr, str):
        match = re.fullmatch(r"lin_([0-9.eE+-]+)", lr)
        if match is None or not _FLOAT.match(match.group(1)) or not math.isfinite(float(match.group(1))) or \
                float(match.group(1)) <= 0:  # lin_0 would be a learning rate of 0 throughout: nothing learns
            raise ConfigError(f"{at('learning_rate')}: learning_rate={short(lr)} is invalid: a number > 0 or "
                              "'lin_<number > 0>'")
        hyperparams["learning_rate"] = LinearSchedule(float(match.group(1)))
    for key, value in hyperparams.items():
        try:
            check_hyperparam(key, value)
        except ValueError as error:
            raise ConfigError(f"{at(key)}: {error}") from None
    n_envs = _check_count(entry.get("n_envs", 1), "n_envs", at("n_envs"), MAX_N_ENVS)
    n_steps = hyperparams.get("n_steps")
    if n_steps is not None and n_steps * n_envs > MAX_ROLLOUT_ROWS:
        raise ConfigError(f"{at('n_steps')}: n_steps={n_steps} times n_envs={n_envs} is {n_steps * n_envs} rollout "
                          f"rows per iteration; at most {MAX_ROLLOUT_ROWS} are allowed")
    return ExperimentConfig(
        name=name,
        algo=algo,
        env_id=env_id,
        n_envs=n_envs,
        n_timesteps=_check_count(entry.get("n_timesteps", 1), "n_timesteps", at("n_timesteps"), MAX_N_TIMESTEPS),
        policy=policy,
        policy_kwargs=resolve_policy_kwargs(entry.get("policy_kwargs"), policy, at("policy_kwargs")),
        env_kwargs=dict(env_kwargs),
        env_wrappers=resolve_wrappers(entry.get("env_wrapper"), "env_wrapper", at("env_wrapper")),
        vec_env_wrappers=resolve_wrappers(entry.get("vec_env_wrapper"), "vec_env_wrapper", at("vec_env_wrapper")),
        callbacks=resolve_wrappers(entry.get("callback"), "callback", at("callback")),
        frame_stack=(None if entry.get("frame_stack") is None
                     else _check_count(entry["frame_stack"], "frame_stack", at("frame_stack"), MAX_FRAME_STACK)),
        hyperparams=hyperparams,
        source=config.where(name),
        raw=dict(config.data[name]),
    )


def load_experiment(path: str, name: str, algo: str, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """Entry ``name`` of the YAML file ``path`` for ``algo`` (see :func:`build_experiment`)."""
    return build_experiment(read_config_file(path), name, algo, overrides)


def parse_override(item: str, flag: str = "-params") -> tuple[str, Any]:
    """One override, RL Zoo's ``key:value`` (``key=value``, the older ``--hp`` form, is also understood: the first
    of ``:`` and ``=`` separates); the value is read as YAML without aliases (never ``eval``-ed).

    :param flag: the command-line flag, for error messages.
    """
    if not isinstance(item, str):
        raise ConfigError(f"{flag} {short(item)} is invalid: expected key:value, e.g. learning_rate:0.001")
    cut = min((i for i in (item.find(":"), item.find("=")) if i >= 0), default=-1)
    key, text = (item[:cut].strip(), item[cut + 1:]) if cut >= 0 else ("", "")
    if cut < 0 or not key.isidentifier():
        raise ConfigError(f"{flag} {short(item)} is invalid: expected key:value, e.g. learning_rate:0.001")
    if not text.strip():
        return key, None
    try:
        value, _ = safe_load(text, f"{flag} {key}")
    except ConfigError as error:
        raise ConfigError(f"{flag} {short(item)}: the value is not valid YAML ({error})") from None
    return key, coerce_number(value)


__all__ = [
    "ACTIVATIONS",
    "ALGOS",
    "OPTIMIZERS",
    "ConfigError",
    "ConfigFile",
    "ExperimentConfig",
    "LinearSchedule",
    "NoAliasSafeLoader",
    "build_experiment",
    "check_hyperparam",
    "load_experiment",
    "parse_override",
    "parse_policy_kwargs",
    "read_config_file",
    "resolve_policy_kwargs",
    "safe_load",
]

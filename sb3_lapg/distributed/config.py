"""The run configuration of a distributed LAPG/DistPG run, from the command line and an RL-Zoo-style YAML file.

A minimal, safe loader: YAML through ``yaml.safe_load``, ``--hp key=value`` values through ``json.loads`` or
``yaml.safe_load``; nothing is ever ``eval``-ed. Class names in ``policy_kwargs`` (``activation_fn``,
``optimizer_class``) are looked up by name in ``torch.nn`` / ``torch.optim`` only.
"""

from __future__ import annotations

import inspect
import json
import math
import re
from dataclasses import asdict, dataclass, field
from typing import Any

import torch as th
import yaml

from sb3_lapg.common.distributed_pg import DistributedPolicyGradient
from sb3_lapg.distpg import DistPG
from sb3_lapg.lapg import LAPG

ALGOS: dict[str, type[DistributedPolicyGradient]] = {"lapg": LAPG, "distpg": DistPG}

#: keys of a YAML entry that are not algorithm hyper-parameters
RUN_KEYS = ("n_envs", "n_timesteps", "policy", "policy_kwargs", "env_kwargs", "reward_scales")
#: constructor arguments the runner sets itself
_RESERVED = {"self", "policy", "env", "n_envs", "seed", "verbose", "device", "tensorboard_log", "policy_kwargs",
             "_init_setup_model", "setting", "stats_window_size"}
#: RL Zoo keys this runner cannot honour (they would change the environment or the algorithm silently)
_UNSUPPORTED = ("normalize", "env_wrapper", "vec_env_wrapper", "frame_stack", "callback", "policy_delay")
_NON_NUMERIC = ("estimator", "sigma2", "baseline")
_FLOAT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class ConfigError(ValueError):
    """A user mistake in the command line or the config file; its message is one line naming the culprit."""


@dataclass
class RunConfig:
    """Everything a controller or learner needs; every rank builds the same one from the same arguments.

    :param algo: ``"lapg"`` (Algorithm 2) or ``"distpg"`` (Algorithm 1).
    :param env_id: the Gymnasium env id of every learner's environment.
    :param n_learners: M; rank 0 is the controller, ranks 1..M the learners.
    :param n_timesteps: training budget; the run makes ``ceil(n_timesteps / (M · n_steps))`` iterations.
    :param seed: base seed: θ^1 and learner m's rollout at iteration k are functions of (seed, m, k).
    :param policy: SB3 policy alias (``"MlpPolicy"``).
    :param policy_kwargs: keyword arguments of the policy (classes already resolved).
    :param env_kwargs: keyword arguments of ``gymnasium.make``.
    :param hyperparams: algorithm arguments (``learning_rate``, ``n_steps``, ``gamma``, ``D``, ``xi``, ...).
    :param reward_scales: c_m, learner m's reward multiplier (heterogeneous losses ℓ_m); ``None``: all 1.
    :param logdir: where the controller writes its CSVs, TensorBoard events and checkpoint.
    :param learner_timeout_s: how long the controller waits for a learner's report and upload in one iteration.
    :param controller_timeout_s: how long a learner waits for the controller before it exits.
    :param link_latency_ms: injected latency per message on the controller's link (0: none).
    :param link_bandwidth_mbps: injected bandwidth of the controller's link in Mbit/s (0: unlimited).
    :param checkpoint_every: write ``logdir/checkpoint.zip`` every this many iterations (and at the end).
    :param resume: continue from ``logdir/checkpoint.zip``.
    :param device: torch device of the policies.
    :param torch_threads: intra-op threads per process (1: many processes share few cores).
    :param verbose: 0 quiet, 1 one line per iteration on the controller.
    """

    algo: str
    env_id: str
    n_learners: int
    n_timesteps: int
    seed: int = 0
    policy: str = "MlpPolicy"
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    reward_scales: list[float] | None = None
    logdir: str = "logs/distributed"
    learner_timeout_s: float = 60.0
    controller_timeout_s: float = 600.0
    link_latency_ms: float = 0.0
    link_bandwidth_mbps: float = 0.0
    checkpoint_every: int = 10
    resume: bool = False
    device: str = "cpu"
    torch_threads: int = 1
    verbose: int = 0

    @property
    def algo_class(self) -> type[DistributedPolicyGradient]:
        return ALGOS[self.algo]

    @property
    def n_steps(self) -> int:
        default = inspect.signature(self.algo_class.__init__).parameters["n_steps"].default
        return int(self.hyperparams.get("n_steps", default))

    @property
    def n_iterations(self) -> int:
        """K, the number of iterations: what ``learn(n_timesteps)`` makes with M learners of ``n_steps`` each."""
        return max(1, math.ceil(self.n_timesteps / (self.n_learners * self.n_steps)))

    def fingerprint(self) -> dict[str, str]:
        """The fields that define the algorithm's trajectory; a resumed run must match them."""
        keys = ("algo", "env_id", "n_learners", "seed", "policy", "policy_kwargs", "env_kwargs", "hyperparams",
                "reward_scales")
        data = asdict(self)
        return {key: repr(data[key]) for key in keys}


# ------------------------------------------------------------------------------------------------ parsing
def parse_value(text: str) -> Any:
    """A ``--hp`` value: JSON first (so ``1e-3`` is a number), then YAML (``batch``, ``[64, 64]``); never eval."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        return _coerce_number(yaml.safe_load(text))
    except yaml.YAMLError as error:
        raise ConfigError(f"--hp value {text!r} is not valid JSON or YAML ({_first_line(error)})") from None


def parse_hp(items: list[str]) -> dict[str, Any]:
    """``["key=value", ...]`` → ``{key: value}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ConfigError(f"--hp {item!r} is invalid: expected key=value with a Python identifier as key")
        out[key] = parse_value(value)
    return out


def load_yaml_entry(path: str, name: str) -> dict[str, Any]:
    """Entry ``name`` of an RL-Zoo-style YAML file (top-level keys are env ids or experiment names)."""
    try:
        with open(path) as file:
            data = yaml.safe_load(file)
    except OSError as error:
        raise ConfigError(f"-conf {path!r} cannot be read: {error.strerror}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"-conf {path!r} is not valid YAML: {_first_line(error)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"-conf {path!r} must map entry names to mappings; got {type(data).__name__}")
    if name not in data:
        raise ConfigError(f"--config-name {name!r} is not in {path!r}; its entries are {sorted(map(str, data))}")
    entry = data[name]
    if not isinstance(entry, dict):
        raise ConfigError(f"entry {name!r} of {path!r} must be a mapping of hyper-parameters; got {entry!r}")
    return {str(k): _coerce_number(v) for k, v in entry.items()}


def _coerce_number(value: Any) -> Any:
    # PyYAML (YAML 1.1) reads 1e-3 as a string; hyper-parameters written that way are meant as numbers
    if isinstance(value, str) and _FLOAT.match(value.strip()):
        return float(value)
    return value


def _first_line(error: BaseException) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


def _resolve_class(name: Any, module: Any, key: str, base: type) -> type:
    if isinstance(name, type) and issubclass(name, base):
        return name
    text = str(name).split(".")[-1]
    by_lower = {attr.lower(): attr for attr in dir(module)}
    candidate = getattr(module, by_lower.get(text.lower(), text), None)
    if not (isinstance(candidate, type) and issubclass(candidate, base)):
        raise ConfigError(f"policy_kwargs.{key}={name!r} is invalid: expected the name of a class in "
                          f"{module.__name__} (e.g. {'ReLU' if base is th.nn.Module else 'SGD'})")
    return candidate


def resolve_policy_kwargs(value: Any) -> dict[str, Any]:
    """``policy_kwargs`` as a mapping with ``activation_fn``/``optimizer_class`` names turned into classes."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"policy_kwargs={value!r} is invalid: it must be a mapping (RL Zoo's string form is "
                          "evaluated code, which this loader refuses)")
    kwargs = dict(value)
    if "activation_fn" in kwargs:
        kwargs["activation_fn"] = _resolve_class(kwargs["activation_fn"], th.nn, "activation_fn", th.nn.Module)
    if "optimizer_class" in kwargs:
        kwargs["optimizer_class"] = _resolve_class(kwargs["optimizer_class"], th.optim, "optimizer_class",
                                                   th.optim.Optimizer)
    if "optimizer_kwargs" in kwargs and not isinstance(kwargs["optimizer_kwargs"], dict):
        raise ConfigError(f"policy_kwargs.optimizer_kwargs={kwargs['optimizer_kwargs']!r} must be a mapping")
    return kwargs


def allowed_hyperparams(algo: str) -> list[str]:
    params = inspect.signature(ALGOS[algo].__init__).parameters
    return sorted(name for name in params if name not in _RESERVED)


def build_config(
    *,
    algo: str,
    env_id: str | None,
    n_learners: int | None,
    n_timesteps: int | None,
    seed: int,
    conf_file: str | None,
    config_name: str | None,
    hp: list[str],
    **run_options: Any,
) -> RunConfig:
    """Merge, lowest precedence first: the YAML entry, ``--hp`` pairs, then explicit flags; validate each field.

    :param n_learners: M from the launcher (``WORLD_SIZE - 1``) or ``--n-learners``; ``None``: the entry's n_envs.
    """
    if algo not in ALGOS:
        raise ConfigError(f"--algo {algo!r} is invalid: allowed values are {sorted(ALGOS)}")
    if not env_id:
        raise ConfigError("--env is required (a registered Gymnasium env id, e.g. CartPole-v1)")
    entry: dict[str, Any] = {}
    if conf_file is not None:
        entry = load_yaml_entry(conf_file, config_name or env_id)
    elif config_name is not None:
        raise ConfigError(f"--config-name {config_name!r} needs -conf FILE")
    entry.update(parse_hp(hp))
    for key in _UNSUPPORTED:
        if key in entry:
            raise ConfigError(f"{key}={entry[key]!r} is not supported by the distributed runner; remove it")
    allowed = allowed_hyperparams(algo)
    unknown = sorted(set(entry) - set(RUN_KEYS) - set(allowed))
    if unknown:
        raise ConfigError(f"hyper-parameter {unknown[0]!r} is unknown for --algo {algo}; allowed: "
                          f"{sorted([*allowed, *RUN_KEYS])}")

    n_envs = entry.get("n_envs")
    if n_envs is not None and (not _is_int(n_envs) or n_envs < 1):
        raise ConfigError(f"n_envs={n_envs!r} is invalid: it must be an integer >= 1 (the number of learners M)")
    if n_learners is None:
        if n_envs is None:
            raise ConfigError("the number of learners is unknown: pass --n-learners M (or n_envs in the config)")
        n_learners = int(n_envs)
    elif n_envs is not None and n_envs != n_learners:
        raise ConfigError(f"n_envs={n_envs} in the config but the run has M={n_learners} learners; launch "
                          f"{n_envs + 1} processes (--nproc-per-node {n_envs + 1}) or drop n_envs")
    if n_timesteps is None:
        n_timesteps = entry.get("n_timesteps")
        if n_timesteps is None:
            raise ConfigError("--n-timesteps is required (or n_timesteps in the config entry)")
        n_timesteps = int(n_timesteps) if isinstance(n_timesteps, float) and n_timesteps.is_integer() else n_timesteps
    if not _is_int(n_timesteps) or n_timesteps < 1:
        raise ConfigError(f"--n-timesteps {n_timesteps!r} is invalid: it must be an integer >= 1")
    if not _is_int(seed) or seed < 0:
        raise ConfigError(f"--seed {seed!r} is invalid: it must be an integer >= 0")
    policy = entry.get("policy", "MlpPolicy")
    if policy not in ("MlpPolicy", "CnnPolicy", "MultiInputPolicy"):
        raise ConfigError(f"policy={policy!r} is invalid for the distributed runner (parallel setting): allowed "
                          "'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy'")
    env_kwargs = entry.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ConfigError(f"env_kwargs={env_kwargs!r} is invalid: it must be a mapping")
    scales = entry.get("reward_scales")
    if scales is not None:
        if not isinstance(scales, list) or len(scales) != n_learners:
            raise ConfigError(f"reward_scales={scales!r} is invalid: it must be a list of {n_learners} numbers > 0")
        if not all(isinstance(c, (int, float)) and not isinstance(c, bool) and c > 0 for c in scales):
            raise ConfigError(f"reward_scales={scales!r} is invalid: every entry must be a number > 0")
        scales = [float(c) for c in scales]
    _check_run_options(run_options)
    hyperparams = {k: v for k, v in entry.items() if k not in RUN_KEYS}
    for key, value in hyperparams.items():
        textual = key in _NON_NUMERIC or (key == "xi" and value is None)
        if not textual and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ConfigError(f"{key}={value!r} is invalid: it must be a number (schedules are not supported here)")
    return RunConfig(algo=algo, env_id=env_id, n_learners=int(n_learners), n_timesteps=int(n_timesteps),
                     seed=int(seed), policy=policy, policy_kwargs=resolve_policy_kwargs(entry.get("policy_kwargs")),
                     env_kwargs=dict(env_kwargs), hyperparams=hyperparams, reward_scales=scales, **run_options)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_run_options(options: dict[str, Any]) -> None:
    positive = ("learner_timeout_s", "controller_timeout_s")
    non_negative = ("link_latency_ms", "link_bandwidth_mbps")
    for key in positive:
        if key in options and not (math.isfinite(options[key]) and options[key] > 0):
            raise ConfigError(f"--{key.replace('_', '-')} {options[key]!r} is invalid: it must be a number > 0")
    for key in non_negative:
        if key in options and not (math.isfinite(options[key]) and options[key] >= 0):
            raise ConfigError(f"--{key.replace('_', '-')} {options[key]!r} is invalid: it must be a number >= 0")
    for key in ("checkpoint_every", "torch_threads"):
        if key in options and (not _is_int(options[key]) or options[key] < 1):
            raise ConfigError(f"--{key.replace('_', '-')} {options[key]!r} is invalid: it must be an integer >= 1")

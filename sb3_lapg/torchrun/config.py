"""The run configuration of a distributed LAPG/DistPG run, from the command line and an RL-Zoo-style YAML file.

YAML entries go through the package's own safe loader, :mod:`sb3_lapg.config` (a ``yaml.SafeLoader`` without
aliases, allow-listed classes, ``file:line`` in errors), so a file means the same to ``sb3-lapg`` and to this
runner. ``-params key:value`` (alias ``--hp``; ``key=value`` is also understood) is parsed by
:func:`sb3_lapg.config.parse_override`, as on ``sb3-lapg``'s command line. Nothing is ever ``eval``-ed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym

from sb3_lapg import config as core_config
from sb3_lapg.common.base_class import AggregatedPolicyGradient
from sb3_lapg.validation import short

ALGOS: dict[str, type[AggregatedPolicyGradient]] = core_config.ALGOS
#: largest --seed (numpy's seeds are 32-bit)
MAX_SEED = 2**32 - 1

#: keys only this runner knows (the core loader would reject them): learner m's reward scale c_m
DIST_KEYS = ("reward_scales",)
Wrapper = tuple[Callable[..., Any], dict[str, Any]]


#: a user mistake in the command line or the config file (the package's one ConfigError): one line naming the culprit
ConfigError = core_config.ConfigError


@dataclass
class RunConfig(core_config.AlgoHyperparams):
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
    :param env_wrappers: gym wrappers of every learner's env, ``[(callable, kwargs), ...]`` (YAML ``env_wrapper``).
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
    :param trust_file: resume from a checkpoint by unpickling it as SB3 does (``--trust-file``), for a file that needs
        it and comes from a source you trust (see docs/security.md); not part of the run's fingerprint.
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
    env_wrappers: list[Wrapper] = field(default_factory=list)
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
    trust_file: bool = False


    @property
    def n_iterations(self) -> int:
        """K, the number of iterations: what ``learn(n_timesteps)`` makes with M learners of ``n_steps`` each."""
        return max(1, math.ceil(self.n_timesteps / (self.n_learners * self.n_steps)))

    def fingerprint(self) -> dict[str, str]:
        """The fields that define the algorithm's trajectory; a resumed run must match them."""
        keys = ("algo", "env_id", "n_learners", "seed", "policy", "policy_kwargs", "env_kwargs", "hyperparams",
                "reward_scales")
        data = asdict(self)
        # the sampling apart: runs of releases before the whole-episode default (no such key) sampled n_steps
        hyperparams = dict(data["hyperparams"])
        data["n_episodes"] = hyperparams.pop("n_episodes", "auto")
        data["hyperparams"] = hyperparams
        out = {key: repr(data[key]) for key in (*keys, "n_episodes")}
        # a function's repr holds its address; its dotted name is stable across processes and restarts
        out["env_wrappers"] = repr([(f"{fn.__module__}.{fn.__qualname__}", kwargs) for fn, kwargs in self.env_wrappers])
        return out


# ------------------------------------------------------------------------------------------------ parsing
def parse_hp(items: Sequence[str], flag: str = "-params") -> dict[str, Any]:
    """``["key:value", ...]`` (or ``key=value``) → ``{key: value}``, by :func:`sb3_lapg.config.parse_override`.

    :param flag: the command-line flag, for error messages.
    """
    return dict(core_config.parse_override(item, flag) for item in items)


def allowed_hyperparams(algo: str) -> list[str]:
    """Algorithm arguments a config or ``-params`` may set."""
    return core_config.algo_arguments(algo)


def _check_hp(hp: dict[str, Any], algo: str, flag: str) -> None:
    """Override pairs, checked here so the message names ``flag`` (the core loader would name a file line)."""
    valid = sorted({*core_config.RUN_KEYS, *DIST_KEYS, *allowed_hyperparams(algo)})
    for key, value in hp.items():
        if key not in valid:
            raise ConfigError(f"{flag} {key}: hyper-parameter {short(key)} is unknown for --algo {algo}; "
                              f"allowed: {valid}")
        try:
            core_config.check_hyperparam(key, value)
        except ValueError as error:
            raise ConfigError(f"{flag} {error}") from None


def _entry(algo: str, env_id: str, conf_file: str | None, config_name: str | None,
           hp: dict[str, Any], flag: str) -> tuple[core_config.ExperimentConfig, dict[str, Any]]:
    """The validated entry (the YAML one, or an empty one for ``env_id``) with the overrides ``hp`` applied; and
    the values of :data:`DIST_KEYS`, taken out before the core loader sees them."""
    if conf_file is not None:
        file = core_config.read_config_file(conf_file)
        name = config_name or env_id
        if name not in file.data:
            raise ConfigError(f"--config-name {short(name)} is not in '{conf_file}'; its entries are "
                              f"{short(sorted(file.data))}")
    elif config_name is not None:
        raise ConfigError(f"--config-name {short(config_name)} needs -conf FILE")
    else:
        file, name = core_config.ConfigFile(flag, {env_id: {}}, {}), env_id
    entry = dict(file.data[name])
    overrides = dict(hp)
    extras = {key: overrides.pop(key, entry.pop(key, None)) for key in DIST_KEYS}
    scoped = core_config.ConfigFile(file.path, {**file.data, name: entry}, file.lines)
    experiment = core_config.build_experiment(scoped, name, algo, overrides=overrides, override_flag=flag)
    if experiment.env_id != env_id:
        raise ConfigError(f"--env {short(env_id)} differs from env_id={short(experiment.env_id)} of entry "
                          f"{short(name)}")
    return experiment, {**entry, **overrides, **extras}


def build_config(
    *,
    algo: str,
    env_id: str | None,
    n_learners: int | None,
    n_timesteps: int | None,
    seed: int,
    conf_file: str | None,
    config_name: str | None,
    hp: Sequence[str] = (),
    params: Sequence[str] = (),
    **run_options: Any,
) -> RunConfig:
    """Merge, lowest precedence first: the YAML entry, the overrides, then explicit flags; validate each field.

    :param n_learners: M from the launcher (``WORLD_SIZE - 1``) or ``--n-learners``; ``None``: the entry's n_envs.
    :param hp: ``--hp`` items (``key=value`` or ``key:value``), named ``--hp`` in error messages.
    :param params: ``-params`` items (``key:value``), applied after ``hp``.
    """
    if algo not in ALGOS:
        raise ConfigError(f"--algo {short(algo)} is invalid: allowed values are {sorted(ALGOS)}")
    if not env_id:
        raise ConfigError("--env is required (a registered Gymnasium env id, e.g. CartPole-v1)")
    env_id, conf_file, config_name = resolve_env(algo, env_id, conf_file, config_name)
    flag = "-params" if params else "--hp"
    overrides = parse_hp(hp, "--hp")
    _check_hp(overrides, algo, "--hp")
    from_params = parse_hp(params, "-params")
    _check_hp(from_params, algo, "-params")
    overrides.update(from_params)
    experiment, given = _entry(algo, env_id, conf_file, config_name, overrides, flag)
    wrapper_scales = _reward_scales_of_wrappers(experiment)
    if wrapper_scales is not None:
        if given.get("reward_scales") is not None:
            raise ConfigError(f"reward_scales and vec_env_wrapper {REWARD_SCALES_WRAPPER} both set the learners' "
                              "reward scales; keep one")
        given["reward_scales"] = wrapper_scales
    if given.get("setting", "auto") not in ("auto", "parallel"):
        raise ConfigError(f"setting={short(given['setting'])} is invalid for the distributed runner: only the "
                          "parallel setting (one env per learner process) is supported")
    if "n_envs" in given:
        n_envs = experiment.n_envs
        if n_learners is None:
            n_learners = n_envs
        elif n_envs != n_learners:
            raise ConfigError(f"n_envs={n_envs} in the config but the run has M={short(n_learners)} learners; "
                              f"launch {n_envs + 1} processes (--nproc-per-node {n_envs + 1}) or drop n_envs")
    if n_learners is None:
        raise ConfigError("the number of learners is unknown: pass --n-learners M (or n_envs in the config)")
    if not _is_int(n_learners) or not 1 <= n_learners <= core_config.MAX_N_ENVS:
        raise ConfigError(f"the number of learners M={short(n_learners)} is invalid: it must be an integer in "
                          f"[1, {core_config.MAX_N_ENVS}]")
    if n_timesteps is None:
        if "n_timesteps" not in given:
            raise ConfigError("--n-timesteps is required (or n_timesteps in the config entry)")
        n_timesteps = experiment.n_timesteps
    if not _is_int(n_timesteps) or not 1 <= n_timesteps <= core_config.MAX_N_TIMESTEPS:
        raise ConfigError(f"--n-timesteps {short(n_timesteps)} is invalid: it must be an integer in "
                          f"[1, {core_config.MAX_N_TIMESTEPS}]")
    if not _is_int(seed) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed {short(seed)} is invalid: it must be an integer in [0, {MAX_SEED}]")
    if experiment.policy not in ("MlpPolicy", "CnnPolicy", "MultiInputPolicy"):
        raise ConfigError(f"policy={short(experiment.policy)} is invalid for the distributed runner (parallel "
                          "setting): allowed 'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy'")
    scales = given.get("reward_scales")
    if scales is not None:
        if not isinstance(scales, list) or len(scales) != n_learners:
            raise ConfigError(f"reward_scales={short(scales)} is invalid: it must be a list of {n_learners} "
                              "numbers > 0")
        if not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and c > 0
                   for c in scales):
            raise ConfigError(f"reward_scales={short(scales)} is invalid: every entry must be a finite number > 0")
        scales = [float(c) for c in scales]
    _check_run_options(run_options)
    return RunConfig(algo=algo, env_id=env_id, n_learners=int(n_learners), n_timesteps=int(n_timesteps),
                     seed=int(seed), policy=experiment.policy, policy_kwargs=dict(experiment.policy_kwargs),
                     env_kwargs=dict(experiment.env_kwargs), hyperparams=dict(experiment.hyperparams),
                     reward_scales=scales, env_wrappers=list(experiment.env_wrappers), **run_options)


#: the one VecEnv wrapper the runner honours: learner m's reward scale c_m, which each learner applies itself
REWARD_SCALES_WRAPPER = "sb3_lapg.zoo.wrappers.learner_reward_scales"


def resolve_env(algo: str, env: str, conf_file: str | None, config_name: str | None
                ) -> tuple[str, str | None, str | None]:
    """``(env_id, conf_file, config_name)`` for ``--env``: a Gymnasium id, or, as ``sb3-lapg train`` takes it, the
    name of an entry (an experiment name, whose ``env_id`` key names the env) of ``-conf`` or, without ``-conf``,
    of the packaged ``zoo_configs/<algo>.yml``."""
    if env in gym.registry or config_name is not None:
        if env not in gym.registry:
            raise ConfigError(f"--env {short(env)} is not a registered Gymnasium env id")
        return env, conf_file, config_name
    from sb3_lapg.resources import packaged_config

    path = conf_file or packaged_config(algo)
    entry = core_config.read_config_file(path).data.get(env)
    if not isinstance(entry, dict):
        raise ConfigError(f"--env {short(env)} is neither a registered Gymnasium env id nor an entry of '{path}'")
    env_id = entry.get("env_id", env)
    if not isinstance(env_id, str) or env_id not in gym.registry:
        raise ConfigError(f"entry {short(env)} of '{path}': env_id={short(env_id)} is not a registered Gymnasium "
                          "env id")
    return env_id, path, env


def _reward_scales_of_wrappers(experiment: core_config.ExperimentConfig) -> list[Any] | None:
    """The reward scales of a :data:`REWARD_SCALES_WRAPPER` ``vec_env_wrapper`` (None: there is none); any other
    wrapper or callback is refused in one line naming it and why."""
    scales = None
    for fn, kwargs in experiment.vec_env_wrappers:
        name = f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', fn)}"
        if name != REWARD_SCALES_WRAPPER:
            raise ConfigError(
                f"vec_env_wrapper {short(name)} cannot be honoured by the distributed runner: each learner process "
                f"owns a one-env VecEnv and the controller none, so only {REWARD_SCALES_WRAPPER} (learner m's "
                "reward scale) is translated; " + (
                    "the multi-agent setting is not supported either (use sb3-lapg train)"
                    if name.endswith("agent_learners") else "remove it, or train with sb3-lapg train"))
        scales = list(kwargs.get("reward_scales") or [])
    for cls, _ in experiment.callbacks:
        name = f"{getattr(cls, '__module__', '')}.{getattr(cls, '__qualname__', cls)}"
        raise ConfigError(f"callback {short(name)} cannot be honoured by the distributed runner: the controller "
                          "runs no SB3 learn() loop to call it; remove it, or train with sb3-lapg train")
    return scales


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


#: upper bounds of the torchrun flags: generous for real use, far below what overflows a timer or exhausts a machine
RUN_OPTION_BOUNDS: dict[str, float] = {"learner_timeout_s": 7 * 86400.0, "controller_timeout_s": 7 * 86400.0,
                                      "link_latency_ms": 60_000.0, "link_bandwidth_mbps": 1e6,
                                      "checkpoint_every": 10**9, "torch_threads": 1024, "verbose": 2}


def _check_run_options(options: dict[str, Any]) -> None:
    positive = ("learner_timeout_s", "controller_timeout_s")
    non_negative = ("link_latency_ms", "link_bandwidth_mbps")
    for key in (*positive, *non_negative):
        value = options.get(key)
        top = RUN_OPTION_BOUNDS[key]
        if key in options and (isinstance(value, bool) or not isinstance(value, (int, float))
                               or not math.isfinite(value) or value < 0 or (key in positive and value == 0)
                               or value > top):
            bound = "> 0" if key in positive else ">= 0"
            raise ConfigError(f"--{key.replace('_', '-')} {short(value)} is invalid: it must be a number {bound} "
                              f"and <= {top:g}")
    names = {"checkpoint_every": "--checkpoint-freq", "torch_threads": "--torch-threads"}
    for key, flag in names.items():
        if key in options and (not _is_int(options[key]) or not 1 <= options[key] <= RUN_OPTION_BOUNDS[key]):
            raise ConfigError(f"{flag} {short(options[key])} is invalid: it must be an integer in "
                              f"[1, {RUN_OPTION_BOUNDS[key]}]")
    if "verbose" in options and (not _is_int(options["verbose"]) or not 0 <= options["verbose"] <= 2):
        raise ConfigError(f"--verbose {short(options['verbose'])} is invalid: it must be 0, 1 or 2")
    if not isinstance(options.get("trust_file", False), bool):
        raise ConfigError(f"trust_file={short(options['trust_file'])} is invalid: it must be True or False")

"""Run RL Baselines3 Zoo's own scripts with ``lapg`` and ``distpg`` registered, on checked arguments.

``python -m sb3_lapg.zoo {train,optimize,enjoy,record_video} --algo lapg --env <entry> [rl_zoo3 flags]``

* ``lapg``/``distpg`` are added to ``rl_zoo3.utils.ALGOS`` (the table ``train``, ``enjoy`` and ``record_video``
  read) and their Optuna samplers to RL Zoo's sampler table (:mod:`sb3_lapg.zoo.hyperparams`); ``optimize`` is
  ``train -optimize``;
* the command line is parsed once, by RL Zoo's own parser (:mod:`sb3_lapg.zoo.parsing`), so every spelling RL Zoo
  accepts (``-c``, ``--conf``, ``--env-kw=...``) reaches the checks below; RL Zoo then runs on that parse;
* ``--gym-packages`` are imported first, as RL Zoo does, so that the envs they register are known to the checks;
* without ``-conf``, lapg/distpg use the YAML file shipped in the package
  (:func:`sb3_lapg.resources.packaged_config`); other algorithms use RL Zoo's own ``hyperparams/<algo>.yml``
  (part of the installed rl_zoo3, not checked);
* the entry RL Zoo will use (``--env``'s, else ``atari`` for an Atari env, else ``default``) is checked for every
  algorithm (:mod:`sb3_lapg.zoo.arguments`), and for lapg/distpg as ``sb3-lapg train`` checks it
  (:func:`sb3_lapg.config.build_experiment`); ``-conf`` may be YAML, a ``.py`` file or a module
  (:mod:`sb3_lapg.zoo.configs`);
* RL Zoo looks its entries up by Gymnasium id. When ``--env`` names an entry keyed by an experiment name (with
  ``env_id:``), a one-entry copy keyed by that id is written to ``<log folder>/<algo>/zoo_configs/<entry>.yml``
  (``env_id`` removed; a Python config's entry is handed over in memory) and RL Zoo runs with ``--env <id>``.
  ``enjoy``/``record_video`` map an experiment name to its ``env_id`` the same way;
* RL Zoo hands its evaluation env only the command line's ``--env-kwargs``; the entry's ``env_kwargs`` are given to
  it as ``--eval-env-kwargs`` unless one of those flags is given;
* errors are one line; the exit status is RL Zoo's for what RL Zoo also stops on, 2 for the shim's refusals
  (:mod:`sb3_lapg.zoo.errors`);
* frequencies and budgets count whole iterations (:mod:`sb3_lapg.zoo.experiment`).

The saved model (``<log folder>/<algo>/<env id>_<run>/<env id>.zip``) loads with ``LAPG.load`` / ``DistPG.load``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import difflib
import importlib
import os
import runpy
import sys
from collections.abc import Iterator, Sequence
from typing import Any

import gymnasium as gym
import yaml

from sb3_lapg.config import ALGOS, ConfigError, ConfigFile, build_experiment
from sb3_lapg.fileio import atomic_write
from sb3_lapg.resources import packaged_config
from sb3_lapg.validation import short
from sb3_lapg.zoo.arguments import (
    check_entry,
    check_import_paths,
    hyperparam_overrides,
    literal_pairs,
    pair_values,
)
from sb3_lapg.zoo.configs import hand_over_module, is_python, read_zoo_config
from sb3_lapg.zoo.errors import EXIT_USAGE, ZooError, exit_status, one_line
from sb3_lapg.zoo.parsing import COMMANDS, ZooParser, handing_over, pair_flags, parse, patched


def register_algos() -> None:
    """Add ``lapg`` and ``distpg`` to ``rl_zoo3.utils.ALGOS`` and their samplers to RL Zoo's tables (idempotent)."""
    from rl_zoo3 import utils

    from sb3_lapg.zoo.hyperparams import register_samplers

    utils.ALGOS.update(ALGOS)
    register_samplers()


def check_pair_flags(parser: ZooParser, args: argparse.Namespace) -> dict[str, list[str] | None]:
    """Check the raw ``key:value`` items of every ``StoreDict`` flag and store them in ``args`` as RL Zoo's dicts;
    returns the raw items by ``dest`` (``-params`` is also checked against the entry, as text)."""
    raw = {}
    for dest, flag in pair_flags(parser).items():
        raw[dest] = getattr(args, dest)
        setattr(args, dest, pair_values(flag, raw[dest]))
    return raw


def import_gym_packages(modules: Sequence[str]) -> None:
    """Import the ``--gym-packages`` modules, as RL Zoo does first, so that the envs they register are known."""
    for name in modules:
        try:
            importlib.import_module(name)
        except Exception as error:  # a module the user named: one line, as for any user mistake
            raise ZooError(f"--gym-packages {short(name)} cannot be imported: {type(error).__name__}: "
                           f"{one_line(str(error))}") from None


def check_registered(env_id: Any, where: str = "--env") -> str:
    """``env_id`` if Gymnasium knows it, else RL Zoo's error (with its closest-match hint), exit status 1."""
    if not isinstance(env_id, str):
        raise ConfigError(f"{where}: env_id {short(env_id)} must be a string")
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f"you maybe meant {close[0]}?" if close else "no close match found"
        raise ZooError(f"{where}: {short(env_id)} not found in gym registry, {hint} (--gym-packages imports the "
                       "module that registers it)")
    return env_id


def entry_name(config: ConfigFile, env: str, gym_id: str, algo: str) -> str:
    """The entry RL Zoo reads for ``--env env``: its own, else ``atari`` for an Atari env, else ``default``."""
    from rl_zoo3.exp_manager import ExperimentManager

    if env in config.data:
        return env
    if ExperimentManager.is_atari(gym_id) and "atari" in config.data:
        return "atari"
    if "default" in config.data:
        return "default"
    raise ZooError(f"{config.path}: hyperparameters not found for {algo}-{env}: no entry {env!r} and no 'default' "
                   f"(entries: {one_line(', '.join(sorted(config.data)))})")


def check_overrides(overrides: dict[str, Any]) -> None:
    """For algorithms other than lapg/distpg: the ``-params`` values that RL Zoo would evaluate or import, checked as
    an entry's are (lapg/distpg check them with the entry, :func:`sb3_lapg.config.build_experiment`)."""
    check_entry(overrides, "-params")
    check_import_paths(overrides, "-params")


def check_zoo_entry(config: ConfigFile, name: str, env: str, algo: str, overrides: dict[str, Any]) -> None:
    """Check entry ``name`` (used for ``--env env``): what RL Zoo evaluates, for every algorithm; for lapg/distpg the
    whole entry with the ``-params`` overrides, as ``sb3-lapg train`` checks it (an ``atari``/``default`` entry as
    if it were keyed by ``env``); for other algorithms the dotted paths RL Zoo imports."""
    entry = config.data[name]
    check_entry(entry, config.where(name))
    if algo not in ALGOS:
        check_import_paths(entry, config.where(name))
        check_overrides(overrides)
        return
    view = config
    if name != env:
        view = dataclasses.replace(config, data={env: entry}, lines={env: config.lines.get(name, (0, {}))})
    build_experiment(view, env, algo, overrides)


def _write_copy(args: argparse.Namespace, conf: str, entry: str, env_id: str, data: dict[str, Any]) -> str:
    out_dir = os.path.join(args.log_folder, args.algo, "zoo_configs")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, entry.replace("/", "_") + ".yml")
    text = f"# entry {entry!r} of {conf}, keyed by its env_id for RL Zoo\n"
    text += yaml.safe_dump({env_id: data}, sort_keys=False)
    atomic_write(path, lambda file: file.write(text.encode("utf-8")))
    return path


def prepare_train(parser: ZooParser, args: argparse.Namespace, optimize: bool = False
                  ) -> argparse.Namespace:
    """``args`` (parsed by RL Zoo's ``train`` parser) checked and made ready for RL Zoo: the ``key:value`` flags as
    dicts, the packaged ``-conf`` for lapg/distpg, the entry checked, an experiment-named ``--env`` turned into
    its ``env_id`` with a one-entry config. ``ConfigError`` (a :class:`~sb3_lapg.zoo.errors.ZooError` where RL
    Zoo would fail too) for what is refused."""
    raw = check_pair_flags(parser, args)
    if optimize:
        args.optimize_hyperparameters = True
    import_gym_packages(args.gym_packages)
    conf = args.conf_file
    if conf is None and args.algo in ALGOS:
        conf = packaged_config(args.algo)
    config = read_zoo_config(conf) if conf is not None else None
    env = args.env
    named = config is not None and isinstance(config.data.get(env), dict) and "env_id" in config.data[env]
    gym_id = check_registered(config.data[env]["env_id"], config.where(env, "env_id")) if named else (
        check_registered(env))
    overrides = hyperparam_overrides(raw.get("hyperparams"))
    if config is None:  # RL Zoo's own hyperparams/<algo>.yml (part of the installed rl_zoo3); -params still checked
        check_overrides(overrides)
        return args
    name = entry_name(config, env, gym_id, args.algo)
    check_zoo_entry(config, name, env, args.algo, overrides)
    entry = dict(config.data[name])
    if entry.get("env_kwargs") and args.env_kwargs is None and args.eval_env_kwargs is None:
        # RL Zoo gives its evaluation env only the command line's env kwargs, not the entry's
        literal_pairs(entry["env_kwargs"], f"{config.where(name)}: env_kwargs")
        args.eval_env_kwargs = dict(entry["env_kwargs"])
    if named:
        entry.pop("env_id")
    if is_python(conf):  # RL Zoo gets the checked entry itself, keyed as it looks it up
        args.conf_file = hand_over_module(conf, {gym_id if named else name: entry})
    elif named:
        args.conf_file = _write_copy(args, conf, env, gym_id, entry)
    else:
        args.conf_file = conf
    args.env = gym_id
    return args


def prepare_enjoy(parser: ZooParser, args: argparse.Namespace) -> argparse.Namespace:
    """``args`` (parsed by RL Zoo's ``enjoy``/``record_video`` parser and the shim's ``-conf``) checked: the
    ``key:value`` flags as dicts, and an experiment-named ``--env`` turned into its ``env_id`` (looked up in
    ``-conf``, or in the packaged file for lapg/distpg); ``-conf`` is removed (RL Zoo's enjoy has none)."""
    check_pair_flags(parser, args)
    import_gym_packages(args.gym_packages if hasattr(args, "gym_packages") else [])
    conf = args.conf_file
    del args.conf_file
    if conf is None and args.algo in ALGOS:
        conf = packaged_config(args.algo)
    if conf is None:
        return args
    config = read_zoo_config(conf)
    data = config.data.get(str(args.env))
    if not isinstance(data, dict):
        return args
    if data.get("policy") == "MultiAgentPolicy":
        raise ConfigError(f"--env {args.env}: RL Zoo's enjoy/record_video assume one sub-env per env copy, while a "
                          "multi-agent run has one per agent; evaluate it with evaluate_policy (docs/zoo.md)")
    if "env_id" in data:
        env_type = type(args.env)  # RL Zoo's --env type (huggingface_sb3's EnvironmentName)
        args.env = env_type(check_registered(data["env_id"], config.where(str(args.env), "env_id")))
    return args


@contextlib.contextmanager
def _argv(argv: list[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = argv
    try:
        yield
    finally:
        sys.argv = saved


def run(command: str, argv: Sequence[str]) -> int:
    """Run RL Zoo's ``command`` (one of :data:`~sb3_lapg.zoo.parsing.COMMANDS`) with ``argv``; returns the exit
    status (RL Zoo's exceptions during the run itself propagate)."""
    try:
        import rl_zoo3.train as zoo_train
    except ImportError:
        print("sb3_lapg.zoo: error: RL Zoo is not installed: pip install 'sb3-lapg[zoo]' (or rl_zoo3)", file=sys.stderr)
        return EXIT_USAGE
    from sb3_lapg.zoo.experiment import LAPGExperimentManager

    register_algos()
    try:
        parser, args = parse(command, argv)
    except SystemExit as stop:  # argparse: -h (0) or a usage error (2, message printed), as RL Zoo
        return stop.code if isinstance(stop.code, int) else (0 if stop.code is None else EXIT_USAGE)
    try:
        if command in ("train", "optimize"):
            args = prepare_train(parser, args, optimize=command == "optimize")
        else:
            args = prepare_enjoy(parser, args)
    except ConfigError as error:
        print(f"sb3_lapg.zoo: error: {' '.join(str(error).split())}", file=sys.stderr)
        return exit_status(error)
    with handing_over(args), _argv([f"rl_zoo3.{command}", *argv]):
        if command in ("train", "optimize"):
            with patched(zoo_train, "ExperimentManager", LAPGExperimentManager):
                zoo_train.train()
        elif command == "enjoy":
            from rl_zoo3.enjoy import enjoy

            enjoy()
        else:  # record_video's code runs under `if __name__ == "__main__"`
            runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_lapg.zoo.train [rl_zoo3 train flags]``; returns the exit status."""
    return run("train", sys.argv[1:] if argv is None else argv)


__all__ = ["COMMANDS", "check_registered", "entry_name", "import_gym_packages", "main", "prepare_enjoy",
           "prepare_train", "register_algos", "run"]


if __name__ == "__main__":
    sys.exit(main())

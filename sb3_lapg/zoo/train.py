"""Run RL Baselines3 Zoo's own ``train()`` with ``lapg`` and ``distpg`` in its algorithm table.

``python -m sb3_lapg.zoo train --algo lapg --env <entry> -conf zoo_configs/lapg.yml [any rl_zoo3 train flag]``

* ``rl_zoo3.utils.ALGOS`` is a plain dict read when ``train()`` builds its parser, so ``lapg``/``distpg`` are added
  before the call;
* RL Zoo looks its YAML entries up by Gymnasium id. When ``--env`` names an entry keyed by an experiment name (with
  ``env_id:``), a one-entry copy keyed by that id is written to ``<log folder>/<algo>/zoo_configs/<entry>.yml``
  (``env_id`` removed) and RL Zoo is called with ``--env <id> -conf <copy>``; entries keyed by a Gymnasium id are
  passed through unchanged;
* RL Zoo hands its evaluation env only the command line's ``--env-kwargs``; the entry's ``env_kwargs`` are added
  as ``--eval-env-kwargs`` unless that flag is given;
* RL Zoo ``eval``-s ``policy_kwargs`` strings (and ``-params``/``--env-kwargs`` values) itself; :mod:`sb3_lapg.config`
  never does.

The saved model (``<log folder>/<algo>/<env id>_<run>/<env id>.zip``) loads with ``LAPG.load`` / ``DistPG.load``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

import yaml

from sb3_lapg.config import ALGOS, ConfigError, read_config_file

EXIT_USAGE = 2


def register_algos() -> None:
    """Add ``lapg`` and ``distpg`` to ``rl_zoo3.utils.ALGOS`` (idempotent)."""
    from rl_zoo3 import utils

    utils.ALGOS.update(ALGOS)


def _flag_value(argv: list[str], *names: str) -> tuple[int, str] | None:
    for i, arg in enumerate(argv):
        for name in names:
            if arg == name and i + 1 < len(argv):
                return i + 1, argv[i + 1]
            if arg.startswith(name + "="):
                return i, arg.split("=", 1)[1]
    return None


def _set_flag(argv: list[str], position: tuple[int, str], names: Sequence[str], value: str) -> None:
    index, _ = position
    if argv[index].startswith(tuple(n + "=" for n in names)):
        argv[index] = argv[index].split("=", 1)[0] + "=" + value
    else:
        argv[index] = value


def translate_argv(argv: Sequence[str]) -> list[str]:
    """RL Zoo's arguments for ``argv``: an experiment-named ``--env`` becomes its ``env_id`` and a one-entry copy."""
    argv = list(argv)
    env_flag, conf_flag = ("--env",), ("-conf", "--conf-file")
    env, conf = _flag_value(argv, *env_flag), _flag_value(argv, *conf_flag)
    if env is None or conf is None:
        return argv
    config = read_config_file(conf[1])
    entry = env[1]
    if entry not in config.data:
        return argv
    data = dict(config.data[entry])
    if data.get("env_kwargs") and _flag_value(argv, "--eval-env-kwargs") is None and "--eval-env-kwargs" not in argv:
        # RL Zoo gives its evaluation env only the command line's env kwargs, not the entry's
        argv += ["--eval-env-kwargs", *(f"{k}:{v!r}" for k, v in data["env_kwargs"].items())]
    if "env_id" not in data:
        return argv
    env_id = data.pop("env_id")
    algo = _flag_value(argv, "--algo")
    folder = _flag_value(argv, "-f", "--log-folder")
    out_dir = os.path.join(folder[1] if folder else "logs", algo[1] if algo else "ppo", "zoo_configs")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, entry.replace("/", "_") + ".yml")
    with open(path, "w") as file:
        file.write(f"# entry {entry!r} of {conf[1]}, keyed by its env_id for RL Zoo\n")
        yaml.safe_dump({env_id: data}, file, sort_keys=False)
    _set_flag(argv, env, env_flag, env_id)
    _set_flag(argv, conf, conf_flag, path)
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_lapg.zoo.train [rl_zoo3 train flags]``; returns the exit status."""
    try:
        import rl_zoo3.train as zoo_train
    except ImportError:
        print("sb3_lapg.zoo: error: RL Zoo is not installed: pip install 'sb3-lapg[zoo]' (or rl_zoo3)", file=sys.stderr)
        return EXIT_USAGE
    register_algos()
    try:
        args = translate_argv(sys.argv[1:] if argv is None else argv)
    except ConfigError as error:
        print(f"sb3_lapg.zoo: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    saved = sys.argv
    sys.argv = ["rl_zoo3.train", *args]
    try:
        zoo_train.train()
    finally:
        sys.argv = saved
    return 0


if __name__ == "__main__":
    sys.exit(main())

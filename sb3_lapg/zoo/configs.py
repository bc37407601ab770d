"""The config files RL Zoo reads (``-conf``), read once by the shim so that their entry can be checked.

RL Zoo chooses by the name (``rl_zoo3.exp_manager.ExperimentManager.read_hyperparameters``): a name ending in
``.yml``/``.yaml`` is a YAML file, one ending in ``.py`` a Python file it executes, anything else a module it
imports; a Python config defines a dict ``hyperparams``. The shim does the same:

* YAML through :func:`sb3_lapg.config.read_config_file` (safe loader, no aliases, lines kept for the messages);
* Python through the import system (a file as a fresh module, a module path with :func:`importlib.import_module`).
  A Python config is code that the user chose to run, as with RL Zoo; only its ``hyperparams`` values are
  checked, by the same validator as YAML. RL Zoo is then handed the checked entry (:func:`hand_over_module`), so
  the file does not run a second time and RL Zoo cannot read other values than those checked.

Errors are :class:`~sb3_lapg.zoo.errors.ZooError` (exit status 1, as RL Zoo's own failure to read the file).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
import traceback
import types
from typing import Any

from sb3_lapg.config import ConfigError, ConfigFile, read_config_file
from sb3_lapg.validation import short
from sb3_lapg.zoo.errors import ZooError, one_line

YAML_SUFFIXES = (".yml", ".yaml")
#: the suffix of the module name under which a checked Python entry is handed to RL Zoo
HANDED_OVER = " (checked by sb3_lapg.zoo)"


@dataclasses.dataclass
class PythonConfig(ConfigFile):
    """The ``hyperparams`` of a Python config (no lines: messages name the entry and key instead)."""

    def where(self, entry: str, key: str | None = None) -> str:
        return f"{self.path} [{entry!r}]" if key is None else f"{self.path} [{entry!r}][{key!r}]"


def is_python(conf: str) -> bool:
    """Whether RL Zoo reads ``conf`` as Python (a ``.py`` file or a module path), as its suffix test does."""
    return not conf.endswith(YAML_SUFFIXES)


def _python_error(conf: str, error: BaseException) -> ZooError:
    frames = traceback.extract_tb(error.__traceback__)
    at = f"{frames[-1].filename}:{frames[-1].lineno}: " if frames else ""
    return ZooError(f"config {conf!r} could not be loaded: {at}{type(error).__name__}: {one_line(str(error))}")


def _load_python(conf: str) -> Any:
    """The ``hyperparams`` of the Python config ``conf``: its module's attribute, the module run once."""
    try:
        if conf.endswith(".py"):
            if not os.path.isfile(conf):
                raise ZooError(f"config file '{conf}' cannot be read: no such file")
            spec = importlib.util.spec_from_file_location(f"sb3_lapg_zoo_config_{abs(hash(conf))}", conf)
            assert spec is not None and spec.loader is not None  # a path ending in .py always has a loader
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(conf)
    except ZooError:
        raise
    except ModuleNotFoundError as error:
        if error.name is not None and conf.startswith(error.name):
            raise ZooError(f"config {conf!r} cannot be read: it is not a .yml/.yaml/.py file, and there is no "
                           f"module {error.name!r}") from None
        raise _python_error(conf, error) from None
    except Exception as error:  # the user's code failed: say where, in one line
        raise _python_error(conf, error) from None
    if not hasattr(module, "hyperparams"):
        raise ZooError(f"config {conf!r} defines no 'hyperparams' (a dict of entries, as RL Zoo expects)")
    return module.hyperparams


def read_zoo_config(conf: str) -> ConfigFile:
    """``conf`` (a ``-conf`` value) read as RL Zoo reads it: YAML, a Python file or a Python module."""
    if not is_python(conf):
        try:
            return read_config_file(conf)
        except ConfigError as error:
            raise ZooError(str(error)) from None
    data = _load_python(conf)
    if not isinstance(data, dict):
        raise ZooError(f"config {conf!r}: hyperparams must be a dict of entries; got {type(data).__name__}")
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ZooError(f"config {conf!r}: entry {short(name)} must be a dict of hyper-parameters")
    return PythonConfig(conf, {str(k): v for k, v in data.items()}, {})


def hand_over_module(conf: str, hyperparams: dict[str, Any]) -> str:
    """Register ``hyperparams`` (checked) as a module for RL Zoo's ``importlib.import_module(conf)``; returns the
    module name: ``conf`` and :data:`HANDED_OVER`, which is what RL Zoo's "Loading hyperparameters from" shows."""
    name = conf + HANDED_OVER
    module = types.ModuleType(name, f"the checked entry of {conf}, for RL Zoo")
    module.hyperparams = hyperparams  # type: ignore[attr-defined]
    sys.modules[name] = module
    return name


__all__ = ["HANDED_OVER", "PythonConfig", "hand_over_module", "is_python", "read_zoo_config"]

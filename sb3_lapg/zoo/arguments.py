"""What the RL Zoo shim hands to RL Zoo, checked so that nothing RL Zoo ``eval``-s can run code.

RL Zoo ``eval``-s the values of its ``key:value`` flags (``--env-kwargs``, ``--eval-env-kwargs``, ``-params``) and
the strings of some YAML keys (``policy_kwargs``, ``normalize``, ...). The shim therefore forwards only:

* ``key:value`` pairs whose key is a Python identifier and whose value is a literal: ``None``, a bool, an int, a
  finite float, a string, or a list, tuple or dict of those (:func:`literal_pairs`, :func:`check_pairs`);
* ``policy_kwargs`` strings in :func:`sb3_lapg.config.parse_policy_kwargs`'s safe subset (``dict(...)``, literals,
  ``nn.<Activation>``, ``th.optim.<Optimizer>``), and no string at all under the other keys RL Zoo evaluates;
* for algorithms other than lapg/distpg (whose entries :func:`sb3_lapg.config.build_experiment` checks whole),
  dotted paths that RL Zoo imports and calls (``policy``, ``env_wrapper``, ``vec_env_wrapper``, ``callback``) only
  when they name a class of the right kind in RL Zoo, SB3, SB3-Contrib, Gymnasium's wrappers or sb3_lapg
  (:func:`check_import_paths`).

Anything else is refused with a :class:`~sb3_lapg.config.ConfigError` that names the flag or key.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence
from typing import Any

from sb3_lapg.config import IMPORT_KINDS, IMPORT_PREFIXES, ConfigError, import_dotted, parse_policy_kwargs
from sb3_lapg.validation import short

#: the spellings of RL Zoo's ``-params`` (whose ``policy_kwargs`` value is checked as the YAML key is)
HYPERPARAM_FLAGS = ("-params", "--hyperparams")
#: YAML keys whose string values RL Zoo ``eval``-s (``policy_kwargs`` is parsed by our safe subset instead)
EVALUATED_KEYS = ("normalize", "monitor_kwargs", "replay_buffer_class", "replay_buffer_kwargs")
#: packages whose classes an entry for another algorithm (ppo, sac, ...) may name by dotted path: those of
#: ``sb3-lapg train`` and the rest of RL Zoo, SB3 and SB3-Contrib, whose own YAML files name classes there
PLAIN_IMPORT_PREFIXES = (*IMPORT_PREFIXES, "rl_zoo3.", "stable_baselines3.", "sb3_contrib.")
#: the entry keys whose dotted paths RL Zoo imports and calls, with what each must name a subclass of
PLAIN_IMPORT_KEYS = ("policy", *IMPORT_KINDS)
#: deepest nesting of lists/dicts accepted in a forwarded value
MAX_DEPTH = 16


def check_literal(value: Any, where: str, depth: int = 0) -> Any:
    """Return ``value`` if ``repr(value)`` evaluates back to it without running code, else raise ``ConfigError``.

    :param value: ``None``, bool, int, finite float, str, or a list/tuple/dict of those (keys: str, int, bool).
    :param where: what to name in the error (e.g. ``"env_kwargs['N']"``).
    """
    if depth > MAX_DEPTH:
        raise ConfigError(f"{where} is nested deeper than {MAX_DEPTH} levels")
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):  # repr(nan) is not an expression
            raise ConfigError(f"{where}={short(value)} is refused: only finite numbers are forwarded to RL Zoo")
        return value
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            check_literal(item, f"{where}[{i}]", depth + 1)
        return value
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, (str, int)):
                raise ConfigError(f"{where} has the key {short(key)}: only string and integer keys are forwarded")
            check_literal(item, f"{where}[{key!r}]", depth + 1)
        return value
    raise ConfigError(f"{where}={short(value)} is refused: RL Zoo evaluates forwarded values, so only None, "
                      "bools, numbers, strings and lists/dicts of those are forwarded")


def check_key(key: Any, where: str) -> str:
    """Return ``key`` if it is a Python identifier (RL Zoo splits ``key:value`` at the first ``:``)."""
    if not isinstance(key, str) or not key.isidentifier():
        raise ConfigError(f"{where} key {short(key)} is refused: keys forwarded to RL Zoo must be Python "
                          "identifiers")
    return key


def literal_pairs(kwargs: Mapping[Any, Any], where: str) -> list[str]:
    """``kwargs`` as RL Zoo ``key:repr(value)`` items, after :func:`check_key` and :func:`check_literal`."""
    if not isinstance(kwargs, Mapping):
        raise ConfigError(f"{where} must be a mapping; got {short(kwargs)}")
    return [f"{check_key(key, where)}:{check_literal(value, f'{where}[{key!r}]')!r}" for key, value in kwargs.items()]


def check_pairs(flag: str, items: Sequence[str]) -> None:
    """Check the ``key:value`` items typed after ``flag``: identifier keys, values that are Python literals
    (``ast.literal_eval``), except ``-params policy_kwargs:...`` which must be in the safe subset."""
    for item in items:
        key, sep, text = item.partition(":")
        if not sep:
            raise ConfigError(f"{flag} {short(item)} is invalid: expected KEY:VALUE")
        check_key(key, flag)
        if flag in HYPERPARAM_FLAGS and key == "policy_kwargs":
            parse_policy_kwargs(text)
            continue
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            raise ConfigError(f"{flag} {key}:{short(text)} is refused: RL Zoo evaluates the value, so it must be a "
                              "Python literal (a number, a quoted string, True/False/None, a list or dict of those)"
                              ) from None
        check_literal(value, f"{flag} {key}")


def pair_values(flag: str, items: Sequence[str] | None) -> dict[str, Any] | None:
    """The ``key:value`` items typed after ``flag`` (raw, as :class:`~sb3_lapg.zoo.parsing.RawPairs` keeps them)
    checked by :func:`check_pairs`, as the dict RL Zoo's ``StoreDict`` would make of them, without ``eval``:
    literals by :func:`ast.literal_eval`, ``-params policy_kwargs`` by :func:`~sb3_lapg.config.parse_policy_kwargs`.
    ``None`` when the flag is not given (RL Zoo tells the two apart)."""
    if items is None:
        return None
    check_pairs(flag, items)
    values: dict[str, Any] = {}
    for item in items:
        key, _, text = item.partition(":")
        values[key] = parse_policy_kwargs(text) if key == "policy_kwargs" and flag in HYPERPARAM_FLAGS else (
            ast.literal_eval(text.strip()))
    return values


def hyperparam_overrides(items: Sequence[str] | None) -> dict[str, Any]:
    """The ``-params`` items (already checked) for :func:`sb3_lapg.config.build_experiment`: literals, and
    ``policy_kwargs`` kept as text (which it parses and checks against the policy)."""
    overrides: dict[str, Any] = {}
    for item in items or ():
        key, _, text = item.partition(":")
        overrides[key] = text if key == "policy_kwargs" else ast.literal_eval(text.strip())
    return overrides


def check_entry(entry: Mapping[str, Any], where: str) -> None:
    """Check a YAML entry before RL Zoo reads it: env kwargs, ``policy_kwargs`` and the keys RL Zoo evaluates."""
    if "env_kwargs" in entry and entry["env_kwargs"] is not None:
        literal_pairs(entry["env_kwargs"], f"{where}: env_kwargs")
    policy_kwargs = entry.get("policy_kwargs")
    if isinstance(policy_kwargs, str):
        try:
            parse_policy_kwargs(policy_kwargs)
        except ConfigError as error:
            raise ConfigError(f"{where}: {error}") from None
    for key in EVALUATED_KEYS:
        if isinstance(entry.get(key), str):
            raise ConfigError(f"{where}: {key} {short(entry[key])} is refused: RL Zoo would evaluate this string; "
                              "give a mapping instead")


def _import_base(key: str) -> type:
    if key == "policy":
        from stable_baselines3.common.policies import BasePolicy

        return BasePolicy
    return IMPORT_KINDS[key]


def check_import_path(path: Any, key: str, where: str) -> None:
    """For an algorithm other than lapg/distpg, whose entry RL Zoo alone reads: ``path`` (under ``key``) must be a
    dotted path of public names under :data:`PLAIN_IMPORT_PREFIXES` that names a subclass of what ``key`` takes
    (RL Zoo imports it and calls it with the entry's keyword arguments)."""
    base = _import_base(key)
    target = import_dotted(path, key, where, PLAIN_IMPORT_PREFIXES, base)
    if not (isinstance(target, type) and issubclass(target, base)):
        raise ConfigError(f"{where}: {key} {short(path)} is refused: it is not a subclass of "
                          f"{base.__module__}.{base.__qualname__}")


def check_import_paths(entry: Mapping[str, Any], where: str) -> None:
    """:func:`check_import_path` on every dotted path of ``entry`` that RL Zoo imports (:data:`PLAIN_IMPORT_KEYS`,
    in RL Zoo's forms: a path, ``{path: kwargs}``, or a list of those); a ``policy`` without a dot is an alias."""
    for key in PLAIN_IMPORT_KEYS:
        value = entry.get(key)
        if value is None or (key == "policy" and isinstance(value, str) and "." not in value):
            continue
        for item in value if isinstance(value, list) else [value]:
            if isinstance(item, dict):
                if len(item) != 1:
                    raise ConfigError(f"{where}: a {key} with arguments is one {{path: {{kwargs}}}} mapping; got "
                                      f"{short(item)}")
                item = next(iter(item))
            check_import_path(item, key, where)


__all__ = ["PLAIN_IMPORT_PREFIXES", "check_entry", "check_import_path", "check_import_paths", "check_key",
           "check_literal", "check_pairs", "hyperparam_overrides", "literal_pairs", "pair_values"]

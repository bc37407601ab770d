"""RL Zoo's own argument parsers, used once: the shim checks what they parse, and RL Zoo runs on that result.

RL Zoo builds its parser inside ``train()``, ``enjoy()`` and ``record_video``'s ``__main__`` block, so the parser
is taken from there (:func:`zoo_parser`: ``parse_args`` is stopped at its first call, before anything else runs).
Every spelling of a flag that RL Zoo accepts (``-c`` and ``--conf`` for ``-conf``/``--conf-file``, ``--env-kw=...``,
any unique prefix, as argparse's ``allow_abbrev`` allows) therefore reaches the shim's checks, and RL Zoo is then
handed the checked :class:`argparse.Namespace` itself (:func:`handing_over`) instead of parsing ``sys.argv``
again. Two changes to RL Zoo's parser:

* its ``StoreDict`` flags (``--env-kwargs``, ``--eval-env-kwargs``, ``-params``) ``eval`` their values while
  parsing; here they keep the raw ``key:value`` items (:class:`RawPairs`), which the shim checks and converts;
* ``enjoy`` and ``record_video`` get the shim's ``-conf``/``--conf-file`` (experiment names, see docs/zoo.md).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import runpy
from collections.abc import Iterator, Sequence
from typing import Any

#: the RL Zoo entry point that builds each command's parser
COMMANDS = ("train", "optimize", "enjoy", "record_video")


@contextlib.contextmanager
def patched(owner: Any, name: str, value: Any) -> Iterator[None]:
    """Set ``owner.name`` to ``value`` for the duration of the block."""
    saved = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, saved)


class _Captured(Exception):  # noqa: N818 (a signal, not an error)
    """Raised by the stand-in ``parse_args`` to carry RL Zoo's parser out of the function that built it."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__("RL Zoo's parser")
        self.parser = parser


class RawPairs(argparse.Action):
    """In place of RL Zoo's ``StoreDict``: keep the ``key:value`` items as typed (``StoreDict`` evaluates them)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        setattr(namespace, self.dest, list(values))


def _build(command: str) -> None:
    """Run RL Zoo's ``command`` up to its ``parse_args`` call (stopped there by :func:`zoo_parser`)."""
    if command in ("train", "optimize"):
        from rl_zoo3.train import train

        train()
    elif command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        enjoy()
    else:  # record_video's code runs under `if __name__ == "__main__"`
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


@dataclasses.dataclass
class ZooParser:
    """RL Zoo's parser of a command and its actions (what its ``add_argument`` calls returned: argparse keeps no
    public list of them)."""

    parser: argparse.ArgumentParser
    actions: list[argparse.Action]

    def parse_args(self, argv: Sequence[str]) -> argparse.Namespace:
        return self.parser.parse_args(list(argv))


def zoo_parser(command: str) -> ZooParser:
    """RL Zoo's parser of ``command`` (one of :data:`COMMANDS`), with :class:`RawPairs` for its ``StoreDict``
    flags, the shim's ``-conf`` added to ``enjoy``/``record_video``, and the shim's program name."""
    from rl_zoo3.utils import StoreDict

    actions: list[argparse.Action] = []
    add_argument = argparse.ArgumentParser.add_argument

    def record(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> argparse.Action:
        action = add_argument(self, *args, **kwargs)
        actions.append(action)
        return action

    def capture(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        raise _Captured(self)

    try:
        with patched(argparse.ArgumentParser, "parse_args", capture), \
                patched(argparse.ArgumentParser, "add_argument", record):
            _build(command)
    except _Captured as captured:
        parser = captured.parser
    else:  # an RL Zoo that no longer parses in this function: better to stop than to run unchecked
        raise RuntimeError(f"rl_zoo3's {command} did not build an argument parser; this rl_zoo3 is not supported")
    for action in actions:
        if isinstance(action, StoreDict):
            action.__class__ = RawPairs
    if command in ("enjoy", "record_video"):
        actions.append(parser.add_argument(
            "-conf", "--conf-file", type=str, default=None,
            help="sb3_lapg.zoo: YAML file or Python config whose entry maps an experiment name to its env_id "
            "(default: the packaged file for lapg/distpg)"))
    parser.prog = f"python -m sb3_lapg.zoo {command}"
    return ZooParser(parser, actions)


def pair_flags(parser: ZooParser) -> dict[str, str]:
    """``{dest: flag}`` of the parser's :class:`RawPairs` flags (``{"env_kwargs": "--env-kwargs", ...}``)."""
    return {action.dest: action.option_strings[0] for action in parser.actions if isinstance(action, RawPairs)}


def parse(command: str, argv: Sequence[str]) -> tuple[ZooParser, argparse.Namespace]:
    """``argv`` parsed by :func:`zoo_parser` exactly as RL Zoo parses it (argparse's errors exit with status 2)."""
    parser = zoo_parser(command)
    return parser, parser.parse_args(argv)


@contextlib.contextmanager
def handing_over(namespace: argparse.Namespace) -> Iterator[None]:
    """Within the block, the next ``parse_args`` call (RL Zoo's) returns ``namespace`` instead of parsing
    ``sys.argv``; later calls (a library parsing its own arguments) parse as usual."""
    original = argparse.ArgumentParser.parse_args

    def hand_over(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> argparse.Namespace:
        argparse.ArgumentParser.parse_args = original  # type: ignore[method-assign]
        return namespace

    with patched(argparse.ArgumentParser, "parse_args", hand_over):
        yield


__all__ = ["COMMANDS", "RawPairs", "ZooParser", "handing_over", "pair_flags", "parse", "patched", "zoo_parser"]

"""What the ported RL Zoo tests share: the command prefix (``python -m sb3_lapg.zoo`` in place of ``python
train.py``/``python enjoy.py``/``python -m rl_zoo3.record_video``), the algorithms, the data files, and the check
that a documented refusal is refused before the case is reported as skipped with its docs line.

RL Zoo's tests start a process per command. Here most commands run in this process through the function that
``python -m sb3_lapg.zoo`` calls (:func:`sb3_lapg.zoo.__main__.cli`), which spares the five seconds of imports a
process costs on a small machine; an exception is exit status 1, as in a process. The cases about the process
itself (``PYTHONPATH`` for ``--gym-packages``, exit statuses) start one (``process=True``).
"""

from __future__ import annotations

import contextlib
import io
import os
import shlex
import subprocess
import sys
import traceback

import pytest

pytest.importorskip("rl_zoo3")

#: RL Zoo's tests run over its algorithms; the port runs over these
ALGOS = ("lapg", "distpg")
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
DATA = os.path.join(HERE, "data")
#: the section of docs/zoo.md that every skip cites
DOCS = "docs/zoo.md, 'What RL Zoo does that the shim does not'"


def _assert_eq(left, right):
    assert left == right, f"{left} != {right}"


def command(verb: str, args: str) -> list[str]:
    """``python -m sb3_lapg.zoo <verb> <args>``; ``train.py`` of RL Zoo's tests is ``train``, and so on."""
    return [sys.executable, "-m", "sb3_lapg.zoo", verb, *shlex.split(args)]


def zoo(verb: str, args: str, env: dict[str, str] | None = None, process: bool = False) -> int:
    """The exit status of ``python -m sb3_lapg.zoo <verb> <args>`` run from the repository root (RL Zoo's tests
    run from theirs): in a fresh process if ``process`` (or ``env`` is given), else in this one."""
    if process or env is not None:
        return subprocess.call(command(verb, args), cwd=ROOT, env=env)
    from sb3_lapg.zoo.__main__ import cli

    with contextlib.chdir(ROOT) if hasattr(contextlib, "chdir") else _chdir(ROOT):
        try:
            return cli([verb, *shlex.split(args)])
        except SystemExit as stop:
            return stop.code if isinstance(stop.code, int) else int(stop.code is not None)
        except Exception:  # what the interpreter does with an uncaught exception
            traceback.print_exc()
            return 1


@contextlib.contextmanager
def _chdir(path: str):  # contextlib.chdir is Python 3.11+
    saved = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(saved)


def refused(verb: str, args: str, message: str, doc: str) -> None:
    """The documented refusal happens (exit status 2, ``message`` in the one-line error), then skip citing ``doc``."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = zoo(verb, args)
    _assert_eq(status, 2)
    assert message in err.getvalue(), err.getvalue()
    assert len(err.getvalue().strip().splitlines()) == 1, err.getvalue()
    pytest.skip(f"documented refusal (verified: exit 2, {message!r}): {DOCS}: {doc}")


def other_algorithms(doc: str) -> None:
    """A case about what only RL Zoo's other algorithms (or RL Zoo's own files) have."""
    pytest.skip(f"belongs to other algorithms or to RL Zoo alone: {DOCS}: {doc}")

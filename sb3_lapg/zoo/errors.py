"""Exit statuses of ``python -m sb3_lapg.zoo``: RL Zoo's for the errors RL Zoo itself stops on, 2 for the shim's own
refusals.

RL Zoo reports a usage mistake through argparse (exit status 2) and every other error as an uncaught exception
(exit status 1, with a traceback). The shim finds some of those errors before RL Zoo runs (the entry missing with
no ``default``, a config file that cannot be read, an unregistered env id, a ``--gym-packages`` module that cannot
be imported): it says them in one line and exits 1, as RL Zoo would. What only the shim refuses (strings RL Zoo
would evaluate, keys and values ``sb3-lapg train`` refuses) is a usage error of the shim: exit status 2.
"""

from __future__ import annotations

from sb3_lapg.config import ConfigError
from sb3_lapg.frontend import EXIT_ERROR, EXIT_USAGE  # argparse's status; what RL Zoo's uncaught exceptions exit with


class ZooError(ConfigError):
    """An error that RL Zoo itself would stop on (exit status :data:`EXIT_ERROR`), found before RL Zoo runs."""

    status = EXIT_ERROR


def one_line(text: str, limit: int = 200) -> str:
    """``text`` on one line, cut to ``limit`` characters (for messages quoting a user's file or exception)."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def exit_status(error: ConfigError) -> int:
    """:data:`EXIT_ERROR` for a :class:`ZooError`, :data:`EXIT_USAGE` for the shim's own refusals."""
    return getattr(error, "status", EXIT_USAGE)


__all__ = ["EXIT_ERROR", "EXIT_USAGE", "ZooError", "exit_status", "one_line"]

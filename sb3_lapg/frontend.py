"""What every command-line entry point shares (``sb3-lapg``, ``python -m sb3_lapg.torchrun``, ``python -m
sb3_lapg.zoo``, ``python -m sb3_lapg.demo``): the exit statuses and a parser whose mistakes are one line.

A user's mistake (a flag, a value, a config file) is a :class:`~sb3_lapg.config.ConfigError`, whatever front end
finds it; each prints it in one line on stderr, with no traceback, and exits :data:`EXIT_USAGE`.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

from sb3_lapg.config import ConfigError

#: an error the program itself stops on (as RL Zoo's uncaught exceptions exit)
EXIT_ERROR = 1
#: a usage mistake: argparse's status, and every front end's for what it refuses
EXIT_USAGE = 2
#: interrupted by the user (SIGINT); the run can be resumed
EXIT_INTERRUPTED = 130


class OneLineParser(argparse.ArgumentParser):
    """``argparse`` whose usage errors raise :class:`~sb3_lapg.config.ConfigError` (one line, no usage block), so
    that the entry point reports them as every other user mistake.

    :param prog_in_message: start the message with the (sub)command's ``prog``, which names the subcommand.
    """

    def __init__(self, *args, prog_in_message: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.prog_in_message = prog_in_message

    def error(self, message: str) -> NoReturn:
        raise ConfigError(f"{self.prog}: {message}" if self.prog_in_message else message)


__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_USAGE", "ConfigError", "OneLineParser"]

"""Crash-safe file writes: a checkpoint or model file is either the old one or the new one, never half of each."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from typing import IO, Any


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> str:
    """Call ``write(file)`` on a temporary file beside ``path``, fsync it, then ``os.replace`` it onto ``path``.

    :return: ``path`` as a string.
    """
    path = os.fspath(path)
    directory = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".partial", dir=directory)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable where the platform allows it
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    return path


def remove_stale_partials(directory: str | os.PathLike[str]) -> list[str]:
    """Remove the ``.<name>.<random>.partial`` files :func:`atomic_write` left in ``directory`` when its process was
    killed mid-write (an exception removes its own). Only call it while holding the directory's run lock: then no
    live writer owns one. Returns the names removed."""
    removed = []
    with contextlib.suppress(FileNotFoundError):
        for name in os.listdir(directory):
            if name.startswith(".") and name.endswith(".partial"):
                with contextlib.suppress(FileNotFoundError, IsADirectoryError, PermissionError):
                    os.unlink(os.path.join(directory, name))
                    removed.append(name)
    return removed


def atomic_save(model: Any, path: str | os.PathLike[str]) -> str:
    """``model.save`` (an SB3 model) through :func:`atomic_write`."""
    return atomic_write(path, model.save)

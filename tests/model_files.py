"""Edit a saved model file the way an old or a tampered file would differ (for the load tests)."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable
from pathlib import Path

import torch as th


def rewrite_torch_variables(source: Path, target: Path, change: Callable[[dict], None]) -> None:
    """Copy the SB3 zip ``source`` to ``target`` with ``change`` applied to its ``pytorch_variables.pth`` dict."""
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "pytorch_variables.pth":
                variables = th.load(io.BytesIO(data), weights_only=False)
                change(variables)
                buffer = io.BytesIO()
                th.save(variables, buffer)
                data = buffer.getvalue()
            zout.writestr(item, data)

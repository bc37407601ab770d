"""Helpers of the load tests: edit a saved model file the way an old or a tampered file would differ, and check that
a resume continues exactly."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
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


def continue_both(model, loaded, timesteps: int, seed: int = 11) -> None:
    """Continue ``model`` and its saved-and-loaded copy from the same random state: a resume must be exact, so θ and
    every upload of the continuation must match."""
    for run in (model, loaded):
        run.set_random_seed(seed)
        run.learn(timesteps, reset_num_timesteps=False)
    assert th.equal(loaded.parameter_vector(), model.parameter_vector())
    np.testing.assert_array_equal(loaded.communication.uploads, model.communication.uploads)

"""The installed mpe2's ``simple_spread`` module, the reference this package's Cooperative Navigation reproduces.

mpe2 1.2 renamed ``simple_spread_v3`` to ``simple_spread_v4``; both agree with this package at their defaults (v4
only changes what happens with ``terminate_on_success=True`` and adds partial-observability options, which this
package refuses by name: :data:`~sb3_lapg.envs.cooperative_navigation.checks.MPE2_FIXED_OPTIONS`). The tests and
benchmarks compare against whichever is installed. mpe2 is a test/benchmark dependency only: importing this module
needs it, nothing else in the package does.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: newest first
SIMPLE_SPREAD_MODULES = ("mpe2.simple_spread_v4", "mpe2.simple_spread_v3")


def mpe2_simple_spread() -> ModuleType:
    """``mpe2.simple_spread_v4`` where present (mpe2 >= 1.2), else ``mpe2.simple_spread_v3`` (mpe2 1.1).

    :raises ImportError: mpe2 is not installed, or has neither module.
    """
    for name in SIMPLE_SPREAD_MODULES:
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError as error:
            if error.name not in (name, "mpe2"):  # a broken install, not a missing module: say so
                raise
    raise ImportError(f"mpe2 with one of {', '.join(SIMPLE_SPREAD_MODULES)} is needed (pip install mpe2)")

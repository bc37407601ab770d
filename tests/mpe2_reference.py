"""mpe2's ``simple_spread`` as installed: ``simple_spread_v4`` (mpe2 >= 1.2) where present, else ``simple_spread_v3``
(mpe2 1.1). The parity tests compare the package's Cooperative Navigation with whichever this is, so that
``make test`` (the lock's mpe2) and ``make test-latest`` (the newest mpe2, then mpe2 1.1.1) each check one."""

from __future__ import annotations

import importlib.metadata

from sb3_lapg.envs.cooperative_navigation.mpe2_reference import mpe2_simple_spread

simple_spread = mpe2_simple_spread()
#: "simple_spread_v4" or "simple_spread_v3"
SIMPLE_SPREAD_NAME = simple_spread.__name__.rsplit(".", 1)[1]
MPE2_VERSION = importlib.metadata.version("mpe2")

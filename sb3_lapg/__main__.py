"""``python -m sb3_lapg``: the ``sb3-lapg`` command line (see :mod:`sb3_lapg.cli`)."""

import sys

from sb3_lapg.cli import main

sys.exit(main())

"""``torchrun --nproc-per-node <M+1> -m sb3_lapg.distributed ...`` (see :mod:`sb3_lapg.distributed.cli`)."""

import sys

from sb3_lapg.distributed.cli import main

if __name__ == "__main__":
    sys.exit(main())

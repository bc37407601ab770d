"""``python -m sb3_lapg.zoo train [rl_zoo3 train flags]``: RL Zoo's ``train()`` with ``lapg``/``distpg`` registered."""

from __future__ import annotations

import sys

from sb3_lapg.zoo.train import main

USAGE = "usage: python -m sb3_lapg.zoo train --algo {lapg,distpg} --env ENTRY -conf FILE [rl_zoo3 train flags]"


def cli(argv: list[str]) -> int:
    if not argv or argv[0] != "train":
        print(USAGE, file=sys.stderr)
        return 2
    return main(argv[1:])


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))

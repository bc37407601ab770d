"""RL Baselines3 Zoo integration: ``python -m sb3_lapg.zoo train --algo lapg --env <id or entry> -conf FILE``.

:mod:`sb3_lapg.zoo.wrappers` holds the VecEnv wrappers the YAML entries name by dotted path (they work with RL
Zoo and with :mod:`sb3_lapg.config`); :mod:`sb3_lapg.zoo.train` registers ``lapg``/``distpg`` in
``rl_zoo3.utils.ALGOS`` and runs RL Zoo's own ``train()``. Importing this package does not import rl_zoo3.
"""

"""LAPG and DistPG as real processes over ``torch.distributed``: rank 0 is the controller, ranks 1..M the learners.

See ``docs/distributed.md``. The pieces: :class:`Controller` (θ, optimizer, lagged gradients, rule, ledger, in an
ordinary SB3 model), :class:`Learner` (one learner's rollout, gradient and trigger), the wire format in
:mod:`~sb3_lapg.torchrun.protocol`, the counting transport in :mod:`~sb3_lapg.torchrun.transport`, the loops
and the single-process :func:`simulate` in :mod:`~sb3_lapg.torchrun.simulation`.
"""

from sb3_lapg.torchrun.config import ConfigError, RunConfig, build_config
from sb3_lapg.torchrun.controller import Controller, IterationResult
from sb3_lapg.torchrun.learner import Learner, iteration_seeds
from sb3_lapg.torchrun.simulation import SimulationResult, simulate

__all__ = ["ConfigError", "Controller", "IterationResult", "Learner", "RunConfig", "SimulationResult",
           "build_config", "iteration_seeds", "simulate"]

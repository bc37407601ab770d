"""The single-process run (``--simulate``): the unchanged :class:`~sb3_lapg.torchrun.runner.ControllerLoop` in this
thread and one :class:`~sb3_lapg.torchrun.runner.LearnerLoop` per learner thread, over the in-process transport of
:mod:`~sb3_lapg.torchrun.loopback`. Nothing of the message sequence is re-coded here."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import Any

import torch as th

from sb3_lapg.torchrun.auth import MessageAuth
from sb3_lapg.torchrun.config import RunConfig
from sb3_lapg.torchrun.controller import Controller, IterationResult
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.loopback import LoopbackNetwork, SerialLearner
from sb3_lapg.torchrun.protocol import Header
from sb3_lapg.torchrun.runlog import RunLog
from sb3_lapg.torchrun.runner import (
    STOP_GRACE_S,
    ControllerLoop,
    Exchange,
    LearnerExit,
    LearnerLoop,
    logger_formats,
    open_controller,
)
from sb3_lapg.torchrun.transport import LinkModel, Traffic

#: how long the simulated loops wait for each other: without limit in practice, because the learners take their
#: turns one at a time (an iteration takes M rollouts' time) and no simulated learner stalls; a deadlock would be a bug
SIMULATION_WAIT_S = 7 * 24 * 3600.0


@dataclass
class SimulationResult:
    """A simulated run: the controller (its model holds θ, the ledger, ...), the learners, each iteration's result
    and traffic at the controller, and each learner loop's exit status (or the :class:`LearnerExit` it stopped with).
    """

    controller: Controller
    learners: list[Learner]
    results: list[IterationResult]
    traffic: list[Traffic]
    exits: list[int | LearnerExit | None] = field(default_factory=list)


class _RecordingLoop(ControllerLoop):
    """The controller loop, unchanged, keeping each iteration's result and traffic for :class:`SimulationResult`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.traffic: list[Traffic] = []
        self.results: list[IterationResult] = []

    def exchange(self, header: Header) -> Exchange:
        answers = super().exchange(header)
        self.traffic.append(answers.traffic)
        return answers

    def iteration(self, checkpoint: bool = False) -> IterationResult:
        result = super().iteration(checkpoint)
        self.results.append(result)
        return result


def simulate(config: RunConfig, record: bool = False, stop_after: int | None = None,
             lose: dict[int, int] | None = None, auth: MessageAuth | None = None) -> SimulationResult:
    """A whole run in one process: the unchanged :class:`ControllerLoop` (this thread) and one :class:`LearnerLoop`
    per learner (a thread each), over a :class:`~sb3_lapg.torchrun.loopback.LoopbackNetwork`.

    Every message goes through the same wire format, checks and counters as in a distributed run, so ``traffic.csv``
    has the same byte and message columns; the link model's delay is counted, not slept. The learners take their
    turns one at a time (:class:`~sb3_lapg.torchrun.loopback.SerialLearner`); each iteration of a learner depends only
    on (seed, m, k) and its own state, so the results are bit-identical to a distributed run's.

    :param config: the run configuration (``config.resume`` resumes from ``logdir/checkpoint.zip``).
    :param record: keep the learners' rollouts (``learners[m].rollouts``).
    :param stop_after: stop after this many iterations in all (a checkpoint is written), as a crash would.
    :param lose: ``{learner m: iteration k}``: learner m's link is cut before iteration k's HEADER (fault
        injection: its process dies after iteration k − 1; the controller finds it gone and keeps its last upload).
    :param auth: message authentication: its tags are computed, checked and counted as on the wire.
    :raises Exception: what a learner raised (the run stops after the iteration in which it did).
    """
    threads = th.get_num_threads()
    th.set_num_threads(config.torch_threads)  # as each rank does: results are then bit-identical to a real run
    try:
        return _simulate(config, record, stop_after, lose or {}, auth)
    finally:
        th.set_num_threads(threads)


def _simulate(config: RunConfig, record: bool, stop_after: int | None, lose: dict[int, int],
              auth: MessageAuth | None) -> SimulationResult:
    for m, k in lose.items():
        if not 0 <= m < config.n_learners or k < 1:
            raise ValueError(f"lose={{{m}: {k}}} is invalid: a learner in [0, {config.n_learners}) and an iteration "
                             ">= 1")
    ctrl = open_controller(config)
    learners = [SerialLearner(config, m, record=record) for m in range(config.n_learners)]
    # the loops' own timeouts are for stalled processes; here nobody stalls, and the turns make waits long
    loop_config = replace(config, learner_timeout_s=SIMULATION_WAIT_S, controller_timeout_s=SIMULATION_WAIT_S)
    network = LoopbackNetwork()
    link = LinkModel.from_flags(config.link_latency_ms, config.link_bandwidth_mbps)
    exits: list[int | LearnerExit | None] = [None] * config.n_learners
    crashes: list[tuple[int, BaseException]] = []  # (learner, error): the lowest learner's is re-raised

    def play(m: int) -> None:
        try:
            exits[m] = LearnerLoop(loop_config, learners[m], network.transport(m + 1), learners[m].rule_size,
                                   auth).run()
        except LearnerExit as stop:
            exits[m] = stop
        except BaseException as error:  # re-raised below, after the controller stopped
            crashes.append((m, error))
            network.cut(m + 1)  # the controller must not wait for it

    workers = [threading.Thread(target=play, args=(m,), name=f"learner-{m}", daemon=True)
               for m in range(config.n_learners)]
    for worker in workers:
        worker.start()
    log = RunLog(config.logdir, ctrl.iterations_done, logger_formats(config))
    ctrl.model.set_logger(log.logger)
    loop = _RecordingLoop(loop_config, ctrl, network.transport(0, link), log, auth)
    try:
        while not ctrl.done and not crashes and (stop_after is None or ctrl.iterations_done < stop_after):
            for m, k in lose.items():
                if k == ctrl.iterations_done + 1:
                    network.cut(m + 1)
            loop.iteration(checkpoint=stop_after is not None and ctrl.iterations_done + 1 == stop_after)
    finally:
        loop.stop()
        log.close()
        for worker in workers:
            worker.join(timeout=STOP_GRACE_S)
    if crashes:  # the threads race; the lowest learner that failed is reported, whichever thread came first
        raise min(crashes, key=lambda crash: crash[0])[1]
    return SimulationResult(ctrl, learners, loop.results, loop.traffic, exits)


__all__ = ["SIMULATION_WAIT_S", "SimulationResult", "simulate"]

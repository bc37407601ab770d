"""The per-iteration protocol: the controller's and the learners' loops over :class:`CountingTransport` (or, in the
single-process simulation of :mod:`~sb3_lapg.torchrun.simulation`, over its in-process transport).

Controller, iteration k (learners it considers *in*):

1. HEADER (θ^k, α, the rule's state) to every *in* learner, followed by LAGGED when that learner must resync (and
   ANCHOR, θ̂_m, when the rule uses the same-sample innovation).
2. Wait until every *in* learner's REPORT for k, and the PAYLOAD of each that uploads, has arrived, or until
   ``learner_timeout_s`` has passed. A learner that did not answer in time is *out*: its lagged gradient
   ∇̂_m(θ̂_m) is used unchanged (it is treated as not uploading), it gets no further HEADERs, and it must resync.
   A learner whose connection failed is *dead* (gloo cannot reconnect a rank within a process group).
3. The update of :meth:`Controller.update`, a CSV row, a checkpoint every ``checkpoint_every`` iterations.

A learner may keep state the controller does not know, its *local state* (:class:`Learner`): its critic V_m with
``baseline="critic"``, its window of gradients since its last upload with ``upload="window_mean"``. Then a HEADER of
an iteration that will be checkpointed carries ``FLAG_CHECKPOINT``, and each learner answers with a LOCAL_STATE message
(its local state) after its REPORT and PAYLOAD; the controller keeps the last one of each learner and writes them
into the checkpoint. The first HEADER of a resumed run carries ``FLAG_RESTORE`` and a RESTORE message with the
learner's local state of the checkpoint. Both are counted as checkpoint traffic, apart from the gradient traffic.

An *out* learner that answers again (a stalled process that resumes, a slow one) is readmitted at the next
iteration: its late messages are drained and discarded, and its next HEADER carries ``FLAG_RESYNC`` with the
controller's ∇̂_m(θ̂_m), so its copy equals the controller's again. The controller keeps exactly one receive
posted per learner, so late messages always land in a buffer that is read.

Every message a learner sends is opened and checked by :class:`~sb3_lapg.torchrun.protocol.Wire` (its HMAC tag
when the run has a secret, its size, finite values, the ranges of the REPORT fields), and a REPORT must answer the
one HEADER the learner was last sent, with an upload flag that agrees with its own ‖δ∇_m‖² and threshold. A learner
whose message fails is *refused* for the rest of the run: nothing of that message is used, its lagged gradient stays
as it was (as for a dead learner), it gets no further HEADERs and only the final STOP.
"""

from __future__ import annotations

import contextlib
import datetime
import importlib.util
import os
import queue
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th

from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.torchrun.auth import SECRET_ENV, AuthError, MessageAuth
from sb3_lapg.torchrun.config import RunConfig
from sb3_lapg.torchrun.controller import CHECKPOINT, Controller, IterationResult
from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.progress import IterationBar
from sb3_lapg.torchrun.protocol import (
    FLAG_CHECKPOINT,
    FLAG_FORCE_UPLOAD,
    FLAG_RESTORE,
    FLAG_RESYNC,
    FLAG_STOP,
    TAG_ANCHOR,
    TAG_HEADER,
    TAG_LAGGED,
    TAG_LOCAL_STATE,
    TAG_PAYLOAD,
    TAG_REPORT,
    TAG_RESTORE,
    Header,
    MessageError,
    Report,
    Wire,
    receive_buffer,
)
from sb3_lapg.torchrun.runlog import RunLog
from sb3_lapg.torchrun.transport import CountingTransport, PeerLost, Pending, Traffic

#: how long the controller waits for its last messages (STOP) to be taken before it exits
STOP_GRACE_S = 10.0
#: key the controller sets in the rendezvous store when the run is over, before its STOP
FINISHED_KEY = "finished"
#: how long a learner that lost the controller asks the store whether the run finished
STORE_CHECK_S = 10.0


def _say(message: str) -> None:
    print(f"sb3_lapg.torchrun: {message}", file=sys.stderr, flush=True)


def logger_formats(config: RunConfig) -> list[str]:
    formats = ["csv"]
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    if config.verbose > 0:
        formats.append("stdout")
    return formats


def open_controller(config: RunConfig) -> Controller:
    """A fresh controller, or one resumed from ``logdir/checkpoint.zip`` when ``config.resume``."""
    checkpoint = os.path.join(config.logdir, CHECKPOINT)
    if config.resume and os.path.exists(checkpoint):
        return Controller(config, checkpoint)
    return Controller(config)


# --------------------------------------------------------------------------------------------- controller
@dataclass
class _Channel:
    """The controller's view of learner m's link."""

    rank: int
    # "in"; "out" (did not answer in time); "dead" (connection lost); "refused" (sent an invalid message)
    state: str = "in"
    synced: bool = False  # whether the learner's ∇̂_m(θ̂_m) equals the controller's
    expect: str = "report"  # the kind of the one posted receive
    pending: Pending | None = None
    report: Report | None = None  # a REPORT whose PAYLOAD is awaited
    asked: int = 0  # k of the last HEADER sent: the only iteration it may report on
    forced: bool = False  # whether that HEADER forced the upload
    critic_due: bool = False  # whether that HEADER asked for a LOCAL_STATE after the REPORT (and PAYLOAD)
    restore: bool = False  # whether the next HEADER restores the learner's local state (a resumed run)
    innovation: th.Tensor | None = None  # a PAYLOAD whose LOCAL_STATE is awaited
    answered: bool = True  # whether that HEADER was answered (no answer is due before the first HEADER)
    sends: list[Pending] = field(default_factory=list)


class ControllerLoop:
    """Rank 0's side of the protocol (module docstring).

    :param config: the run configuration.
    :param controller: the update logic and state.
    :param transport: the counting transport of rank 0.
    :param log: where iterations are recorded.
    :param auth: the run's message authentication (``None``: no secret).
    :param store: the rendezvous store, where :data:`FINISHED_KEY` is set at the end (``None``: none).
    """

    def __init__(self, config: RunConfig, controller: Controller, transport: CountingTransport, log: RunLog,
                 auth: MessageAuth | None = None, store: Any = None) -> None:
        self.config = config
        self.ctrl = controller
        self.transport = transport
        self.log = log
        self.store = store
        self.wire = Wire(auth or MessageAuth(None), controller.n_params, controller.rule_size,
                         controller.theta_dtype, config.n_steps, controller.local_state_size,
                         codec=controller.model.rule.codec)
        self.events: queue.Queue[int] = queue.Queue()
        fresh = controller.iterations_done == 0  # both sides start from ∇̂_m(θ̂_m) = 0
        # a resumed run's learners are new processes: they get their checkpointed local states (where collected)
        self.channels = [_Channel(rank=m + 1, synced=fresh, restore=not fresh and controller.local_state(m) is not None)
                         for m in range(config.n_learners)]
        for m in range(config.n_learners):
            self._post(m, "report")
        #: ``--progress``: the bar of the run's iterations, from the checkpoint's count on a resume
        self.bar = IterationBar(config.n_iterations, controller.iterations_done) if config.progress else None

    # ---- receiving
    def _post(self, m: int, kind: str) -> None:
        ch = self.channels[m]
        if kind == "local_state":
            ch.expect = kind
            ch.pending = self.transport.recv(receive_buffer(self.wire.critic_nbytes), ch.rank, TAG_LOCAL_STATE,
                                             notify=self.events, token=m, checkpoint=True)
            return
        if kind == "report":
            nbytes, tag = self.wire.report_nbytes, TAG_REPORT
        else:
            nbytes, tag = self.wire.payload_nbytes, TAG_PAYLOAD
        ch.expect = kind
        ch.pending = self.transport.recv(receive_buffer(nbytes), ch.rank, tag, notify=self.events, token=m)

    def _handle(self, m: int, k: int, waiting: set[int], reports: dict[int, Report],
                innovations: dict[int, th.Tensor], critics: dict[int, th.Tensor]) -> None:
        """Consume learner m's finished receive and post the next one: REPORT, then PAYLOAD if it uploads, then
        LOCAL_STATE if the HEADER asked for it; the answer counts once its last message arrived."""
        ch = self.channels[m]
        if ch.state == "dead" or ch.pending is None or not ch.pending.done.is_set():
            return
        try:
            data = self.transport.complete(ch.pending)
        except PeerLost as error:
            ch.state, ch.pending = "dead", None
            waiting.discard(m)
            _say(f"learner {m} (rank {ch.rank}) is gone ({error}); from iteration {k} on the controller uses its "
                 "last uploaded gradient")
            return
        kind, critic = ch.expect.upper(), None
        try:
            if ch.expect == "report":
                report = self.wire.open_report(data, ch.rank)
                _check_answer(ch, report)
                ch.report = report
            elif ch.report is None:  # cannot happen: these receives are posted only after a valid REPORT
                raise MessageError(f"a {kind} without its REPORT")
            elif ch.expect == "payload":
                ch.innovation = self.wire.open_payload(data, ch.rank, ch.report.iteration)
            else:
                critic = self.wire.open_local_state(data, TAG_LOCAL_STATE, ch.rank, 0, ch.report.iteration)
                self.ctrl.check_local_state(critic)
        except (AuthError, MessageError) as error:
            self._refuse(m, k, waiting, kind, error)
            return
        report, innovation = ch.report, ch.innovation
        if ch.expect == "report" and report.uploaded:
            self._post(m, "payload")
            return
        if ch.expect != "local_state" and ch.critic_due:
            self._post(m, "local_state")
            return
        ch.report, ch.innovation, ch.answered = None, None, True
        self._post(m, "report")
        if m in waiting:  # it was asked k (see _check_answer)
            reports[m] = report
            if innovation is not None:
                innovations[m] = innovation
            if critic is not None:
                critics[m] = critic
            waiting.discard(m)
        elif ch.state == "out":  # a late answer: the learner is back; it resyncs with its next HEADER
            ch.state = "in"
            _say(f"learner {m} (rank {ch.rank}) answered again (a late report of iteration {report.iteration}); "
                 "it rejoins with a resync at the next HEADER")

    def _refuse(self, m: int, k: int, waiting: set[int], kind: str, error: Exception) -> None:
        """Learner m sent an invalid message: nothing of it is used and m is refused for the rest of the run."""
        ch = self.channels[m]
        ch.state, ch.pending, ch.report, ch.innovation = "refused", None, None, None
        waiting.discard(m)
        _say(f"learner {m} (rank {ch.rank}) sent an invalid {kind} at iteration {k}: {error}; it is refused for "
             "the rest of the run, and the controller keeps its last valid uploaded gradient")

    def _drain(self, k: int, waiting: set[int], reports: dict[int, Report], innovations: dict[int, th.Tensor],
               critics: dict[int, th.Tensor]) -> None:
        while True:
            try:
                m = self.events.get_nowait()
            except queue.Empty:
                return
            self._handle(m, k, waiting, reports, innovations, critics)

    # ---- sending
    def _send(self, m: int, tensor: th.Tensor, tag: int) -> None:
        ch = self.channels[m]
        ch.sends = [p for p in ch.sends if not p.done.is_set()]
        if tag == TAG_RESTORE:  # only then the keyword: a transport of a run without local states needs none
            ch.sends.append(self.transport.send(tensor, ch.rank, tag, checkpoint=True))
        else:
            ch.sends.append(self.transport.send(tensor, ch.rank, tag))

    def _broadcast(self, header: Header) -> set[int]:
        """HEADER (+ LAGGED) to every *in* learner; the learners now expected to answer."""
        expected = set()
        k = header.iteration
        for m, ch in enumerate(self.channels):
            if ch.state != "in":
                continue
            restore = self.ctrl.local_state(m) if ch.restore else None
            flags = (0 if ch.synced else FLAG_RESYNC) | (0 if restore is None else FLAG_RESTORE)
            self._send(m, self.wire.seal_header(header.with_flags(flags), ch.rank), TAG_HEADER)
            if not ch.synced:
                self._send(m, self.wire.seal_vector(self.ctrl.lagged(m), TAG_LAGGED, 0, ch.rank, k), TAG_LAGGED)
                if self.ctrl.same_sample:
                    self._send(m, self.wire.seal_vector(self.ctrl.anchor(m), TAG_ANCHOR, 0, ch.rank, k), TAG_ANCHOR)
                ch.synced = True
            if restore is not None:
                self._send(m, self.wire.seal_local_state(restore, TAG_RESTORE, 0, ch.rank, k), TAG_RESTORE)
            ch.restore = False
            ch.critic_due = bool(header.flags & FLAG_CHECKPOINT)
            # an upload is forced at k = 1 and, with a staleness bound, for a learner silent for D̄ iterations
            forced = bool(header.flags & FLAG_FORCE_UPLOAD) or bool(self.ctrl.model.rule.forced(np.array([m]))[0])
            ch.asked, ch.answered, ch.forced = k, False, forced
            expected.add(m)
        return expected

    # ---- the loop
    def exchange(self, header: Header) -> Exchange:
        """Send iteration k's HEADER and collect the answers until all *in* learners answered or time ran out."""
        before = self.transport.traffic.copy()
        k = header.iteration
        reports: dict[int, Report] = {}
        innovations: dict[int, th.Tensor] = {}
        critics: dict[int, th.Tensor] = {}
        self._drain(k, set(), reports, innovations, critics)  # readmit learners that answered late
        waiting = self._broadcast(header)
        sent_delay = self.transport.traffic.link_delay_s
        deadline = time.monotonic() + self.config.learner_timeout_s
        while waiting:
            # injected link delay is not the learners' fault: it extends the deadline
            remaining = deadline + (self.transport.traffic.link_delay_s - sent_delay) - time.monotonic()
            if remaining <= 0:
                break
            try:
                m = self.events.get(timeout=remaining)
            except queue.Empty:
                break
            self._handle(m, k, waiting, reports, innovations, critics)
        for m in sorted(waiting):
            ch = self.channels[m]
            ch.state, ch.synced = "out", False
            _say(f"learner {m} (rank {ch.rank}) did not answer iteration {k} within --learner-timeout-s "
                 f"{self.config.learner_timeout_s:g}; using its last uploaded gradient")
        return Exchange(reports, innovations, self.transport.traffic.minus(before), critics)

    def iteration(self, checkpoint: bool = False) -> IterationResult:
        """One iteration (:func:`controller_iteration`); ``checkpoint``: write a checkpoint after it in any case."""
        result = controller_iteration(self.ctrl, self.log, self.config, self.exchange, checkpoint)
        if self.bar is not None:
            self.bar.update()
        for m in np.flatnonzero(result.refused if result.refused is not None else []):
            self.channels[m].synced = False  # its copy of ∇̂_m(θ̂_m) took the refused upload: resync it
        return result

    def run(self) -> None:
        """Iterate until the budget is spent, then STOP. A refused update (:class:`NonFiniteError`) stops the
        learners and is raised; θ and the last checkpoint are those of the iteration before."""
        try:
            while not self.ctrl.done:
                self.iteration()
        except NonFiniteError:
            self.stop()
            raise
        self.stop()

    def stop(self) -> None:
        """Mark the run finished in the store (a learner that lost the controller then knows it may exit 0), and
        send STOP to every learner that is not dead; wait a little for those that are *in* or refused to take it
        (an *out* one may stay stalled for long)."""
        if self.bar is not None:
            self.bar.close()
        if self.store is not None:
            with contextlib.suppress(Exception):  # the store is a convenience for the learners' exit status
                self.store.set(FINISHED_KEY, str(self.ctrl.iterations_done))
        header = self.ctrl.stop_header()
        for m, ch in enumerate(self.channels):
            if ch.state != "dead":
                self._send(m, self.wire.seal_header(header, ch.rank), TAG_HEADER)
        deadline = time.monotonic() + STOP_GRACE_S
        for ch in self.channels:
            if ch.state in ("in", "refused"):
                for pending in ch.sends:
                    pending.wait(max(0.0, deadline - time.monotonic()))


def _check_answer(ch: _Channel, report: Report) -> None:
    """A REPORT must answer the last HEADER the learner was sent, once, with an upload flag that follows from its
    own ‖δ∇_m‖² and threshold (except when the HEADER forced the upload)."""
    if ch.answered:
        raise MessageError(f"an unsolicited REPORT of iteration {report.iteration} (iteration {ch.asked}, the last "
                           "it was asked, is answered already)")
    if report.iteration != ch.asked:
        raise MessageError(f"REPORT of iteration {report.iteration}, but it was asked iteration {ch.asked}")
    if not ch.forced and report.uploaded != (report.innovation_sq >= report.threshold):
        raise MessageError(f"REPORT's upload flag {int(report.uploaded)} contradicts its innovation_sq "
                           f"{report.innovation_sq!r} and threshold {report.threshold!r}")


@dataclass
class Exchange:
    """What the learners sent at one iteration: reports, the innovations of those in M^k, the traffic, and the
    learners' local states of a checkpointed iteration (``FLAG_CHECKPOINT``)."""

    reports: dict[int, Report]
    innovations: dict[int, th.Tensor]
    traffic: Traffic
    local_states: dict[int, th.Tensor] = field(default_factory=dict)


def controller_iteration(ctrl: Controller, log: RunLog, config: RunConfig,
                         exchange: Callable[[Header], Exchange], checkpoint: bool = False) -> IterationResult:
    """One iteration at the controller, whatever carries the messages: HEADER out and answers in (``exchange``),
    the update (:meth:`Controller.update`), a CSV row, and a checkpoint every ``checkpoint_every`` iterations (and
    after this one when ``checkpoint``). The HEADER already says whether the iteration is checkpointed, so that
    the learners send their local states with their answers."""
    start = time.monotonic()
    save = checkpoint or ctrl.checkpoint_due(ctrl.iterations_done + 1)
    header = ctrl.header(checkpoint=save)
    answers = exchange(header)
    result = ctrl.update(header, answers.reports, answers.innovations)
    for learner, state in answers.local_states.items():  # a learner that missed this one keeps its previous state
        ctrl.store_local_state(learner, state)
    log.write(result, ctrl.model.num_timesteps, answers.traffic, time.monotonic() - start)
    if save:
        ctrl.save(config.logdir)
    return result


# ------------------------------------------------------------------------------------------------ learner
class LearnerExit(Exception):
    """The learner must stop: ``code`` is its exit status, ``message`` says why."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class LearnerLoop:
    """Rank m + 1's side: wait for a HEADER, run :meth:`Learner.step`, send REPORT and maybe PAYLOAD.

    :param config: the run configuration.
    :param step: the learner.
    :param transport: the counting transport of this rank.
    :param rule_size: R, the size of the rule state in a HEADER.
    :param auth: the run's message authentication (``None``: no secret).
    :param store: the rendezvous store, asked for :data:`FINISHED_KEY` when the controller is lost (``None``: none).
    """

    def __init__(self, config: RunConfig, step: Learner, transport: CountingTransport, rule_size: int,
                 auth: MessageAuth | None = None, store: Any = None) -> None:
        self.config = config
        self.step = step
        self.transport = transport
        self.rule_size = rule_size
        self.store = store
        self.rank = step.learner + 1
        self.dtype = next(step.model.policy.parameters()).dtype
        self.wire = Wire(auth or MessageAuth(None), step.n_params, rule_size, self.dtype, config.n_steps,
                         step.local_state_size, codec=step.model.rule.codec)
        self.sends: list[Pending] = []

    def _controller_finished(self) -> bool:
        """Whether the controller marked the run finished in the store (under torchrun the agent hosts the store,
        which outlives the controller; a store hosted by rank 0 is gone with it, and this says no)."""
        if self.store is None:
            return False
        try:
            self.store.set_timeout(datetime.timedelta(seconds=STORE_CHECK_S))
            return bool(self.store.check([FINISHED_KEY]))
        except Exception:  # the store is unreachable: we cannot tell
            return False

    def _lost(self, message: str) -> LearnerExit:
        m = self.step.learner
        if self._controller_finished():
            return LearnerExit(0, f"learner {m}: the controller has finished the run; exiting")
        return LearnerExit(1, message)

    def _await(self, pending: Pending, what: str) -> th.Tensor:
        m = self.step.learner
        if not pending.wait(self.config.controller_timeout_s):
            raise self._lost(f"learner {m}: no {what} from the controller (rank 0) for "
                             f"{self.config.controller_timeout_s:g} s (--controller-timeout-s); exiting")
        try:
            return self.transport.complete(pending)
        except PeerLost as error:
            raise self._lost(f"learner {m}: lost the controller (rank 0): {error}; exiting") from None

    def _open(self, opener: Callable[[], Any], what: str) -> Any:
        m = self.step.learner
        try:
            return opener()
        except AuthError as error:
            raise LearnerExit(1, f"learner {m}: the controller's {what} failed authentication ({error}); every rank "
                                 f"needs the same secret (--secret-file or ${SECRET_ENV}); exiting") from None
        except MessageError as error:
            raise LearnerExit(1, f"learner {m}: refused a malformed {what} from the controller ({error}); "
                                 "exiting") from None

    def _post_header(self) -> Pending:
        return self.transport.recv(receive_buffer(self.wire.header_nbytes), 0, TAG_HEADER)

    def run(self) -> int:
        m, wire = self.step.learner, self.wire
        pending = self._post_header()
        while True:
            raw = self._await(pending, "HEADER")
            header = self._open(lambda raw=raw: wire.open_header(raw, self.rank), "HEADER")
            if header.flags & FLAG_STOP:  # sent after the controller took everything it wanted from us
                return 0
            if header.flags & FLAG_RESYNC:
                lagged_pending = self.transport.recv(receive_buffer(wire.vector_nbytes), 0, TAG_LAGGED)
                raw = self._await(lagged_pending, "LAGGED")
                k = header.iteration
                lagged = self._open(lambda raw=raw, k=k: wire.open_vector(raw, TAG_LAGGED, 0, self.rank, k), "LAGGED")
                anchor = None
                if self.step.same_sample:
                    anchor_pending = self.transport.recv(receive_buffer(wire.vector_nbytes), 0, TAG_ANCHOR)
                    raw = self._await(anchor_pending, "ANCHOR")
                    anchor = self._open(lambda raw=raw, k=k: wire.open_vector(raw, TAG_ANCHOR, 0, self.rank, k),
                                        "ANCHOR")
                self.step.resync(lagged, anchor)
            if header.flags & FLAG_RESTORE:
                restore_pending = self.transport.recv(receive_buffer(wire.critic_nbytes), 0, TAG_RESTORE,
                                                      checkpoint=True)
                raw = self._await(restore_pending, "RESTORE")
                k = header.iteration
                state = self._open(lambda raw=raw, k=k: wire.open_local_state(raw, TAG_RESTORE, 0, self.rank, k),
                                   "RESTORE")
                try:
                    self.step.restore_local_state(state)
                except ValueError as error:
                    raise LearnerExit(1, f"learner {m}: refused a malformed RESTORE from the controller ({error}); "
                                         "exiting") from None
            # post the next receive before the rollout, so the controller's next HEADER is taken at once
            pending = self._post_header()
            report, innovation = self.step.step(header)
            self.sends = [s for s in self.sends if not s.done.is_set() or s.error is not None]
            for send in self.sends:
                if send.error is not None:
                    raise self._lost(f"learner {m}: lost the controller (rank 0): {send.error}; exiting")
            self.sends.append(self.transport.send(wire.seal_report(report, self.rank), 0, TAG_REPORT))
            if innovation is not None:
                self.sends.append(self.transport.send(
                    wire.seal_payload(innovation, self.step.payload, self.rank, header.iteration), 0, TAG_PAYLOAD))
            if header.flags & FLAG_CHECKPOINT:  # the local state after iteration k, for the controller's checkpoint
                self.sends.append(self.transport.send(
                    wire.seal_local_state(self.step.local_state(), TAG_LOCAL_STATE, self.rank, 0, header.iteration), 0,
                    TAG_LOCAL_STATE, checkpoint=True))


__all__ = ["ControllerLoop", "Exchange", "LearnerExit", "LearnerLoop", "controller_iteration", "open_controller"]

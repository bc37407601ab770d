"""An in-process transport: the controller's and the learners' loops of :mod:`~sb3_lapg.torchrun.runner` run
unchanged in threads of one process, with their messages carried by a :class:`LoopbackNetwork` instead of gloo.

This is what ``--simulate`` and :func:`~sb3_lapg.torchrun.simulation.simulate` run, so the simulation exercises the same
message sequence, checks and counters as a distributed run; only the carrier differs:

- Messages are FIFO per (sender, receiver, tag), as gloo's. As with gloo, a message shorter than the posted buffer
  fills its beginning and leaves the rest as it was; a longer one fails the receive.
- Bytes are counted as :class:`~sb3_lapg.torchrun.transport.CountingTransport` counts them (the tensors' bytes),
  and the link model's delay is computed and counted but not slept.
- A link can be cut (:meth:`LoopbackNetwork.cut`): every pending and later operation of that rank fails with
  :class:`~sb3_lapg.torchrun.transport.PeerLost`, as a dead learner process's would. This is the simulation's fault
  injection.
"""

from __future__ import annotations

import queue
import threading
from collections import defaultdict, deque
from typing import Any

import torch as th

from sb3_lapg.torchrun.learner import Learner
from sb3_lapg.torchrun.protocol import Header, Report
from sb3_lapg.torchrun.transport import LinkModel, PeerLost, Pending, Traffic

_Callback = Any  # a zero-argument callable, or None


class LoopbackNetwork:
    """Point-to-point messages between the ranks of one process (see the module docstring)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.queued: dict[tuple[int, int, int], deque[th.Tensor]] = defaultdict(deque)
        self.posted: dict[tuple[int, int, int], deque[tuple[Pending, _Callback]]] = defaultdict(deque)
        self.cut_ranks: set[int] = set()

    def transport(self, rank: int, link: LinkModel | None = None) -> LoopbackTransport:
        """The transport of ``rank`` (with ``link``: the link model whose delay rank 0 counts)."""
        return LoopbackTransport(self, rank, link)

    @staticmethod
    def _fill(pending: Pending, message: th.Tensor | None, callback: _Callback, error: str | None = None) -> None:
        if error is not None:
            pending.error = PeerLost(error)
        elif message is not None:
            target = pending.tensor.view(-1).view(th.uint8)
            if message.numel() > target.numel():
                pending.error = RuntimeError(f"Received data size doesn't match expected size: {message.numel()} vs "
                                             f"{target.numel()}")
            else:
                target[: message.numel()] = message
        pending.done.set()
        if callback is not None:
            callback()

    def deliver(self, src: int, dst: int, tag: int, message: th.Tensor) -> str | None:
        """Queue ``message`` for ``dst`` or fill its posted receive; the reason when the link is cut."""
        with self.lock:
            if src in self.cut_ranks or dst in self.cut_ranks:
                return "Connection closed by peer"
            waiting = self.posted[(src, dst, tag)]
            if not waiting:
                self.queued[(src, dst, tag)].append(message)
                return None
            pending, callback = waiting.popleft()
        self._fill(pending, message, callback)
        return None

    def post(self, src: int, dst: int, tag: int, pending: Pending, callback: _Callback) -> None:
        """Post a receive: filled at once from the queue, or when the message is delivered."""
        with self.lock:
            cut = src in self.cut_ranks or dst in self.cut_ranks
            queued = self.queued[(src, dst, tag)]
            if not cut and not queued:
                self.posted[(src, dst, tag)].append((pending, callback))
                return
            message = None if cut else queued.popleft()
        self._fill(pending, message, callback, "Connection closed by peer" if cut else None)

    def cut(self, rank: int) -> None:
        """Cut ``rank``'s link, as if its process died: its pending receives and those posted for it fail now,
        every later operation with it fails, and the messages queued for it or from it are lost."""
        with self.lock:
            self.cut_ranks.add(rank)
            failed = []
            for key in list(self.posted):
                if rank in key[:2]:
                    failed.extend(self.posted.pop(key))
            for key in list(self.queued):
                if rank in key[:2]:
                    del self.queued[key]
        for pending, callback in failed:
            self._fill(pending, None, callback, "Connection closed by peer")


class LoopbackTransport:
    """The interface of :class:`~sb3_lapg.torchrun.transport.CountingTransport` over a :class:`LoopbackNetwork`:
    the same byte counts and directions, the link model's delay counted but not slept.

    :param network: the network.
    :param rank: this rank (0: the controller).
    :param link: the link model at this rank (``None``: none).
    """

    def __init__(self, network: LoopbackNetwork, rank: int, link: LinkModel | None = None) -> None:
        self.network, self.rank, self.traffic = network, rank, Traffic()
        self.link = link if link is not None and link.active else None
        self.sent, self.received = ("down", "up") if rank == 0 else ("up", "down")

    def _charge(self, direction: str, nbytes: int, checkpoint: bool) -> None:
        self.traffic.add(direction, nbytes, self.link.delay(nbytes) if self.link is not None else 0.0, checkpoint)

    def send(self, tensor: th.Tensor, dst: int, tag: int, checkpoint: bool = False) -> Pending:
        """Send ``tensor`` (a copy of its bytes travels); ``checkpoint``: count it as checkpoint traffic."""
        message = tensor.detach().cpu().contiguous().view(-1).view(th.uint8).clone()
        self._charge(self.sent, message.numel(), checkpoint)
        pending = Pending(dst, tag, message, checkpoint)
        error = self.network.deliver(self.rank, dst, tag, message)
        if error is not None:
            pending.error = PeerLost(error)
        pending.done.set()
        return pending

    def recv(self, tensor: th.Tensor, src: int, tag: int, notify: queue.Queue[Any] | None = None,
             token: Any = None, checkpoint: bool = False) -> Pending:
        """Post a receive into ``tensor``; on completion ``token`` (default: the pending op) goes to ``notify``."""
        pending = Pending(src, tag, tensor, checkpoint)
        callback = None if notify is None else (lambda: notify.put(pending if token is None else token))
        self.network.post(src, self.rank, tag, pending, callback)
        return pending

    def complete(self, pending: Pending) -> th.Tensor:
        """The received tensor of a finished receive, counted; ``PeerLost`` if the operation failed."""
        if pending.error is not None:
            raise PeerLost(str(pending.error))
        self._charge(self.received, pending.tensor.numel() * pending.tensor.element_size(), pending.checkpoint)
        return pending.tensor


#: one rollout at a time across the learner threads of a process (see :class:`SerialLearner`)
_ROLLOUTS = threading.Lock()


class SerialLearner(Learner):
    """A :class:`~sb3_lapg.torchrun.learner.Learner` whose iterations run one at a time in a process.

    Why: each rollout reseeds torch's global RNG inside ``fork_rng``, which is not safe across threads; and OpenMP's
    thread count is per thread, so each learner thread sets the run's ``torch_threads``, as each learner process does.
    Each iteration is a pure function of (seed, m, k) and the learner's own state, so the order in which the threads
    take their turns does not change any result.
    """

    def step(self, header: Header) -> tuple[Report, th.Tensor | None]:
        with _ROLLOUTS:
            th.set_num_threads(self.config.torch_threads)
            return super().step(header)


__all__ = ["LoopbackNetwork", "LoopbackTransport", "SerialLearner"]

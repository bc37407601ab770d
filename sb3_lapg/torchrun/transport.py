"""A counting point-to-point transport over ``torch.distributed`` (gloo), with non-destructive timeouts and an
optional link model.

Why threads: gloo's ``Work.wait(timeout)`` closes the connection to the peer for good when the timeout expires
("Application timeout caused pair closure"), and ``Work.is_completed()`` of a gloo send/recv stays ``False`` until
``wait()`` returns. So every operation is waited on, without a timeout, by a daemon thread (``wait`` releases the
GIL), and the caller takes its own timeout on the thread's completion event. A dead peer makes ``wait`` raise at
once ("Connection closed by peer"); a stalled peer just keeps the operation pending until it answers.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Any

import torch as th
import torch.distributed as dist


class PeerLost(RuntimeError):
    """The connection to a peer failed (it died or closed the connection)."""


@dataclass
class LinkModel:
    """Injected link cost: every message crossing the controller's link takes ``latency + 8·bytes/bandwidth``,
    one message at a time (one shared link at the parameter server, the bottleneck LAPG relieves).

    :param latency_s: per-message latency in seconds.
    :param bandwidth_bps: bandwidth in bit/s (``inf``: unlimited).
    """

    latency_s: float = 0.0
    bandwidth_bps: float = math.inf

    @classmethod
    def from_flags(cls, latency_ms: float, bandwidth_mbps: float) -> LinkModel:
        return cls(latency_ms / 1e3, bandwidth_mbps * 1e6 if bandwidth_mbps > 0 else math.inf)

    @property
    def active(self) -> bool:
        return self.latency_s > 0 or math.isfinite(self.bandwidth_bps)

    def delay(self, nbytes: int) -> float:
        return self.latency_s + (8.0 * nbytes / self.bandwidth_bps if math.isfinite(self.bandwidth_bps) else 0.0)


@dataclass
class Traffic:
    """Bytes and messages in each direction (down: controller → learners, up: learners → controller).

    ``bytes_*`` and ``messages_*`` are the protocol's per-iteration traffic (θ, reports, gradients); the critic
    states that travel for a checkpoint or a resume are counted apart, in ``checkpoint_*``: they are no gradient
    traffic. ``link_delay_s`` is the link model's delay of both.
    """

    bytes_down: int = 0
    messages_down: int = 0
    bytes_up: int = 0
    messages_up: int = 0
    link_delay_s: float = 0.0
    checkpoint_bytes_down: int = 0
    checkpoint_messages_down: int = 0
    checkpoint_bytes_up: int = 0
    checkpoint_messages_up: int = 0

    def add(self, direction: str, nbytes: int, delay: float = 0.0, checkpoint: bool = False) -> None:
        prefix = "checkpoint_" if checkpoint else ""
        setattr(self, f"{prefix}bytes_{direction}", getattr(self, f"{prefix}bytes_{direction}") + nbytes)
        setattr(self, f"{prefix}messages_{direction}", getattr(self, f"{prefix}messages_{direction}") + 1)
        self.link_delay_s += delay

    def minus(self, other: Traffic) -> Traffic:
        return Traffic(**{f.name: getattr(self, f.name) - getattr(other, f.name) for f in fields(Traffic)})

    def copy(self) -> Traffic:
        return Traffic(**{f.name: getattr(self, f.name) for f in fields(Traffic)})


@dataclass
class Pending:
    """One outstanding send or receive, completed by its waiter thread.

    :param peer: the other rank.
    :param tag: the message tag.
    :param tensor: the buffer (kept alive until the operation is over).
    :param checkpoint: counted as checkpoint traffic (a critic state), not as the protocol's.
    """

    peer: int
    tag: int
    tensor: th.Tensor
    checkpoint: bool = False
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None

    def wait(self, timeout: float | None) -> bool:
        """Whether the operation finished within ``timeout`` seconds (``None``: wait for ever)."""
        return self.done.wait(timeout)


class CountingTransport:
    """``isend``/``irecv`` of ``torch.distributed``, counted per direction at this rank.

    Direction is relative to the controller (rank 0): on rank 0 a send is ``down`` and a receive ``up``; on a
    learner the reverse. Bytes are the tensors' bytes (gloo's per-message framing and TCP/IP headers are not
    included). A receive counts when it is consumed with :meth:`complete`. With a :class:`LinkModel` (used on
    the controller), each sent or consumed message sleeps for its link delay, which is counted too.

    :param rank: this process's rank.
    :param link: the link model applied at this rank (``None``: none).
    """

    def __init__(self, rank: int, link: LinkModel | None = None) -> None:
        self.rank = rank
        self.link = link if link is not None and link.active else None
        self.traffic = Traffic()
        self._send_direction = "down" if rank == 0 else "up"
        self._recv_direction = "up" if rank == 0 else "down"

    def _charge(self, direction: str, nbytes: int, checkpoint: bool) -> None:
        delay = self.link.delay(nbytes) if self.link is not None else 0.0
        if delay > 0:
            time.sleep(delay)
        self.traffic.add(direction, nbytes, delay, checkpoint)

    def send(self, tensor: th.Tensor, dst: int, tag: int, checkpoint: bool = False) -> Pending:
        """Post a send of ``tensor``; ``checkpoint``: count it as checkpoint traffic."""
        tensor = tensor.detach().cpu().contiguous()
        self._charge(self._send_direction, tensor.numel() * tensor.element_size(), checkpoint)
        pending = Pending(dst, tag, tensor, checkpoint)
        try:
            work = dist.isend(tensor, dst=dst, tag=tag)
        except RuntimeError as error:  # the pair is already closed
            pending.error = error
            pending.done.set()
            return pending
        _start_waiter(work, pending, None)
        return pending

    def recv(self, tensor: th.Tensor, src: int, tag: int, notify: queue.Queue[Any] | None = None,
             token: Any = None, checkpoint: bool = False) -> Pending:
        """Post a receive into ``tensor``; on completion ``token`` (default: the pending op) goes to ``notify``;
        ``checkpoint``: count it as checkpoint traffic."""
        pending = Pending(src, tag, tensor, checkpoint)
        callback = None if notify is None else (lambda: notify.put(pending if token is None else token))
        try:
            work = dist.irecv(tensor, src=src, tag=tag)
        except RuntimeError as error:
            pending.error = error
            pending.done.set()
            if callback is not None:
                callback()
            return pending
        _start_waiter(work, pending, callback)
        return pending

    def complete(self, pending: Pending) -> th.Tensor:
        """The received tensor of a finished receive, counted (and delayed by the link model); ``PeerLost`` if the
        operation failed."""
        if pending.error is not None:
            raise PeerLost(_first_line(pending.error))
        self._charge(self._recv_direction, pending.tensor.numel() * pending.tensor.element_size(),
                     pending.checkpoint)
        return pending.tensor


def _start_waiter(work: Any, pending: Pending, callback: Any) -> None:
    def wait() -> None:
        try:
            work.wait()
        except BaseException as error:  # reported to the caller through the pending op
            pending.error = error
        pending.done.set()
        if callback is not None:
            callback()

    threading.Thread(target=wait, name=f"p2p-{pending.peer}-{pending.tag}", daemon=True).start()


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__

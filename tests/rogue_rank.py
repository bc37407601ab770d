"""A rogue learner rank for the security tests: the package's own learner, whose outgoing messages are tampered
with on the wire from some iteration on.

As a program it joins a run as one learner rank (started with the same environment as the others)::

    python tests/rogue_rank.py MODE FROM_ITERATION -- <the run's sb3_lapg.torchrun arguments>

MODE is one of :data:`MODES`. In-process tests wrap any transport with :class:`RogueTransport` instead.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import sys
from typing import Any

import torch as th

from sb3_lapg.torchrun.auth import MessageAuth
from sb3_lapg.torchrun.protocol import TAG_PAYLOAD, TAG_REPORT, leading_iteration
from sb3_lapg.torchrun.transport import Pending

#: what the rogue does to its messages
MODES = {
    "nan_innovation": "the first value of every PAYLOAD is NaN",
    "timesteps": "every REPORT claims 10^12 timesteps",
    "iteration": "every REPORT names the next iteration instead of the one asked",
    "short_payload": "every PAYLOAD is 4 bytes short",
    "forged": "REPORT and PAYLOAD tags are made with a key that is not the run's secret",
    "upload_flag": "every REPORT's upload flag is flipped",
    "huge_innovation": "every PAYLOAD value is 3e38: finite, but θ's step overflows",
    "huge_1e20": "every PAYLOAD value is 1e20: finite, but Adam's second moment would overflow",
}
FORGED_KEY = b"not the run's secret, but long enough"


class RogueTransport:
    """Wraps a transport; from ``from_iteration`` on, tampers with the REPORTs and PAYLOADs it sends.

    :param inner: the real transport (``send``, ``recv``, ``complete``, ``traffic``).
    :param mode: one of :data:`MODES`.
    :param from_iteration: the first iteration whose messages are tampered with.
    :param auth: the run's authentication as this rank holds it (tampered messages are sealed again with it, so
        that only ``forged`` fails the tag check).
    :param rank: this rank.
    """

    def __init__(self, inner: Any, mode: str, from_iteration: int, auth: MessageAuth, rank: int) -> None:
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} is invalid: allowed {sorted(MODES)}")
        self.inner, self.mode, self.from_iteration = inner, mode, from_iteration
        self.auth, self.rank = auth, rank
        self.overhead = auth.overhead
        self.iteration = 0  # of the last REPORT sent (a PAYLOAD follows its REPORT)

    @property
    def traffic(self) -> Any:
        return self.inner.traffic

    def recv(self, *args: Any, **kwargs: Any) -> Pending:
        return self.inner.recv(*args, **kwargs)

    def complete(self, pending: Pending) -> th.Tensor:
        return self.inner.complete(pending)

    def send(self, tensor: th.Tensor, dst: int, tag: int, checkpoint: bool = False) -> Pending:
        message = tensor.detach().cpu().contiguous().view(-1).view(th.uint8).clone()
        if tag == TAG_REPORT:
            self.iteration = int(message[:8].clone().view(th.float64)[0])
        if self.iteration >= self.from_iteration and tag in (TAG_REPORT, TAG_PAYLOAD):
            message = self._tamper(message, tag)
        return self.inner.send(message, dst, tag, checkpoint=checkpoint)

    def _tamper(self, message: th.Tensor, tag: int) -> th.Tensor:
        body = message[: message.numel() - self.overhead].clone()
        if tag == TAG_REPORT and self.mode in ("timesteps", "iteration", "upload_flag"):
            fields = body.view(th.float64)
            if self.mode == "timesteps":
                fields[2] = 1e12
            elif self.mode == "iteration":
                fields[0] += 1
            else:
                fields[1] = 1.0 - fields[1]
        elif tag == TAG_PAYLOAD and self.mode == "nan_innovation":
            body[:4] = th.tensor([float("nan")], dtype=th.float32).view(th.uint8)
        elif tag == TAG_PAYLOAD and self.mode == "huge_innovation":
            body.view(th.float32)[:] = 3e38
        elif tag == TAG_PAYLOAD and self.mode == "huge_1e20":
            body.view(th.float32)[:] = 1e20
        elif tag == TAG_PAYLOAD and self.mode == "short_payload":
            body = body[:-4]
        if self.mode == "forged":
            tag_bytes = hmac.new(FORGED_KEY, body.numpy().tobytes(), hashlib.sha256).digest()
            return th.cat([body, th.frombuffer(bytearray(tag_bytes), dtype=th.uint8)])
        # a rogue that holds the secret seals its tampered message properly: the tag verifies, the fields do not
        return self.auth.seal(body, tag, self.rank, 0, leading_iteration(body) if tag == TAG_REPORT else self.iteration)


def main(argv: list[str]) -> int:
    """Play learner rank ``$RANK`` of the run described by the arguments after ``--``, tampering as told."""
    from sb3_lapg.torchrun.auth import read_secret
    from sb3_lapg.torchrun.cli import config_from_args, make_parser
    from sb3_lapg.torchrun.learner import Learner
    from sb3_lapg.torchrun.rendezvous import join_process_group
    from sb3_lapg.torchrun.runner import LearnerExit, LearnerLoop
    from sb3_lapg.torchrun.transport import CountingTransport

    mode, from_iteration, separator, *run_argv = argv
    assert separator == "--", "usage: rogue_rank.py MODE FROM_ITERATION -- <run arguments>"
    args = make_parser().parse_args(run_argv)
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    config = config_from_args(args, world - 1)
    th.set_num_threads(config.torch_threads)
    secret = read_secret(args.secret_file)
    auth = MessageAuth(secret)
    step = Learner(config, rank - 1)
    store = join_process_group(rank, 1800.0)
    transport = RogueTransport(CountingTransport(rank), mode, int(from_iteration), auth, rank)
    try:
        code = LearnerLoop(config, step, transport, step.rule_size, auth, store).run()
    except LearnerExit as stop:
        print(stop.message, file=sys.stderr, flush=True)
        code = stop.code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # as the real learner: no gloo teardown under pending operations


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

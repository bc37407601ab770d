"""Wire format of one iteration k between the controller (rank 0) and learner m (rank m + 1).

Per iteration and learner, point-to-point only (a collective cannot survive a dead rank under gloo):

===========  ==============  ======================================================  ==========================
message      direction       content                                                 bytes
===========  ==============  ======================================================  ==========================
HEADER       controller → m  k, flags, α, the rule's state (LAPG: the D recent        8 · (3 + R) + 4 · P
                             ‖θ^{k+1−d} − θ^{k−d}‖²), then θ^k
LAGGED       controller → m  only with ``FLAG_RESYNC``: the controller's ∇̂_m(θ̂_m)     4 · P
ANCHOR       controller → m  after LAGGED, only with ``innovation="same_sample"``:    4 · P
                             θ̂_m, the θ^k of m's last applied upload
REPORT       m → controller  k, the "I upload" flag, timesteps, mean return,         48
                             ‖δ∇_m^k‖² and the trigger's right-hand side
PAYLOAD      m → controller  only when m uploads: the innovation δ∇_m^k, encoded     B (4 · P for ``none``)
                             by the run's ``upload_codec``
RESTORE      controller → m  only with ``FLAG_RESTORE`` (a resumed run): learner m's  8 · S
                             local state from the checkpoint
LOCAL_STATE  m → controller  only with ``FLAG_CHECKPOINT``: m's local state after    8 · S
                             iteration k, for the checkpoint
===========  ==============  ======================================================  ==========================

B is the codec's upload size (:meth:`~sb3_lapg.common.codecs.UploadCodec.nbytes`: 4P for ``none``, 4 + 2P for
``fp16``, 4 + P for ``int8``, 4 + ⌈P/2⌉ for ``int4``). P is the number of actor parameters (θ), R the size of the
rule's state (D for LAPG, 0 for DistPG); θ and the
gradients travel in the policy's dtype (4 bytes for float32). S is the size of one learner's local state
(:meth:`~sb3_lapg.common.base_class.AggregatedPolicyGradient.local_state_vector`: with ``baseline="critic"`` its
critic's parameters, Adam's moments and step counts; with ``upload="window_mean"`` its window's gradient sum and
count; float64, so that float32 values travel exactly); RESTORE and LOCAL_STATE are checkpoint traffic, counted
apart from the gradient traffic (they never carry a gradient, and the ledger never sees them). A skipped upload
costs one 48-byte REPORT and no gradient bytes. Each message type has its own tag, and messages of one tag between
two ranks arrive in order, so a late message is recognised by the k it carries (REPORT) or by the REPORT it follows
(PAYLOAD, LOCAL_STATE).

With a shared secret (:mod:`~sb3_lapg.torchrun.auth`) every message is followed by its 32-byte HMAC tag.
:class:`Wire` seals and opens the messages and checks what can be checked from a message alone (its size,
finite values, the ranges of the REPORT fields); the controller's loop checks the rest (the iteration it asked).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_lapg.common.codecs import PayloadError, UploadCodec
from sb3_lapg.torchrun.auth import MessageAuth

TAG_HEADER = 1
TAG_LAGGED = 2
TAG_REPORT = 3
TAG_PAYLOAD = 4
TAG_LOCAL_STATE = 5
TAG_RESTORE = 6
TAG_ANCHOR = 7

FLAG_FORCE_UPLOAD = 1  # k = 1 of Algorithm 2: every learner uploads
FLAG_RESYNC = 2  # a LAGGED (and, same-sample innovation, an ANCHOR) message follows: the learner's ∇̂_m(θ̂_m)
#                 (and θ̂_m) are replaced by the controller's
FLAG_STOP = 4  # training is over: the learner exits
FLAG_CHECKPOINT = 8  # iteration k is checkpointed: after its REPORT (and PAYLOAD) the learner sends a LOCAL_STATE
FLAG_RESTORE = 16  # a RESTORE message follows (after LAGGED): the learner's local state is replaced by the checkpoint's
_CRITIC_FLAGS = FLAG_CHECKPOINT | FLAG_RESTORE
_ALL_FLAGS = FLAG_FORCE_UPLOAD | FLAG_RESYNC | FLAG_STOP | _CRITIC_FLAGS
#: iterations are float64 fields on the wire: integers up to 2**53 are exact
_MAX_ITERATION = 2**53

_HEADER_FIELDS = 3
_REPORT_FIELDS = 6
REPORT_NBYTES = 8 * _REPORT_FIELDS


@dataclass
class Header:
    """What the controller broadcasts at iteration k: θ^k and the inputs of the trigger's right-hand side.

    :param iteration: k (1-based).
    :param flags: ``FLAG_*`` bits.
    :param learning_rate: α^k.
    :param rule_state: float64 ``(R,)``, the controller-side state of the rule (LAPG: ``step_history``).
    :param theta: θ^k, ``(P,)``.
    """

    iteration: int
    flags: int
    learning_rate: float
    rule_state: np.ndarray
    theta: th.Tensor

    def with_flags(self, flags: int) -> Header:
        return Header(self.iteration, self.flags | flags, self.learning_rate, self.rule_state, self.theta)


@dataclass
class Report:
    """Learner m's answer at iteration k; ``uploaded`` says whether a PAYLOAD with δ∇_m^k follows.

    :param iteration: k the report is about.
    :param uploaded: the LAPG condition held (or the upload was forced).
    :param timesteps: environment steps sampled.
    :param mean_return: mean undiscounted episode return of the rollout.
    :param innovation_sq: ‖δ∇_m^k‖².
    :param threshold: the right-hand side of eq. (15) for learner m.
    """

    iteration: int
    uploaded: bool
    timesteps: int
    mean_return: float
    innovation_sq: float
    threshold: float


def header_nbytes(n_params: int, rule_size: int, dtype: th.dtype = th.float32) -> int:
    return 8 * (_HEADER_FIELDS + rule_size) + n_params * _itemsize(dtype)


def vector_nbytes(n_params: int, dtype: th.dtype = th.float32) -> int:
    """Bytes of a LAGGED, ANCHOR or PAYLOAD message."""
    return n_params * _itemsize(dtype)


def pack_header(header: Header) -> th.Tensor:
    """One ``uint8`` tensor: the float64 fields, then θ's raw bytes (exact, no conversion)."""
    fields = np.concatenate([[header.iteration, header.flags, header.learning_rate],
                             np.asarray(header.rule_state, dtype=np.float64)])
    head = th.from_numpy(fields.astype(np.float64)).view(th.uint8)
    return th.cat([head, header.theta.detach().cpu().contiguous().view(-1).view(th.uint8)])


def unpack_header(buffer: th.Tensor, rule_size: int, dtype: th.dtype = th.float32) -> Header:
    cut = 8 * (_HEADER_FIELDS + rule_size)
    fields = buffer[:cut].clone().view(th.float64).numpy()
    theta = buffer[cut:].clone().view(dtype)
    return Header(int(fields[0]), int(fields[1]), float(fields[2]), fields[_HEADER_FIELDS:].copy(), theta)


def pack_report(report: Report) -> th.Tensor:
    values = [report.iteration, float(report.uploaded), report.timesteps, report.mean_return,
              report.innovation_sq, report.threshold]
    return th.tensor(values, dtype=th.float64)


def unpack_report(buffer: th.Tensor) -> Report:
    v = buffer.tolist()
    return Report(int(v[0]), bool(v[1]), int(v[2]), float(v[3]), float(v[4]), float(v[5]))


def critic_nbytes(local_state_size: int) -> int:
    """Bytes of a LOCAL_STATE or RESTORE message: S float64 values."""
    return 8 * local_state_size


def _itemsize(dtype: th.dtype) -> int:
    return th.empty((), dtype=dtype).element_size()


# ------------------------------------------------------------------------------------- checked messages
class MessageError(ValueError):
    """A message that is malformed or out of range; its text says which field is wrong and how."""


def receive_buffer(nbytes: int) -> th.Tensor:
    """A receive buffer of ``nbytes`` bytes, every byte 0xFF.

    gloo accepts a message shorter than the posted buffer and leaves the rest of the buffer as it was. All-ones
    bytes are a NaN in every float dtype, so a short message shows up as non-finite values (or as a tag that does
    not verify) instead of as silently zero-padded data. A message longer than the buffer makes gloo abort the
    receiving process (see "Security" in ``docs/distributed.md``).
    """
    return th.full((nbytes,), 0xFF, dtype=th.uint8)


def leading_iteration(body: th.Tensor) -> int:
    """The k in the first float64 field of a HEADER or REPORT body; -1 when it is not an integer in range (the
    message is refused later, by its tag or by the field checks)."""
    if body.numel() < 8:
        return -1
    value = float(body[:8].clone().view(th.float64)[0])
    return int(value) if _is_iteration(value) else -1


def _is_iteration(value: float) -> bool:
    return math.isfinite(value) and value == int(value) and 1 <= value <= _MAX_ITERATION


def as_bytes(vector: th.Tensor) -> th.Tensor:
    """A tensor's raw bytes as a flat ``uint8`` tensor on the CPU (exact, no conversion)."""
    return vector.detach().cpu().contiguous().view(-1).view(th.uint8)


class Wire:
    """The messages of one run as they travel: packed, sealed with the run's :class:`MessageAuth` (an
    HMAC tag after each message when there is a secret) and, on receipt, opened and checked.

    Every ``open_*`` raises :class:`~sb3_lapg.torchrun.auth.AuthError` when the tag does not verify and
    :class:`MessageError` when the message is malformed: wrong size or dtype, non-finite values, fields out of
    range. Nothing is returned from a message that fails.

    :param auth: the run's authentication (without a secret, messages are exactly the unsealed format).
    :param n_params: P.
    :param rule_size: R.
    :param dtype: θ's dtype.
    :param n_steps: the steps one learner samples per iteration (the only valid REPORT ``timesteps``).
    :param local_state_size: S, the size of one learner's local state (0: the learners keep none, and a HEADER
        that asks for it is refused).
    :param codec: how a PAYLOAD is encoded (default: float32, the innovation's own bytes).
    """

    def __init__(self, auth: MessageAuth, n_params: int, rule_size: int, dtype: th.dtype, n_steps: int,
                 local_state_size: int = 0, codec: UploadCodec | None = None) -> None:
        self.auth = auth
        self.codec = codec if codec is not None else UploadCodec()
        self.payload_nbytes = (vector_nbytes(n_params, dtype) if self.codec.exact else self.codec.nbytes(n_params)) + (
            auth.overhead)
        self.local_state_size = local_state_size
        self.critic_nbytes = critic_nbytes(local_state_size) + auth.overhead
        self.n_params = n_params
        self.rule_size = rule_size
        self.dtype = dtype
        self.n_steps = n_steps
        self.header_nbytes = header_nbytes(n_params, rule_size, dtype) + auth.overhead
        self.vector_nbytes = vector_nbytes(n_params, dtype) + auth.overhead
        self.report_nbytes = REPORT_NBYTES + auth.overhead

    # ---- sending
    def seal_header(self, header: Header, receiver: int) -> th.Tensor:
        return self.auth.seal(pack_header(header), TAG_HEADER, 0, receiver, header.iteration)

    def seal_vector(self, vector: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """A LAGGED (``kind=TAG_LAGGED``), ANCHOR (``TAG_ANCHOR``) or PAYLOAD (``TAG_PAYLOAD``) message of
        iteration k."""
        return self.auth.seal(as_bytes(vector), kind, sender, receiver, iteration)

    def seal_payload(self, innovation: th.Tensor, encoded: th.Tensor | None, sender: int, iteration: int) -> th.Tensor:
        """A PAYLOAD of iteration k: ``encoded`` (the codec's bytes of ``innovation``, from the learner's decision),
        or without a codec the innovation's own bytes."""
        if self.codec.exact:
            return self.seal_vector(innovation, TAG_PAYLOAD, sender, 0, iteration)
        if encoded is None or encoded.dtype != th.uint8 or encoded.numel() != self.codec.nbytes(self.n_params):
            nbytes = self.codec.nbytes(self.n_params)
            raise ValueError(f"an {self.codec.name} PAYLOAD needs the encoded upload ({nbytes} bytes)")
        return self.auth.seal(encoded.contiguous(), TAG_PAYLOAD, sender, 0, iteration)

    def seal_report(self, report: Report, sender: int) -> th.Tensor:
        return self.auth.seal(as_bytes(pack_report(report)), TAG_REPORT, sender, 0, report.iteration)

    def seal_local_state(self, state: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """A LOCAL_STATE (``kind=TAG_LOCAL_STATE``, learner → controller) or RESTORE (``TAG_RESTORE``) message of
        iteration k: a float64 local state's raw bytes."""
        if state.dtype != th.float64 or tuple(state.shape) != (self.local_state_size,):
            raise ValueError(f"a learner's local state must be float64 of shape ({self.local_state_size},); got "
                             f"{tuple(state.shape)} {state.dtype}")
        return self.auth.seal(as_bytes(state), kind, sender, receiver, iteration)

    # ---- receiving
    def _body(self, message: th.Tensor, nbytes: int, what: str) -> th.Tensor:
        if message.dtype != th.uint8 or message.dim() != 1 or message.numel() != nbytes:
            raise MessageError(f"{what} has shape {tuple(message.shape)} and dtype {message.dtype}, expected "
                               f"({nbytes},) uint8")
        return message

    def open_header(self, message: th.Tensor, receiver: int) -> Header:
        message = self._body(message, self.header_nbytes, "HEADER")
        body = self.auth.open(message, TAG_HEADER, 0, receiver, leading_iteration(message))
        fields = body[: 8 * (_HEADER_FIELDS + self.rule_size)].clone().view(th.float64).tolist()
        if leading_iteration(body) < 1 or not all(math.isfinite(x) for x in fields):
            raise MessageError("HEADER has a non-integer iteration or non-finite fields")
        if fields[1] != int(fields[1]) or int(fields[1]) & ~_ALL_FLAGS or fields[1] < 0:
            raise MessageError(f"HEADER has unknown flags {fields[1]!r}")
        if int(fields[1]) & _CRITIC_FLAGS and self.local_state_size == 0:
            raise MessageError("HEADER asks for a learner's local state, but the learners of this run keep none "
                               "(baseline is not 'critic' and upload is not 'window_mean')")
        header = unpack_header(body, self.rule_size, self.dtype)
        if not bool(th.isfinite(header.theta).all()):
            raise MessageError("HEADER's θ is not finite")
        return header

    def open_vector(self, message: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """The finite ``(P,)`` vector of a LAGGED, ANCHOR or PAYLOAD message of iteration k."""
        what = {TAG_PAYLOAD: "PAYLOAD", TAG_ANCHOR: "ANCHOR"}.get(kind, "LAGGED")
        message = self._body(message, self.vector_nbytes, what)
        vector = self.auth.open(message, kind, sender, receiver, iteration).clone().view(self.dtype)
        if not bool(th.isfinite(vector).all()):
            bad = int((~th.isfinite(vector)).sum())
            raise MessageError(f"{what} has {bad} non-finite value(s) of {vector.numel()}")
        return vector

    def open_payload(self, message: th.Tensor, sender: int, iteration: int) -> th.Tensor:
        """The finite ``(P,)`` innovation of a PAYLOAD of iteration k, decoded by the run's codec (a malformed code
        or scale is a :class:`MessageError`)."""
        if self.codec.exact:
            return self.open_vector(message, TAG_PAYLOAD, sender, 0, iteration)
        message = self._body(message, self.payload_nbytes, "PAYLOAD")
        body = self.auth.open(message, TAG_PAYLOAD, sender, 0, iteration)
        try:
            vector = self.codec.decode(body, self.n_params, self.dtype)
        except PayloadError as error:
            raise MessageError(f"PAYLOAD: {error}") from None
        if not bool(th.isfinite(vector).all()):
            raise MessageError(f"PAYLOAD decodes to {int((~th.isfinite(vector)).sum())} non-finite value(s)")
        return vector

    def open_local_state(self, message: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """The finite float64 ``(S,)`` local state of a LOCAL_STATE or RESTORE message of iteration k (its layout is
        checked by :meth:`~sb3_lapg.common.base_class.AggregatedPolicyGradient.check_local_state` where it is
        used)."""
        what = "LOCAL_STATE" if kind == TAG_LOCAL_STATE else "RESTORE"
        if self.local_state_size == 0:
            raise MessageError(f"a {what} message in a run whose learners keep no local state")
        message = self._body(message, self.critic_nbytes, what)
        state = self.auth.open(message, kind, sender, receiver, iteration).clone().view(th.float64)
        if not bool(th.isfinite(state).all()):
            bad = int((~th.isfinite(state)).sum())
            raise MessageError(f"{what} has {bad} non-finite value(s) of {state.numel()}")
        return state

    def open_report(self, message: th.Tensor, sender: int) -> Report:
        """A REPORT whose fields are in range: k an integer ≥ 1, the flag 0 or 1, ``timesteps`` equal to
        ``n_steps``, a finite mean return, a finite ‖δ∇_m‖² ≥ 0 and a threshold that is not NaN."""
        message = self._body(message, self.report_nbytes, "REPORT")
        body = self.auth.open(message, TAG_REPORT, sender, 0, leading_iteration(message))
        k, flag, timesteps, mean_return, innovation_sq, threshold = body.clone().view(th.float64).tolist()
        problems = []
        if not _is_iteration(k):
            problems.append(f"iteration {k!r} is not an integer >= 1")
        if flag not in (0.0, 1.0):
            problems.append(f"upload flag {flag!r} is not 0 or 1")
        if timesteps != self.n_steps:
            problems.append(f"timesteps {timesteps!r} differ from the {self.n_steps} steps a learner samples")
        if not math.isfinite(mean_return):
            problems.append(f"mean return {mean_return!r} is not finite")
        if not (math.isfinite(innovation_sq) and innovation_sq >= 0):
            problems.append(f"innovation_sq {innovation_sq!r} is not a finite number >= 0")
        if math.isnan(threshold):
            problems.append("threshold is NaN")
        if problems:
            raise MessageError("REPORT: " + "; ".join(problems))
        return Report(int(k), flag == 1.0, int(timesteps), mean_return, innovation_sq, threshold)

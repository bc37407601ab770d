"""Encoded uploads: what a learner's innovation δ∇_m^k costs on the wire (``upload_codec``), LAQ-style.

A codec turns one learner's ``(P,)`` innovation into bytes and back (Sun, Chen, Giannakis and Yang, "Communication-
efficient distributed learning via lazily aggregated quantized gradients", NeurIPS 2019):

- ``"none"``: float32, 4P bytes, exact (the paper's upload, bit for bit);
- ``"fp16"``: a float32 scale s = max_i ``|x_i|`` then x/s in IEEE half precision (round to nearest): 4 + 2P bytes. The
  scale keeps every entry in [−1, 1], so no gradient overflows half precision (whose largest value is 65504);
- ``"int8"`` / ``"int4"``: the scale s, then q_i ∈ {−L..L}, L = 127 / 7, with x_i ≈ q_i s / L: 4 + P or
  4 + ⌈P/2⌉ bytes (two's-complement bytes; nibbles q + 8, two per byte, low nibble first). Rounding
  ``"deterministic"`` (to nearest: ``|x_i − x̂_i| ≤ s/(2L)``) or ``"stochastic"`` (q_i = ⌊x_i L/s + U_i⌋ with
  U_i ~ U[0, 1): unbiased, E x̂_i = x_i, and ``|x_i − x̂_i| < s/L``).

Error feedback (the quantisation error is not lost) and the residual that a learner keeps are in
:class:`CodecState`; the rule (:mod:`sb3_lapg.common.rules`) decides what is encoded and tests the decoded vector,
the innovation the controller will actually receive. The rounding noise U is a pure function of (learner m, the
number of innovations it has encoded), so a torchrun learner draws what ``train()`` draws for it, and a resumed run
what the uninterrupted one drew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_lapg.validation import check_bool, check_choice, short

#: the encodings an upload may use
CODECS = ("none", "fp16", "int8", "int4")
#: how the integer codecs round
ROUNDINGS = ("stochastic", "deterministic")
#: the number of levels on each side of zero of the integer codecs
LEVELS = {"int8": 127, "int4": 7}
#: the first word of every rounding stream's seed (so that no other stream of the package shares it)
_STREAM = 0x5B3C0DEC
_SCALE_BYTES = 4
_FP16_MAX = 1.0


class PayloadError(ValueError):
    """An encoded upload that is malformed: wrong size, a scale that is not finite and ≥ 0, a code out of range."""


@dataclass(frozen=True)
class UploadCodec:
    """One encoding of uploads (see the module).

    :param name: one of :data:`CODECS`.
    :param rounding: one of :data:`ROUNDINGS` (used by ``"int8"`` and ``"int4"``; ``"fp16"`` rounds to nearest).
    """

    name: str = "none"
    rounding: str = "stochastic"

    def __post_init__(self) -> None:
        check_choice("upload_codec", self.name, CODECS)
        check_choice("codec_rounding", self.rounding, ROUNDINGS)

    @property
    def exact(self) -> bool:
        """Whether decode(encode(x)) is x (only ``"none"``)."""
        return self.name == "none"

    @property
    def needs_noise(self) -> bool:
        """Whether encoding draws rounding noise."""
        return self.name in LEVELS and self.rounding == "stochastic"

    def nbytes(self, n_params: int) -> int:
        """Bytes of one encoded upload of ``n_params`` entries."""
        if self.name == "none":
            return 4 * n_params
        if self.name == "fp16":
            return _SCALE_BYTES + 2 * n_params
        if self.name == "int8":
            return _SCALE_BYTES + n_params
        return _SCALE_BYTES + (n_params + 1) // 2

    def error_bound(self, scale: float) -> float:
        """The largest ``|x_i − x̂_i|`` for a vector whose largest ``|x_i|`` is ``scale`` (float32 rounding aside)."""
        if self.name == "none":
            return 0.0
        if self.name == "fp16":
            return scale * 2.0**-11  # half precision: 11 significant bits, values in [−1, 1] times the scale
        levels = LEVELS[self.name]
        return scale / levels if self.rounding == "stochastic" else scale / (2 * levels)

    # ------------------------------------------------------------------------------------------ encoding
    def encode(self, vector: th.Tensor, noise: th.Tensor | None = None) -> th.Tensor:
        """``(nbytes,)`` uint8: the encoded ``(P,)`` float32 ``vector``; ``noise``: ``(P,)`` float64 U[0, 1) draws
        (stochastic rounding only)."""
        x = vector.detach().to("cpu", th.float32).contiguous().view(-1)
        if self.name == "none":
            return x.view(th.uint8).clone()
        scale = x.abs().max() if x.numel() else th.zeros((), dtype=th.float32)
        head = scale.reshape(1).view(th.uint8)
        if self.name == "fp16":
            unit = x / scale if float(scale) > 0 else th.zeros_like(x)
            return th.cat([head, unit.to(th.float16).view(th.uint8)])
        levels = LEVELS[self.name]
        y = x.double() * (levels / float(scale)) if float(scale) > 0 else th.zeros(x.shape, dtype=th.float64)
        if self.needs_noise:
            if noise is None or noise.shape != x.shape:
                raise ValueError(f"stochastic rounding needs noise of shape {tuple(x.shape)}")
            q = th.floor(y + noise.double())
        else:
            q = th.round(y)
        q = q.clamp(-levels, levels).to(th.int64)  # |y| ≤ L already: only float noise at the bounds is clamped
        if self.name == "int8":
            return th.cat([head, q.to(th.int8).view(th.uint8)])
        nibbles = (q + 8).to(th.uint8)
        if nibbles.numel() % 2:
            nibbles = th.cat([nibbles, th.full((1,), 8, dtype=th.uint8)])  # a padding zero
        return th.cat([head, nibbles[0::2] | (nibbles[1::2] << 4)])

    def decode(self, payload: th.Tensor, n_params: int, dtype: th.dtype = th.float32) -> th.Tensor:
        """The ``(P,)`` vector of an encoded upload; :class:`PayloadError` if the payload is malformed."""
        expected = self.nbytes(n_params)
        if payload.dtype != th.uint8 or payload.dim() != 1 or payload.numel() != expected:
            raise PayloadError(f"an {self.name} upload of {n_params} entries is {expected} uint8 bytes; got shape "
                               f"{tuple(payload.shape)} {payload.dtype}")
        payload = payload.detach().cpu().contiguous()
        if self.name == "none":
            return payload.clone().view(th.float32).to(dtype)
        scale = float(payload[:_SCALE_BYTES].clone().view(th.float32)[0])
        if not (math.isfinite(scale) and scale >= 0):
            raise PayloadError(f"the upload's scale {scale!r} is not a finite number >= 0")
        body = payload[_SCALE_BYTES:].clone()
        if self.name == "fp16":
            unit = body.view(th.float16).to(th.float32)
            if not bool(th.isfinite(unit).all()) or bool((unit.abs() > _FP16_MAX).any()):
                raise PayloadError("an fp16 upload holds a value that is not finite or outside [-1, 1]")
            return (unit * scale).to(dtype)
        levels = LEVELS[self.name]
        if self.name == "int8":
            q = body.view(th.int8).to(th.int64)
        else:
            nibbles = th.stack([body & 0x0F, body >> 4], dim=1).reshape(-1).to(th.int64)
            if nibbles.numel() > n_params and int(nibbles[-1]) != 8:
                raise PayloadError("an int4 upload's padding nibble is not zero")
            q = nibbles[:n_params] - 8
        if bool((q.abs() > levels).any()):
            raise PayloadError(f"an {self.name} upload holds a code outside [-{levels}, {levels}]")
        return (q.double() * (scale / levels)).to(dtype)

    def roundtrip(self, vector: th.Tensor, noise: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """``(payload, decode(payload))`` of ``vector``: what is sent and what the controller will hold."""
        payload = self.encode(vector, noise)
        return payload, self.decode(payload, vector.numel(), vector.dtype).to(vector.device)


def rounding_noise(learner: int, encoded: int, n_params: int) -> th.Tensor:
    """``(P,)`` float64 U[0, 1) draws of learner ``learner``'s ``encoded``-th encoding (a pure function of both)."""
    seed = int(np.random.SeedSequence([_STREAM, int(learner), int(encoded)]).generate_state(1, np.uint64)[0])
    generator = th.Generator().manual_seed(seed % 2**63)
    return th.rand(n_params, generator=generator, dtype=th.float64)


def check_codec_options(upload_codec: object, codec_rounding: object, error_feedback: object) -> tuple[str, str, bool]:
    """The three codec hyper-parameters, checked (``ValueError`` naming the argument)."""
    name = check_choice("upload_codec", upload_codec, CODECS)
    rounding = check_choice("codec_rounding", codec_rounding, ROUNDINGS)
    try:
        feedback = check_bool("error_feedback", error_feedback)
    except ValueError:
        raise ValueError(f"error_feedback={short(error_feedback)} is invalid: it must be True or False") from None
    return name, rounding, feedback


class CodecState:
    """Each learner's side of an encoded upload: its residual and its count of encodings (learner-local state).

    The residual r_m is what the controller's copy lacks of learner m's last upload u_m^last:
    r_m = u_m^last − ∇̂_m(θ̂_m) (the controller's copy is the sum of the decoded innovations). With error feedback
    the learner encodes p = u_m − ∇̂_m(θ̂_m) = (u_m − u_m^last) + r_m, its new innovation plus the error not yet
    delivered, so the controller's copy never drifts from the uploads by more than one quantisation error; without
    it, p = u_m − u_m^last and the errors add up in r_m (a random walk, or a drift with deterministic rounding).
    Either way, when m uploads, r_m ← (u_m − ∇̂_m(θ̂_m)) − p̂ (the controller's copy becomes ∇̂_m(θ̂_m) + p̂), where
    p̂ = decode(encode(p)).

    :param rows: the learners whose state this holds.
    :param n_params: P.
    :param fill: the initial value; NaN marks "not restored yet" when a trained model's file is read.
    """

    def __init__(self, rows: int, n_params: int, device: th.device | str = "cpu", fill: float = 0.0) -> None:
        self.residual = th.full((rows, n_params), fill, dtype=th.float64, device=device)
        self.encoded = th.full((rows,), fill, dtype=th.float64, device=device)

    def encode(self, codec: UploadCodec, innovations: th.Tensor, learners: np.ndarray,
               error_feedback: bool) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Encode every row's innovation ``(K, P)`` (relative to the controller's copy).

        :return: ``(p, payloads (K, nbytes) uint8, p̂ (K, P))``: what was encoded, its bytes and its decoded value.
        """
        p = innovations if error_feedback else innovations - self.residual.to(innovations.dtype)
        payloads, decoded = [], []
        for row, learner in enumerate(learners):
            noise = rounding_noise(int(learner), int(self.encoded[row]), p.shape[1]) if codec.needs_noise else None
            payload, value = codec.roundtrip(p[row], noise)
            payloads.append(payload)
            decoded.append(value)
        self.encoded += 1.0
        return p, th.stack(payloads), th.stack(decoded)

    def commit(self, uploaded: np.ndarray, innovations: th.Tensor, decoded: th.Tensor) -> None:
        """After the decision: the learners that uploaded keep what the controller's copy now lacks of their upload,
        ``innovations − decoded`` (``innovations`` relative to the copy before this upload, as given to
        :meth:`encode`)."""
        mask = th.as_tensor(np.asarray(uploaded, dtype=bool), device=self.residual.device)
        self.residual[mask] = (innovations.double() - decoded.double()).to(self.residual.device)[mask]

    def snapshot(self) -> tuple[th.Tensor, th.Tensor]:
        return self.residual.clone(), self.encoded.clone()

    def restore(self, snapshot: tuple[th.Tensor, th.Tensor]) -> None:
        self.residual, self.encoded = snapshot

    def vector(self, row: int) -> th.Tensor:
        """Row ``row`` as float64 ``(P + 1,)``: the residual, then the count of encodings."""
        return th.cat([self.residual[row].detach().cpu().double(),
                       self.encoded[row].detach().cpu().double().reshape(1)])

    @staticmethod
    def check_vector(vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless ``vector`` (finite, checked by the caller) can be one row's codec state."""
        count = float(vector[-1])
        if count != round(count) or not 0 <= count <= 2.0**53:
            raise ValueError(f"the learner's count of encoded uploads {count} is not an integer in [0, 2**53]")

    def load_vector(self, vector: th.Tensor, row: int) -> None:
        self.residual[row] = vector[:-1].to(self.residual.device, self.residual.dtype)
        self.encoded[row] = vector[-1].to(self.encoded.device, self.encoded.dtype)

    def check_loaded(self, where: str) -> None:
        """After a file was read: ``ValueError`` naming ``where`` if the state is missing or invalid."""
        if th.isnan(self.encoded).any() or th.isnan(self.residual).any():
            raise ValueError(f"{where} has trained with an upload_codec but lacks the learners' quantisation "
                             "residuals (pytorch_variables.pth); it cannot be resumed")
        counts = self.encoded
        if not (bool(th.isfinite(self.residual).all()) and bool(((counts >= 0) & (counts == counts.round())).all())):
            raise ValueError(f"{where} holds invalid quantisation residuals (a non-finite residual, or a count that "
                             "is not an integer >= 0); it cannot be loaded")

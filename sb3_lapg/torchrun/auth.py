"""Message authentication with an optional shared secret: an HMAC-SHA256 tag on every message.

With a secret, each message is ``body + tag``, where the 32-byte tag is ``HMAC-SHA256(secret, context + body)``
and ``context`` binds the message to its type, its sender and receiver rank, the iteration it belongs to and the
torchrun restart attempt. So a message cannot be altered, forged without the secret, or replayed to another rank,
as another message type, at another iteration or in another restart attempt of the same run. The receiver checks
the tag with :func:`hmac.compare_digest`. Nothing is encrypted (see "Security" in ``docs/distributed.md``).

Without a secret, messages are sent as they are: the wire format and the byte counts are those of
:mod:`~sb3_lapg.torchrun.protocol`.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct

import torch as th

#: environment variable holding the shared secret (``--secret-file`` takes precedence)
SECRET_ENV = "SB3_LAPG_SECRET"
#: bytes an HMAC-SHA256 tag adds to every message
TAG_NBYTES = 32
#: the shortest secret accepted, in bytes (HMAC-SHA256's output size: a shorter key is easier to guess)
MIN_SECRET_NBYTES = 16
#: the longest secret file read, in bytes (``--secret-file /dev/zero`` is refused, not read into memory)
MAX_SECRET_FILE_NBYTES = 4096
_DOMAIN = b"sb3_lapg.torchrun/v1"


class AuthError(ValueError):
    """A message's tag did not verify: it was altered, or its sender does not hold the run's secret."""


def read_secret(secret_file: str | None, environ: dict[str, str] | None = None) -> bytes | None:
    """The run's shared secret: the contents of ``secret_file`` (one trailing newline dropped), else the value of
    ``$SB3_LAPG_SECRET``, else ``None`` (no authentication).

    :raises ValueError: the file cannot be read or is longer than :data:`MAX_SECRET_FILE_NBYTES`, or the secret
        (from the file or a set but empty ``$SB3_LAPG_SECRET``) is shorter than :data:`MIN_SECRET_NBYTES`.
    """
    environ = os.environ if environ is None else environ
    if secret_file is not None:
        try:
            with open(secret_file, "rb") as file:
                secret = file.read(MAX_SECRET_FILE_NBYTES + 1)
        except OSError as error:
            raise ValueError(f"--secret-file {secret_file!r} cannot be read: {error.strerror}") from None
        if len(secret) > MAX_SECRET_FILE_NBYTES:
            raise ValueError(f"--secret-file {secret_file!r} is invalid: it holds more than "
                             f"{MAX_SECRET_FILE_NBYTES} bytes; a secret is a short random string (e.g. 64 hex digits)")
        secret, source = secret.removesuffix(b"\n").removesuffix(b"\r"), f"--secret-file {secret_file!r}"
    elif SECRET_ENV in environ:  # set but empty is a mistake, never "no authentication"
        secret, source = environ[SECRET_ENV].encode(), f"${SECRET_ENV}"
    else:
        return None
    if len(secret) < MIN_SECRET_NBYTES:
        raise ValueError(f"{source} is invalid: the secret has {len(secret)} bytes, it needs at least "
                         f"{MIN_SECRET_NBYTES} (e.g. python -c 'import secrets; print(secrets.token_hex(32))')")
    return secret


class MessageAuth:
    """Seals and opens messages of one run (both are the identity without a secret).

    :param secret: the shared secret (``None``: no authentication, no extra bytes).
    :param attempt: the torchrun restart attempt (``TORCHELASTIC_RESTART_COUNT``), so that messages of one attempt
        are refused in another.
    """

    def __init__(self, secret: bytes | None, attempt: int = 0) -> None:
        self._key = secret
        self.attempt = attempt

    @property
    def enabled(self) -> bool:
        return self._key is not None

    def proof(self) -> bytes:
        """What the controller publishes in the rendezvous store so that a learner can tell, before any message,
        whether it holds the same secret: ``b"none"`` without one, else an HMAC of a fixed text (of its own domain,
        so it is no message's tag)."""
        if self._key is None:
            return b"none"
        return b"hmac:" + hmac.new(self._key, _DOMAIN + b"/secret-check", hashlib.sha256).hexdigest().encode()

    def mismatch(self, controllers: bytes) -> str | None:
        """Why this learner cannot talk to a controller that published ``controllers`` (:meth:`proof`); ``None``:
        it can."""
        mine = self.proof()
        if hmac.compare_digest(mine, controllers):
            return None
        if controllers == b"none":
            return (f"the controller runs without a secret but this learner has one (--secret-file or "
                    f"${SECRET_ENV}): start every rank with the same secret, or none")
        if mine == b"none":
            return (f"the controller authenticates messages with a secret but this learner has none: pass the same "
                    f"--secret-file or ${SECRET_ENV} to every rank")
        return "this learner's secret differs from the controller's: pass the same --secret-file or " \
               f"${SECRET_ENV} to every rank"

    @property
    def overhead(self) -> int:
        """Extra bytes per message."""
        return TAG_NBYTES if self._key is not None else 0

    def _tag(self, key: bytes, body: bytes, kind: int, sender: int, receiver: int, iteration: int) -> bytes:
        context = _DOMAIN + struct.pack(">qqqqq", self.attempt, kind, sender, receiver, iteration)
        return hmac.new(key, context + body, hashlib.sha256).digest()

    def seal(self, body: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """``body`` (``uint8``) followed by its tag.

        :param kind: the message's ``TAG_*`` of :mod:`~sb3_lapg.torchrun.protocol`.
        :param iteration: k of the iteration the message belongs to.
        """
        if self._key is None:
            return body
        body = body.contiguous()
        tag = self._tag(self._key, body.numpy().tobytes(), kind, sender, receiver, iteration)
        return th.cat([body, th.frombuffer(bytearray(tag), dtype=th.uint8)])

    def open(self, message: th.Tensor, kind: int, sender: int, receiver: int, iteration: int) -> th.Tensor:
        """The body of a sealed ``message`` (``uint8``) whose tag verifies; :class:`AuthError` otherwise."""
        if self._key is None:
            return message
        if message.numel() < TAG_NBYTES:
            raise AuthError(f"the message has {message.numel()} bytes, fewer than its {TAG_NBYTES}-byte tag")
        body, tag = message[:-TAG_NBYTES], message[-TAG_NBYTES:].numpy().tobytes()
        expected = self._tag(self._key, body.contiguous().numpy().tobytes(), kind, sender, receiver, iteration)
        if not hmac.compare_digest(tag, expected):
            raise AuthError("its HMAC tag does not verify (a different secret, or an altered or replayed message)")
        return body

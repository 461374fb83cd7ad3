"""How ``mmteleop up`` knows that the server on its port is the child it started,
and how that child knows that ``up`` is still there (docs/security.md, "``up`` and
its processes").

Proof of the child
------------------
``up`` makes a fresh random nonce (:func:`new_nonce`) and hands it to its child in
the environment (:data:`NONCE_ENV`; never on the command line, which every local
user can read with ``ps``). ``GET /health?challenge=C`` of a server started with a
nonce answers ``proof`` = :func:`health_proof` (nonce, C, D): an HMAC-SHA256 keyed
with the nonce over the challenge and D, the digest of the server's token hashes
(:func:`tokens_digest`). ``up`` sends a challenge of its own, then hashes the tokens
it read from the token file and checks the proof. So

* a foreign server on the port cannot answer (it does not know the nonce), and
  ``up`` gives none of its tokens to it;
* a token file that is not the one this child wrote (a stale one, another run's)
  gives another digest, and the proof fails;
* whoever polls ``/health`` learns an HMAC of a challenge of their choosing, which
  tells nothing about the nonce or the tokens.

Watching the parent
-------------------
``up`` also passes its child the read end of a pipe whose write end only ``up``
holds (:data:`PARENT_FD_ENV`). However ``up`` ends, even by ``SIGKILL``, the kernel
closes the write end and the child's read returns end-of-file:
:func:`watch_parent` then calls its callback (the server stops itself as on
``SIGTERM``). Unlike ``PR_SET_PDEATHSIG`` this works on every POSIX system and has
no window between the fork and the watch.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import secrets
import threading
from collections.abc import Callable, Mapping

__all__ = [
    "CHALLENGE_PATTERN",
    "NONCE_ENV",
    "PARENT_FD_ENV",
    "health_proof",
    "new_challenge",
    "new_nonce",
    "parent_fd",
    "proof_matches",
    "tokens_digest",
    "watch_parent",
]

NONCE_ENV = "MMTELEOP_LAUNCH_NONCE"
"""The environment variable that carries ``up``'s nonce to its server child."""

PARENT_FD_ENV = "MMTELEOP_PARENT_FD"
"""The environment variable naming the child's end of the parent pipe (a descriptor)."""

CHALLENGE_PATTERN = r"^[0-9a-f]{32,128}$"
"""A challenge is 16 to 64 random bytes, hex-encoded."""

_DOMAIN = b"mmteleop-health-proof-v1"


def new_nonce() -> str:
    """A fresh 256-bit secret, hex-encoded."""
    return secrets.token_hex(32)


def new_challenge() -> str:
    """A fresh 128-bit challenge, hex-encoded (matches :data:`CHALLENGE_PATTERN`)."""
    return secrets.token_hex(16)


def tokens_digest(token_hashes: Mapping[str, str]) -> str:
    """SHA-256 of the parties' token hashes, in a canonical order (name -> hash)."""
    canon = json.dumps(dict(sorted(token_hashes.items())), separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()


def health_proof(nonce: str, challenge: str, digest: str) -> str:
    """HMAC-SHA256(nonce, domain | challenge | token digest), hex-encoded.

    Raises:
        ValueError: ``nonce`` is empty (a server without a nonce proves nothing).
    """
    if not nonce:
        raise ValueError("health_proof: empty nonce")
    msg = b"\0".join((_DOMAIN, challenge.encode(), digest.encode()))
    return hmac.new(nonce.encode(), msg, hashlib.sha256).hexdigest()


def proof_matches(expected: str, got: object) -> bool:
    """Constant-time comparison of a proof with what a server answered."""
    return isinstance(got, str) and hmac.compare_digest(expected, got)


def parent_fd(environ: Mapping[str, str] | None = None) -> int | None:
    """The parent pipe's descriptor from :data:`PARENT_FD_ENV`, or None if unset.

    Raises:
        ValueError: the variable is set but is not a non-negative integer.
    """
    raw = (os.environ if environ is None else environ).get(PARENT_FD_ENV)
    if raw is None or raw == "":
        return None
    if not raw.isdigit():
        raise ValueError(f"{PARENT_FD_ENV} = {raw!r}: not a file descriptor number")
    return int(raw)


def watch_parent(fd: int, on_gone: Callable[[], None]) -> threading.Thread:
    """Call ``on_gone`` (once, from a daemon thread) when the pipe ``fd`` reaches EOF.

    Anything written to the pipe is ignored; only its closing counts.
    """

    def wait() -> None:
        try:
            while os.read(fd, 64):
                pass
        except OSError:
            pass  # a closed or bad descriptor: the parent is as good as gone
        finally:
            with contextlib.suppress(OSError):
                os.close(fd)
        on_gone()

    t = threading.Thread(target=wait, name="mmteleop-parent-watch", daemon=True)
    t.start()
    return t


"""WebSocket frames of the live server: the envelope around the shared messages.

Direction client -> server:

- ``auth``: the first frame, with a ``token`` or a short-lived ``ticket`` (from
  ``POST /auth/ticket``); tokens never travel in a URL.
- ``send``: one protocol message (``msg``, a :data:`mmteleop.messages.Message`) for
  party ``dst`` (``S``, an object, or another console: relayed); an ``id`` asks
  for an ``ack`` once the message is in the session log.
- ``sync``: a time-sync probe; the server answers ``sync_reply`` with its receive
  and reply stamps (NTP-style, :mod:`mmteleop.timesync`).
- ``estop`` / ``reset``: latch or clear the emergency stop on every arm.

The protocol has a version (:data:`PROTOCOL_VERSION`): the ``auth`` frame carries
the client's and the ``welcome`` frame the server's. A server refuses a client of
another version at the door (an ``error`` frame with code ``protocol_version``
naming both versions, then close code 4426), before it accepts any other frame;
a client refuses a ``welcome`` of another version the same way. A client that
sends no version speaks version 1, the protocol before the field existed.

Direction server -> client: ``welcome`` (after auth), ``deliver`` (a message from
party ``src``, after the link's emulated delay), ``ack``, ``error`` (what was
refused and why; the connection stays open), ``sync_reply`` and ``notice``
(e-stop, reset, who did it).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from mmteleop.messages.base import BaseMessage, PartyId

PROTOCOL_VERSION = 1
"""Version of this frame protocol and the message models it carries (their ``version``);
raised whenever a change makes old and new parties misunderstand each other."""
PROTOCOL_CLOSE = 4426
"""WebSocket close code after a protocol-version refusal (as HTTP 426 Upgrade Required)."""


def version_mismatch(client: int, server: int) -> str:
    """The one line both sides print when their protocol versions differ."""
    return (
        f"protocol version mismatch: the client speaks version {client}, "
        f"the server version {server}; install the same mmteleop release on both"
    )


class _Frame(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class AuthFrame(_Frame):
    """Client -> server, first frame: who is connecting."""

    type: Literal["auth"] = "auth"
    token: str | None = Field(default=None, max_length=256, description="Operator token.")
    ticket: str | None = Field(default=None, max_length=256, description="Ticket from REST.")
    version: int = Field(default=1, ge=0, le=1_000_000,
                         description="The client's protocol version (absent: 1).")  # fmt: skip


class SendFrame(_Frame):
    """Client -> server: a protocol message for party ``dst``."""

    type: Literal["send"] = "send"
    dst: PartyId = Field(description="Receiving party: 'S', an object or a console.")
    msg: dict[str, Any] = Field(description="The message (validated by the shared models).")
    id: int | None = Field(default=None, ge=0, description="Ask for an ack with this id.")


class SyncFrame(_Frame):
    """Client -> server: time-sync probe sent at client time ``t1`` [s]."""

    type: Literal["sync"] = "sync"
    t1: float = Field(allow_inf_nan=False, description="Client send time [s, client clock].")


class EstopFrame(_Frame):
    """Client -> server: latch the emergency stop on every arm."""

    type: Literal["estop"] = "estop"
    reason: str = Field(default="", max_length=500)


class ResetFrame(_Frame):
    """Client -> server: clear a latched emergency stop."""

    type: Literal["reset"] = "reset"


ClientFrame = Annotated[
    AuthFrame | SendFrame | SyncFrame | EstopFrame | ResetFrame, Field(discriminator="type")
]
CLIENT_FRAME: TypeAdapter[ClientFrame] = TypeAdapter(ClientFrame)


def kind_of(msg: BaseMessage) -> str:
    """The ``kind`` of a message model."""
    return str(getattr(msg, "kind", type(msg).__name__))


def welcome(console: str, role: str, now: float, info: dict[str, Any]) -> dict[str, Any]:
    """Server -> client after a good ``auth``."""
    return {
        "type": "welcome",
        "console_id": console,
        "role": role,
        "t": now,
        "protocol_version": PROTOCOL_VERSION,
        **info,
    }


def deliver(src: str, msg_json: str, t_sent: float, t_due: float) -> str:
    """Server -> client: message ``msg_json`` from ``src``, sent ``t_sent``, due ``t_due``."""
    return (
        f'{{"type":"deliver","src":"{src}","t_sent":{t_sent!r},"t_due":{t_due!r},"msg":{msg_json}}}'
    )


def error(
    code: str, detail: str, *, status: int = 400, field: str | None = None, id: int | None = None
) -> dict[str, Any]:
    """Server -> client: a refused frame; the connection stays open."""
    return {
        "type": "error",
        "code": code,
        "status": status,
        "field": field,
        "detail": detail,
        "id": id,
    }

"""The message union and its JSON codec.

``decode`` accepts any message whose ``kind`` is known and raises
:class:`mmteleop.errors.MessageError` naming the offending field otherwise.
"""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from pydantic import Field, TypeAdapter, ValidationError
from pydantic_core import ErrorDetails

from mmteleop.errors import MessageError
from mmteleop.messages.base import BaseMessage
from mmteleop.messages.commands import (
    Command,
    CommandSequence,
    ExecutionReport,
    PredictedTrajectory,
)
from mmteleop.messages.delay import DelayEcho, DelayProbe, DelayRow
from mmteleop.messages.groups import (
    Assignment,
    Group,
    GroupRoles,
    GroupTable,
    SubtaskSchedule,
)
from mmteleop.messages.operation import (
    Deny,
    Grant,
    OperationRequest,
    Permission,
    Queued,
    Release,
    Released,
)
from mmteleop.messages.rejection import Rejection
from mmteleop.messages.state import StateSample

Message = Annotated[
    Command
    | CommandSequence
    | StateSample
    | PredictedTrajectory
    | ExecutionReport
    | OperationRequest
    | Permission
    | Grant
    | Deny
    | Queued
    | Release
    | Released
    | Group
    | GroupTable
    | GroupRoles
    | Assignment
    | SubtaskSchedule
    | DelayProbe
    | DelayEcho
    | DelayRow
    | Rejection,
    Field(discriminator="kind"),
]
"""Any message that crosses a link, told apart by its ``kind`` field."""

MESSAGE_TYPES: tuple[type[BaseMessage], ...] = (
    Command,
    CommandSequence,
    StateSample,
    PredictedTrajectory,
    ExecutionReport,
    OperationRequest,
    Permission,
    Grant,
    Deny,
    Queued,
    Release,
    Released,
    Group,
    GroupTable,
    GroupRoles,
    Assignment,
    SubtaskSchedule,
    DelayProbe,
    DelayEcho,
    DelayRow,
    Rejection,
)
"""Every model in :data:`Message`, in the union's order."""

_ADAPTER: TypeAdapter[Message] = TypeAdapter(Message)

M = TypeVar("M", bound=BaseMessage)


def encode(msg: BaseMessage) -> str:
    """JSON text of ``msg``.

    Raises:
        MessageError: ``msg`` is not one of :data:`MESSAGE_TYPES`.
    """
    if not isinstance(msg, MESSAGE_TYPES):
        raise MessageError(
            f"cannot encode {type(msg).__name__}: not a message model; "
            f"expected one of {', '.join(t.__name__ for t in MESSAGE_TYPES)}"
        )
    return msg.model_dump_json()


def decode(text: str | bytes) -> Message:
    """The message in JSON ``text``, validated.

    Raises:
        MessageError: ``text`` is not JSON, has an unknown or missing ``kind``, or a
            field fails validation; the error names the field.
    """
    try:
        return _ADAPTER.validate_json(text)
    except ValidationError as exc:
        raise _message_error(exc) from exc


def decode_as(text: str | bytes, model: type[M]) -> M:
    """Decode ``text`` and require it to be a ``model``.

    Raises:
        MessageError: as :func:`decode`, or the message is of another kind.
    """
    msg = decode(text)
    if not isinstance(msg, model):
        expected = model.model_fields["kind"].default
        raise MessageError(
            f"kind: expected {expected!r}, got {msg.kind!r}", field="kind", error_type="kind"
        )
    return msg


def message_schema() -> dict[str, Any]:
    """JSON schema of :data:`Message` (for docs and OpenAPI)."""
    return _ADAPTER.json_schema()


def _field_path(loc: tuple[int | str, ...]) -> str:
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else part)
    return path


def _describe(err: ErrorDetails) -> tuple[str | None, str, str]:
    """(field path, message kind, text) of one pydantic error."""
    loc = tuple(err["loc"])
    if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
        return "kind", "message", err["msg"]
    if err["type"] == "json_invalid":
        return None, "message", f"not valid JSON ({err['msg']})"
    kind, rest = (str(loc[0]), loc[1:]) if loc else ("message", ())
    return (_field_path(rest) or None), kind, err["msg"]


def _message_error(exc: ValidationError) -> MessageError:
    errors = exc.errors(include_url=False)
    parts = []
    for err in errors:
        field, kind, text = _describe(err)
        parts.append(f"invalid {kind}: {field}: {text}" if field else f"invalid {kind}: {text}")
    first_field, _, _ = _describe(errors[0])
    return MessageError("; ".join(parts), field=first_field, error_type=errors[0]["type"])

"""Typed, versioned messages for everything that crosses a link.

Every model is a frozen pydantic model with ``version == 1`` and a ``kind``
discriminator; its docstring says its direction. Times are seconds in the common
time base, angles radians. :func:`encode`/:func:`decode` turn them into JSON and
back, raising :class:`mmteleop.errors.MessageError` on bad input.
"""

from mmteleop.messages.base import BaseMessage, PartyId, SeqId
from mmteleop.messages.codec import (
    MESSAGE_TYPES,
    Message,
    decode,
    decode_as,
    encode,
    message_schema,
)
from mmteleop.messages.commands import (
    Command,
    CommandSequence,
    ExecutionReport,
    ExecutionStatus,
    PredictedTrajectory,
)
from mmteleop.messages.delay import DelayEcho, DelayProbe, DelayRow
from mmteleop.messages.groups import (
    Assignment,
    Group,
    GroupKind,
    GroupRole,
    GroupRoles,
    GroupTable,
    SubtaskSchedule,
)
from mmteleop.messages.operation import (
    Deny,
    DenyReason,
    Grant,
    OperationRequest,
    Permission,
    Queued,
    Release,
    Released,
    ReleaseReason,
)
from mmteleop.messages.rejection import Rejection, RejectReason
from mmteleop.messages.state import StateSample

__all__ = [
    "MESSAGE_TYPES",
    "Assignment",
    "BaseMessage",
    "Command",
    "CommandSequence",
    "DelayEcho",
    "DelayProbe",
    "DelayRow",
    "Deny",
    "DenyReason",
    "ExecutionReport",
    "ExecutionStatus",
    "Grant",
    "Group",
    "GroupKind",
    "GroupRole",
    "GroupRoles",
    "GroupTable",
    "Message",
    "OperationRequest",
    "PartyId",
    "Permission",
    "PredictedTrajectory",
    "Queued",
    "RejectReason",
    "Rejection",
    "Release",
    "ReleaseReason",
    "Released",
    "SeqId",
    "StateSample",
    "SubtaskSchedule",
    "decode",
    "decode_as",
    "encode",
    "message_schema",
]

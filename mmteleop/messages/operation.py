"""Operation requests and the node's answers (Eqs. 17-19).

A console asks to operate objects of its group; the node grants (with the states of
all other groups' objects), denies, or queues the request; the console releases, or
the node takes the permission back.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import BaseMessage, Finite, PartyId, check_unique
from mmteleop.messages.state import StateSample


class OperationRequest(BaseMessage):
    """A console's request to operate objects of its group (delta_i entry).

    Direction: console -> node (an auxiliary's goes via its primary, Eqs. 17-19).
    """

    kind: Literal["operation_request"] = "operation_request"
    console_id: PartyId = Field(description="Console that wants to operate.")
    group_id: str = Field(min_length=1, description="Group the objects belong to.")
    object_ids: list[PartyId] = Field(min_length=1, description="Objects to operate, unique.")
    t_s: Finite = Field(description="Time the console sent the request [s].")

    @model_validator(mode="after")
    def _unique(self) -> OperationRequest:
        check_unique("object_ids", self.object_ids)
        return self


class Grant(BaseMessage):
    """Permission to operate, with the state data the console reloads its model from.

    Direction: node -> console.
    """

    kind: Literal["grant"] = "grant"
    console_id: PartyId = Field(description="Console that may now operate.")
    group_id: str = Field(min_length=1, description="Group of the granted objects.")
    object_ids: list[PartyId] = Field(min_length=1, description="Objects granted, unique.")
    t_s: Finite = Field(description="Time the node issued the grant [s]; the lease starts here.")
    lease_s: float = Field(
        gt=0.0, allow_inf_nan=False, description="Lease duration [s] from t_s; renew or lose it."
    )
    states: list[StateSample] = Field(
        default=[], description="Latest states of all other groups' objects (monitoring)."
    )

    @model_validator(mode="after")
    def _unique(self) -> Grant:
        check_unique("object_ids", self.object_ids)
        return self

    @property
    def t_lease_end(self) -> float:
        """Time the lease ends unless renewed [s]."""
        return self.t_s + self.lease_s


class DenyReason(StrEnum):
    """Why the node refused an operation request."""

    NOT_IN_GROUP = "not_in_group"
    """The console is not a member of the requested group in the current sub-task."""
    OBJECTS_NOT_IN_GROUP = "objects_not_in_group"
    """Some requested objects are not in the requested group."""
    OBSERVER = "observer"
    """The console is an observer of its MM/SS group (Eq. 20) and may not command."""
    NOT_PRIMARY = "not_primary"
    """An auxiliary asked the node directly; its requests go through the primary."""
    NO_SUBTASK = "no_subtask"
    """No sub-task window is active at the request time."""
    ALREADY_GRANTED = "already_granted"
    """The console already holds a grant for these objects."""
    ESTOPPED = "estopped"
    """The system is emergency-stopped; nobody may operate."""


class Deny(BaseMessage):
    """A refused operation request.

    Direction: node -> console.
    """

    kind: Literal["deny"] = "deny"
    console_id: PartyId = Field(description="Console whose request is refused.")
    group_id: str = Field(min_length=1, description="Group that was requested.")
    reason: DenyReason = Field(description="Machine-readable reason code.")
    detail: str = Field(description="Human-readable explanation for the operator.")
    t_s: Finite = Field(description="Time the node sent the denial [s].")


class Queued(BaseMessage):
    """The requested objects are being operated; the request waits in delta_i.

    Direction: node -> console.
    """

    kind: Literal["queued"] = "queued"
    console_id: PartyId = Field(description="Console whose request waits.")
    group_id: str = Field(min_length=1, description="Group that was requested.")
    position: int = Field(ge=1, description="Position in the group's queue, 1 = next.")
    t_s: Finite = Field(description="Time the node sent this notice [s].")


class Release(BaseMessage):
    """The console gives its permission back (operating flag to 0; docs/method.md,
    "The state set and the release").

    Direction: console -> node.
    """

    kind: Literal["release"] = "release"
    console_id: PartyId = Field(description="Console that releases.")
    group_id: str = Field(min_length=1, description="Group it releases.")
    t_s: Finite = Field(description="Time the console sent the release [s].")


class ReleaseReason(StrEnum):
    """Why a console's permission ended."""

    RELEASED = "released"
    """The console released it (answer to :class:`Release`)."""
    LEASE_EXPIRED = "lease_expired"
    """The lease ran out without renewal."""
    SUBTASK_SWITCH = "subtask_switch"
    """A new sub-task started and the grouping changed."""


class Released(BaseMessage):
    """The console no longer holds the permission, and why.

    Direction: node -> console.
    """

    kind: Literal["released"] = "released"
    console_id: PartyId = Field(description="Console whose permission ended.")
    group_id: str = Field(min_length=1, description="Group the permission was for.")
    reason: ReleaseReason = Field(description="Why the permission ended.")
    t_s: Finite = Field(description="Time the node sent this notice [s].")


class Permission(BaseMessage):
    """Which consoles may command an object now (ζ bits for that object).

    Direction: node -> object (or primary -> object when the primary arbitrates, Eqs. 25-27).
    The object refuses commands from any console not listed.
    """

    kind: Literal["permission"] = "permission"
    object_id: PartyId = Field(description="Object the permission is for.")
    consoles: list[PartyId] = Field(default=[], description="Consoles allowed to command it.")
    t_s: Finite = Field(description="Time the node issued it [s].")
    serial: int = Field(ge=0, description="Increases with every change; older ones are ignored.")

    @model_validator(mode="after")
    def _unique(self) -> Permission:
        check_unique("consoles", self.consoles)
        return self

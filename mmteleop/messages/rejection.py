"""Rejections: what an object or the node refused, and why (docs/method.md, "Commands
and their stamps": every refusal says why)."""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import BaseMessage, Finite, PartyId, SeqId


class RejectReason(StrEnum):
    """Why a command, sequence or request was refused."""

    LATE = "late"
    """It arrived after its desired execution time ``t_e``; ``late_by_s`` says by how much."""
    NON_FINITE = "non_finite"
    """A number in it was NaN or infinite."""
    WRONG_LENGTH = "wrong_length"
    """A joint vector did not have one value per joint of the object."""
    OUT_OF_LIMITS = "out_of_limits"
    """A setpoint was outside the object's joint limits."""
    TOO_FAST = "too_fast"
    """Reaching the setpoint by ``t_e`` would exceed the velocity limits."""
    NO_PERMISSION = "no_permission"
    """The sender holds no grant for the object."""
    NOT_IN_GROUP = "not_in_group"
    """The sender is not in the object's group for the current sub-task."""
    OBSERVER = "observer"
    """The sender is an observer of its MM/SS group and may not command."""
    UNKNOWN_PARTY = "unknown_party"
    """A party id in it (sender, object) is not known here."""
    MALFORMED = "malformed"
    """It did not decode or validate as a message."""
    RATE_LIMITED = "rate_limited"
    """The sender sent more than its allowed message rate."""
    ESTOPPED = "estopped"
    """The object or system is emergency-stopped and accepts no commands."""


class Rejection(BaseMessage):
    """A refused command, sequence or request, with the reason.

    Direction: object -> console, node -> console.
    """

    kind: Literal["rejection"] = "rejection"
    rejected_by: PartyId = Field(description="Party that refused (an object id or 'S').")
    console_id: PartyId = Field(description="Console the refused message came from.")
    rejected_kind: str | None = Field(
        default=None,
        description="Kind of the refused message ('command_sequence', "
        "'operation_request', ...); None if it did not decode.",
    )
    seq_id: SeqId | None = Field(default=None, description="Refused sequence, if any.")
    index: int | None = Field(
        default=None, ge=0, description="Refused command's index; None for a whole sequence."
    )
    reason: RejectReason = Field(description="Machine-readable reason code.")
    detail: str = Field(description="Human-readable explanation.")
    late_by_s: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="For LATE: arrival time minus t_e [s].",
    )
    t_s: Finite = Field(description="Time the rejection was sent [s].")

    @model_validator(mode="after")
    def _consistent(self) -> Rejection:
        if self.index is not None and self.seq_id is None:
            raise ValueError("index needs seq_id")
        if self.reason is RejectReason.LATE and self.late_by_s is None:
            raise ValueError("reason 'late' needs late_by_s")
        if self.reason is not RejectReason.LATE and self.late_by_s is not None:
            raise ValueError(f"late_by_s is only for reason 'late', not {self.reason.value!r}")
        return self

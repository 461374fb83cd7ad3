"""Commands and what the object reports back about them (Eqs. 10-11).

A command carries the paper's five time stamps: ``t_e`` desired execution, ``t_s``
sent, ``t_r`` received at the object, ``t_E`` executed and ``t_E_stable`` (the
paper's ``t'_E``) completed and stable. All are seconds in the common time base.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import (
    BaseMessage,
    Finite,
    JointVector,
    PartyId,
    SeqId,
    check_same_length,
    check_unique,
)


class Command(BaseMessage):
    """One joint setpoint with its time stamps; travels inside a :class:`CommandSequence`.

    Direction: console -> object (inside a sequence).
    """

    kind: Literal["command"] = "command"
    index: int = Field(ge=0, description="Position of the command in its sequence.")
    q: JointVector = Field(description="Joint setpoint [rad], one value per joint.")
    t_e: Finite = Field(description="Desired execution time [s] (Eq. 12/23).")
    t_s: Finite | None = Field(default=None, description="Time the console sent it [s].")
    t_r: Finite | None = Field(default=None, description="Time the object received it [s].")
    t_E: Finite | None = Field(default=None, description="Time the object executed it [s].")
    t_E_stable: Finite | None = Field(
        default=None, description="Time the motion completed and was stable (t'_E) [s]."
    )

    @model_validator(mode="after")
    def _stable_after_executed(self) -> Command:
        if self.t_E is not None and self.t_E_stable is not None and self.t_E_stable < self.t_E:
            raise ValueError(
                f"t_E_stable ({self.t_E_stable}) is before t_E ({self.t_E}); "
                "a command is stable only after it is executed"
            )
        return self


class CommandSequence(BaseMessage):
    """A planned command sequence ``c_i(t_e)`` for one object (Eq. 10).

    Direction: console -> object; for shared intent also primary -> consoles (Eq. 24).
    """

    kind: Literal["command_sequence"] = "command_sequence"
    seq_id: SeqId = Field(description="Sequence id, unique per origin console.")
    origin: PartyId = Field(description="Console that planned (or fused) the sequence.")
    object_id: PartyId = Field(description="Object the sequence is for.")
    commands: list[Command] = Field(
        min_length=1, description="Commands in strictly increasing t_e, same joint count."
    )
    fused_from: list[PartyId] = Field(
        default=[], description="Consoles whose commands were fused into it (Eq. 24)."
    )
    shared: bool = Field(description="Whether it is shared intent sent to other consoles.")

    @model_validator(mode="after")
    def _ordered(self) -> CommandSequence:
        first = self.commands[0]
        for pos in range(1, len(self.commands)):
            prev, cmd = self.commands[pos - 1], self.commands[pos]
            if cmd.t_e <= prev.t_e:
                raise ValueError(
                    f"commands[{pos}].t_e ({cmd.t_e}) is not after commands[{pos - 1}].t_e "
                    f"({prev.t_e}); t_e must strictly increase"
                )
            if cmd.index <= prev.index:
                raise ValueError(
                    f"commands[{pos}].index ({cmd.index}) is not after commands[{pos - 1}]"
                    f".index ({prev.index}); indices must strictly increase"
                )
            check_same_length(f"commands[{pos}].q", "commands[0].q", cmd.q, len(first.q))
        check_unique("fused_from", self.fused_from)
        return self

    @property
    def t_e_first(self) -> float:
        """Desired execution time of the first command [s]."""
        return self.commands[0].t_e

    @property
    def t_e_last(self) -> float:
        """Desired execution time of the last command [s]."""
        return self.commands[-1].t_e


class ExecutionStatus(StrEnum):
    """What happened to a command at the object."""

    EXECUTED = "executed"
    """The object started the command at ``t_E``; ``t_E`` is set."""
    STABLE = "stable"
    """The command's motion completed and settled at ``t_E_stable``; both stamps set."""
    SUPERSEDED = "superseded"
    """A newer sequence for the object replaced it before it was executed."""


class ExecutionReport(BaseMessage):
    """The object's stamps for one command of a sequence (Eq. 11).

    Direction: object -> console (the sequence's origin).
    """

    kind: Literal["execution_report"] = "execution_report"
    object_id: PartyId = Field(description="Object that executed the command.")
    seq_id: SeqId = Field(description="Sequence the command belongs to.")
    index: int = Field(ge=0, description="Index of the command in its sequence.")
    status: ExecutionStatus = Field(description="What happened to the command.")
    t_r: Finite = Field(description="Time the object received the command [s].")
    t_E: Finite | None = Field(default=None, description="Time it was executed [s].")
    t_E_stable: Finite | None = Field(
        default=None, description="Time it completed and was stable (t'_E) [s]."
    )

    @model_validator(mode="after")
    def _stamps_match_status(self) -> ExecutionReport:
        if self.status is ExecutionStatus.SUPERSEDED:
            if self.t_E is not None or self.t_E_stable is not None:
                raise ValueError("a superseded command has no t_E or t_E_stable")
            return self
        if self.t_E is None:
            raise ValueError(f"status {self.status.value!r} needs t_E")
        if self.status is ExecutionStatus.STABLE and self.t_E_stable is None:
            raise ValueError("status 'stable' needs t_E_stable")
        if self.status is ExecutionStatus.EXECUTED and self.t_E_stable is not None:
            raise ValueError("status 'executed' must not carry t_E_stable; use 'stable'")
        if self.t_E_stable is not None and self.t_E_stable < self.t_E:
            raise ValueError(f"t_E_stable ({self.t_E_stable}) is before t_E ({self.t_E})")
        return self


class PredictedTrajectory(BaseMessage):
    """A console's accelerated prediction of a sequence, ``t_s`` to ``t'_E``.

    Direction: console -> node (into the group's state set sigma_i; docs/method.md,
    "The state set and the release").
    """

    kind: Literal["predicted_trajectory"] = "predicted_trajectory"
    console_id: PartyId = Field(description="Console that made the prediction.")
    object_id: PartyId = Field(description="Object whose motion is predicted.")
    seq_id: SeqId = Field(description="Sequence the prediction is of.")
    t: list[Finite] = Field(min_length=1, description="Sample times [s], strictly increasing.")
    q: list[JointVector] = Field(
        min_length=1, description="Predicted joint angles [rad], one row per entry of t."
    )
    t_s: Finite = Field(description="Send time of the sequence [s] (first stamp).")
    t_E_stable_pred: Finite = Field(description="Predicted completed-and-stable time t'_E [s].")

    @model_validator(mode="after")
    def _shape(self) -> PredictedTrajectory:
        if len(self.q) != len(self.t):
            raise ValueError(f"q has {len(self.q)} rows but t has {len(self.t)} entries")
        for pos in range(1, len(self.t)):
            if self.t[pos] <= self.t[pos - 1]:
                raise ValueError(f"t[{pos}] ({self.t[pos]}) is not after t[{pos - 1}]")
            check_same_length(f"q[{pos}]", "q[0]", self.q[pos], len(self.q[0]))
        if self.t_E_stable_pred < self.t_s:
            raise ValueError(f"t_E_stable_pred ({self.t_E_stable_pred}) is before t_s ({self.t_s})")
        return self

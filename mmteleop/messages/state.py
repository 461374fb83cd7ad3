"""Measured object state: what the node swaps in for predictions (docs/method.md,
"The state set and the release")."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import (
    BaseMessage,
    Finite,
    JointVector,
    PartyId,
    SeqId,
    check_same_length,
)


class StateSample(BaseMessage):
    """Measured state of one object at ``t_m``, with its on-board controller's state.

    Direction: object -> node / consoles (downlink).
    """

    kind: Literal["state_sample"] = "state_sample"
    object_id: PartyId = Field(description="Object that was measured.")
    t_m: Finite = Field(description="Measurement time [s].")
    q: JointVector = Field(description="Measured joint angles [rad].")
    dq: JointVector = Field(description="Measured joint velocities [rad/s].")
    q_ref: JointVector = Field(description="Controller's current reference angles [rad].")
    dq_ref: JointVector = Field(description="Controller's current reference velocity [rad/s].")
    q_goal: JointVector = Field(description="Target of the active setpoint [rad].")
    t_ramp_end: Finite | None = Field(
        default=None, description="Time the active ramp to q_goal ends [s]; None if holding."
    )
    w: JointVector | None = Field(
        default=None, description="Controller integral state [rad s] (None: no integral term)."
    )
    last_seq_id: SeqId | None = Field(
        default=None, description="Sequence of the last executed command, if any."
    )
    last_index: int | None = Field(
        default=None, ge=0, description="Index of the last executed command, if any."
    )

    @model_validator(mode="after")
    def _shape(self) -> StateSample:
        n = len(self.q)
        for name in ("dq", "q_ref", "dq_ref", "q_goal"):
            check_same_length(name, "q", getattr(self, name), n)
        if self.w is not None:
            check_same_length("w", "q", self.w, n)
        if (self.last_seq_id is None) != (self.last_index is None):
            raise ValueError("last_seq_id and last_index must be given together")
        return self

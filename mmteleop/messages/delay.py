"""Delay maintenance messages (Eqs. 13-16).

A party sends a :class:`DelayProbe` stamped with its clock; the receiver answers
with a :class:`DelayEcho` carrying the probe's fields plus its own receive and
reply stamps. With a common time base, ``t_recv - t_send`` is the one-way delay.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import BaseMessage, Finite, NonNegative, PartyId


class DelayProbe(BaseMessage):
    """A delay probe.

    Direction: node -> console, console -> console, console -> object.
    """

    kind: Literal["delay_probe"] = "delay_probe"
    sender: PartyId = Field(description="Party that sends the probe and will get the echo.")
    receiver: PartyId = Field(description="Party the probe is for.")
    probe_id: int = Field(ge=0, description="Sender's probe counter.")
    t_send: Finite = Field(description="Send time [s], sender's clock.")


class DelayEcho(BaseMessage):
    """The answer to a :class:`DelayProbe`; ``sender``/``receiver`` are the probe's.

    Direction: probe receiver -> probe sender.
    """

    kind: Literal["delay_echo"] = "delay_echo"
    sender: PartyId = Field(description="The probe's sender (this echo's destination).")
    receiver: PartyId = Field(description="The probe's receiver (this echo's source).")
    probe_id: int = Field(ge=0, description="The probe's id.")
    t_send: Finite = Field(description="The probe's send time [s], sender's clock.")
    t_recv: Finite = Field(description="Time the probe arrived [s], receiver's clock.")
    t_reply: Finite = Field(description="Time this echo was sent [s], receiver's clock.")

    @model_validator(mode="after")
    def _reply_after_receive(self) -> DelayEcho:
        if self.t_reply < self.t_recv:
            raise ValueError(f"t_reply ({self.t_reply}) is before t_recv ({self.t_recv})")
        return self

    @classmethod
    def answer(cls, probe: DelayProbe, t_recv: float, t_reply: float) -> DelayEcho:
        """The echo of ``probe``, received at ``t_recv`` and sent at ``t_reply`` [s]."""
        return cls(
            sender=probe.sender,
            receiver=probe.receiver,
            probe_id=probe.probe_id,
            t_send=probe.t_send,
            t_recv=t_recv,
            t_reply=t_reply,
        )

    @property
    def forward_delay_s(self) -> float:
        """One-way delay sender -> receiver [s] (valid in a common time base)."""
        return self.t_recv - self.t_send

    def return_delay_s(self, t_arrival: float) -> float:
        """One-way delay receiver -> sender [s], given the echo's arrival time."""
        return t_arrival - self.t_reply


class DelayRow(BaseMessage):
    """A console's delay row ``T_i = [T_c^i, T_u^i, tau_i]`` (Eq. 16).

    Direction: console -> node.
    """

    kind: Literal["delay_row"] = "delay_row"
    console_id: PartyId = Field(description="Console i whose row this is.")
    t_m: Finite = Field(description="Time the row was computed [s].")
    to_consoles: dict[PartyId, NonNegative] = Field(
        default={}, description="Delay console i -> console k, T_c[i][k] [s]."
    )
    to_objects: dict[PartyId, NonNegative] = Field(
        default={}, description="Uplink delay console i -> object j, T_u[i][j] [s]."
    )
    from_objects: dict[PartyId, NonNegative] = Field(
        default={}, description="Downlink delay object j -> console i, T_d[i][j] [s]."
    )
    to_node: NonNegative | None = Field(
        default=None, description="Delay console i -> node, T'_u[i] [s]; None if unknown."
    )

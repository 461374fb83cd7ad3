"""Shared pieces of the message models: the base class and constrained field types.

Every model that crosses a link derives from :class:`BaseMessage`: frozen, no extra
fields, ``version`` 1, non-finite floats refused. Times are seconds in the common
time base ``t_0`` (docs/method.md, "Time base") unless a field says otherwise;
angles are radians.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

PartyId = Annotated[
    str,
    StringConstraints(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:-]*$"),
]
"""Id of a console ("c1"), an object ("g1") or the node ("S")."""

SeqId = Annotated[str, StringConstraints(min_length=1, max_length=128)]
"""Id of a command sequence, unique per origin console."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A finite float (NaN and +-inf are refused, naming the field)."""

NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
"""A finite float >= 0 (delays, durations)."""

JointValue = Annotated[float, Field(allow_inf_nan=False, strict=True)]
"""One joint's value: a finite number (an integer is one; ``true`` or ``"1"`` is not)."""

JointVector = Annotated[list[JointValue], Field(min_length=1)]
"""One value per joint, finite numbers, at least one joint."""


class BaseMessage(BaseModel):
    """Base of every message model: frozen, strict about extra fields, versioned."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    version: Literal[1] = Field(default=1, description="Message schema version.")


def check_same_length(name: str, reference: str, values: list[float], ref_len: int) -> None:
    """Raise ``ValueError`` unless ``values`` has ``ref_len`` entries.

    Args:
        name: Field being checked, named in the error.
        reference: Field that fixes the length, named in the error.
        values: The vector to check.
        ref_len: The required length.
    """
    if len(values) != ref_len:
        raise ValueError(
            f"{name} has {len(values)} joints but {reference} has {ref_len}; "
            "all joint vectors must have the same length"
        )


def check_unique(name: str, ids: list[str]) -> None:
    """Raise ``ValueError`` naming ``name`` and the first duplicate in ``ids``."""
    seen: set[str] = set()
    for item in ids:
        if item in seen:
            raise ValueError(f"{name} lists {item!r} twice")
        seen.add(item)

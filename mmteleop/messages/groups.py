"""Sub-task assignments and the time-sharing tree grouping (Eqs. 1-3).

:class:`Assignment` and :class:`SubtaskSchedule` describe what the mission needs;
:class:`GroupTable` is what ``mmteleop.grouping.group`` makes of one assignment.
The models check structure (times, cardinalities, disjointness); whether an
assignment can be partitioned is decided by ``mmteleop.grouping``.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from mmteleop.messages.base import BaseMessage, Finite, PartyId, check_unique


class GroupKind(StrEnum):
    """The three kinds of group (Eqs. 1-3)."""

    SM_SS = "SM/SS"
    """Single master, single slave: one console, one object; no sharing inside."""
    SM_MS = "SM/MS"
    """Single master, multiple slaves: one console, two or more objects."""
    MM_SS = "MM/SS"
    """Multiple masters, single slave: two or more consoles share one object (Eqs. 20-24)."""


class GroupRole(StrEnum):
    """What a console may do with respect to one MM/SS group's object (Eq. 20)."""

    PRIMARY = "primary"
    """Manages the group: commands directly, fuses auxiliary commands (Eq. 24) and
    forwards auxiliary requests to the node."""

    AUXILIARY = "auxiliary"
    """Group console close enough to the primary (``tau_p^q < tau_T``, Eq. 20): its
    commands go to the primary, which fuses them with its own."""

    OBSERVER = "observer"
    """Group console too far from the primary (``tau_p^q >= tau_T``): follows the
    shared state but may not command."""

    MONITOR = "monitor"
    """Console outside the group: keeps a monitoring model of the object only."""

    @property
    def may_command(self) -> bool:
        """Whether commands from a console in this role are accepted."""
        return self in (GroupRole.PRIMARY, GroupRole.AUXILIARY)


class Group(BaseMessage):
    """One group of a sub-task: consoles, objects and (MM/SS only) the primary.

    Direction: node -> consoles (inside a :class:`GroupTable`). The group's kind is
    ``group_kind`` because ``kind`` is every message's discriminator.
    """

    kind: Literal["group"] = "group"
    group_id: str = Field(min_length=1, description="Group id, e.g. 'G1'.")
    group_kind: GroupKind = Field(description="SM/SS, SM/MS or MM/SS; must match the sizes.")
    consoles: list[PartyId] = Field(min_length=1, description="Member consoles, unique.")
    objects: list[PartyId] = Field(min_length=1, description="Member objects, unique.")
    primary: PartyId | None = Field(
        default=None, description="Primary console of an MM/SS group; None for SM groups."
    )

    @model_validator(mode="after")
    def _shape(self) -> Group:
        check_unique("consoles", self.consoles)
        check_unique("objects", self.objects)
        n_c, n_o = len(self.consoles), len(self.objects)
        expected = {
            GroupKind.SM_SS: n_c == 1 and n_o == 1,
            GroupKind.SM_MS: n_c == 1 and n_o >= 2,
            GroupKind.MM_SS: n_c >= 2 and n_o == 1,
        }
        if not expected[self.group_kind]:
            raise ValueError(
                f"group_kind {self.group_kind.value} does not fit {n_c} console(s) and "
                f"{n_o} object(s); SM/SS is 1:1, SM/MS is 1:>=2, MM/SS is >=2:1"
            )
        if self.group_kind is GroupKind.MM_SS:
            if self.primary not in self.consoles:
                raise ValueError(
                    f"primary {self.primary!r} of an MM/SS group must be one of {self.consoles}"
                )
        elif self.primary is not None:
            raise ValueError(f"a {self.group_kind.value} group has no primary")
        return self


class GroupTable(BaseMessage):
    """The grouping of one sub-task, and the requested pairs it could not honour.

    Direction: node -> consoles.
    """

    kind: Literal["group_table"] = "group_table"
    subtask_index: int = Field(ge=0, description="0-based position in the sub-task schedule.")
    t_start: Finite = Field(description="Start of the sub-task window [s].")
    t_end: Finite = Field(description="End of the sub-task window [s] (exclusive).")
    groups: list[Group] = Field(default=[], description="Disjoint groups.")
    unhonoured: list[tuple[PartyId, PartyId]] = Field(
        default=[],
        description="Requested (console, object) pairs outside the console's group; "
        "the console only monitors those objects.",
    )

    @model_validator(mode="after")
    def _disjoint(self) -> GroupTable:
        if self.t_end <= self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be after t_start ({self.t_start})")
        check_unique("groups' group_id", [g.group_id for g in self.groups])
        check_unique("groups' consoles", [c for g in self.groups for c in g.consoles])
        check_unique("groups' objects", [o for g in self.groups for o in g.objects])
        check_unique("unhonoured", [f"{c}/{o}" for c, o in self.unhonoured])
        for console, obj in self.unhonoured:
            group = self.group_of_console(console)
            if group is not None and obj in group.objects:
                raise ValueError(
                    f"unhonoured pair ({console}, {obj}) is inside group {group.group_id}"
                )
        return self

    def group_of_console(self, console_id: str) -> Group | None:
        """The group ``console_id`` belongs to, or ``None`` (it only monitors)."""
        return next((g for g in self.groups if console_id in g.consoles), None)

    def group_of_object(self, object_id: str) -> Group | None:
        """The group ``object_id`` belongs to, or ``None`` (nobody operates it)."""
        return next((g for g in self.groups if object_id in g.objects), None)


class Assignment(BaseMessage):
    """One sub-task ``w``: its window and which console must operate which objects.

    Direction: scenario/operator -> node (configuration), node -> consoles.
    """

    kind: Literal["assignment"] = "assignment"
    t_start: Finite = Field(description="Start of the window [t_w, t_w+1) [s].")
    t_end: Finite = Field(description="End of the window [s] (exclusive).")
    needs: dict[PartyId, list[PartyId]] = Field(
        description="Console id -> ids of the objects it must operate."
    )
    primaries: dict[PartyId, PartyId] = Field(
        default={}, description="Object id -> primary console, for shared objects."
    )

    @model_validator(mode="after")
    def _window(self) -> Assignment:
        if self.t_end <= self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be after t_start ({self.t_start})")
        return self

    def contains(self, t: float) -> bool:
        """Whether time ``t`` [s] is inside the window ``[t_start, t_end)``."""
        return self.t_start <= t < self.t_end


class SubtaskSchedule(BaseMessage):
    """The mission's sub-tasks in time order, windows non-overlapping.

    Direction: scenario -> node (configuration), node -> consoles.
    """

    kind: Literal["subtask_schedule"] = "subtask_schedule"
    assignments: list[Assignment] = Field(
        min_length=1, description="Sub-tasks with increasing, non-overlapping windows."
    )
    period_s: float | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="If set, the windows repeat every period_s [s] without end (cycle k "
        "holds the assignments shifted by k * period_s); they must lie in [0, period_s).",
    )

    @model_validator(mode="after")
    def _ordered(self) -> SubtaskSchedule:
        for pos in range(1, len(self.assignments)):
            prev, cur = self.assignments[pos - 1], self.assignments[pos]
            if cur.t_start < prev.t_end:
                raise ValueError(
                    f"assignments[{pos}] starts at {cur.t_start} before assignments[{pos - 1}] "
                    f"ends at {prev.t_end}; windows must increase and not overlap"
                )
        if self.period_s is not None and (
            self.assignments[0].t_start < 0.0 or self.assignments[-1].t_end > self.period_s
        ):
            raise ValueError(
                f"period_s ({self.period_s}): a repeating schedule's windows must lie in "
                f"[0, period_s), got [{self.assignments[0].t_start}, "
                f"{self.assignments[-1].t_end})"
            )
        return self

    def _cycle(self, t: float) -> tuple[float, float]:
        """``(base, dt)``: the start ``k * period_s`` of the cycle holding ``t`` and the
        offset ``t - base`` in it, snapped to a window edge within float rounding."""
        p = self.period_s
        if p is None or t < 0.0:
            return 0.0, t
        k = math.floor(t / p)
        if (k + 1) * p <= t:
            k += 1
        elif k * p > t:
            k -= 1
        base = k * p
        dt = t - base
        for a in self.assignments:
            for x in (a.t_start, a.t_end):
                if abs(dt - x) <= 1e-9 * p:
                    dt = x
        if dt >= p:
            base, dt = (k + 1) * p, 0.0
        return base, dt

    def index_at(self, t: float) -> int | None:
        """Index of the sub-task whose window contains ``t`` [s], or ``None``.

        In a repeating schedule the index counts on across cycles: cycle ``k``'s
        ``i``-th window is ``k * len(assignments) + i`` (see :meth:`assignment`).
        """
        base, dt = self._cycle(t)
        i = next((i for i, a in enumerate(self.assignments) if a.contains(dt)), None)
        if i is None:
            return None
        k = 0 if self.period_s is None else round(base / self.period_s)
        return k * len(self.assignments) + i

    def assignment(self, index: int) -> Assignment:
        """The sub-task ``index`` (:meth:`index_at`), its window in session time."""
        n = len(self.assignments)
        if self.period_s is None or index < n:
            return self.assignments[index]
        k, i = divmod(index, n)
        a, shift = self.assignments[i], k * self.period_s
        return a.model_copy(update={"t_start": a.t_start + shift, "t_end": a.t_end + shift})

    def next_boundary(self, t: float) -> float:
        """The first window start or end strictly after ``t`` [s] (``inf``: none)."""
        edges = sorted({x for a in self.assignments for x in (a.t_start, a.t_end)})
        base, dt = self._cycle(t)
        nxt = next((x for x in edges if x > dt), None)
        if nxt is not None:
            return base + nxt
        if self.period_s is None:
            return math.inf
        return base + self.period_s + edges[0]


class GroupRoles(BaseMessage):
    """The primary's current role assignment and threshold (Eqs. 20-22).

    Direction: primary -> the other consoles of its MM/SS group. Consoles use
    ``tau_T`` for their execution times (Eq. 23).
    """

    kind: Literal["group_roles"] = "group_roles"
    group_id: str = Field(min_length=1, description="The MM/SS group.")
    primary: PartyId = Field(description="The group's primary console.")
    roles: dict[PartyId, GroupRole] = Field(
        description="Console -> its role in the group (Eq. 20; never 'monitor')."
    )
    k_p: float = Field(gt=1.0, allow_inf_nan=False, description="Threshold factor (Eq. 21).")
    tau_T_s: float = Field(gt=0.0, allow_inf_nan=False, description="Delay threshold tau_T [s].")
    t_s: Finite = Field(description="Time the primary sent it [s].")

    @model_validator(mode="after")
    def _group_roles_only(self) -> GroupRoles:
        monitors = sorted(c for c, r in self.roles.items() if r is GroupRole.MONITOR)
        if monitors:
            raise ValueError(f"roles: a group's roles never include 'monitor' ({monitors})")
        if self.roles.get(self.primary) not in (None, GroupRole.PRIMARY):
            raise ValueError(f"roles: the primary {self.primary!r} must have role 'primary'")
        return self

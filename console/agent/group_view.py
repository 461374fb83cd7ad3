"""What a console knows of its sub-task: the group table, its group and its role.

The node's :class:`~mmteleop.messages.GroupTable` says which group the console is
in; in an MM/SS group the primary announces the roles and ``tau_T``
(:class:`~mmteleop.messages.GroupRoles`, Eqs. 20-22). The view also keeps the last
few sub-task windows with their primaries: a shared command counts only if it came
from the primary of the window it runs in (docs/method.md, "Shared prediction and the ghost").
"""

from __future__ import annotations

from collections import deque

from mmteleop.messages import Group, GroupKind, GroupRole, GroupRoles, GroupTable


class GroupView:
    """Console ``me``'s view of its group (fed by the node's tables and the primary)."""

    def __init__(self, me: str) -> None:
        self.me = me
        self.table: GroupTable | None = None
        self.group: Group | None = None
        self.roles: GroupRoles | None = None  # the primary's latest announcement
        # (t_start, t_end, object -> primary) of the last sub-task windows, newest last.
        self._windows: deque[tuple[float, float, dict[str, str]]] = deque(maxlen=4)

    def take_table(self, table: GroupTable) -> bool:
        """Take a group table; returns whether it re-sends the current sub-task's."""
        resent = self.table is not None and self.table.subtask_index == table.subtask_index
        self.table = table
        self.group = table.group_of_console(self.me)
        if not self._windows or self._windows[-1][0] != table.t_start:
            primaries = {o: g.primary for g in table.groups if g.primary for o in g.objects}
            self._windows.append((table.t_start, table.t_end, primaries))
        self.roles = None
        return resent

    def take_roles(self, msg: GroupRoles, src: str) -> None:
        """Take a role announcement if it is the current primary's own (group ids repeat
        across sub-tasks, and the old primary's last ones may arrive after the switch)."""
        g = self.group
        if (
            g is not None
            and msg.group_id == g.group_id
            and msg.primary == g.primary
            and msg.primary != self.me
            and src == msg.primary
        ):
            self.roles = msg

    @property
    def mm(self) -> bool:
        """Whether the console is in an MM/SS group."""
        g = self.group
        return g is not None and g.group_kind is GroupKind.MM_SS

    @property
    def leads_mm(self) -> bool:
        """Whether the console is the primary of an MM/SS group."""
        g = self.group
        return g is not None and g.group_kind is GroupKind.MM_SS and g.primary == self.me

    @property
    def sole_commander(self) -> bool:
        """Whether no other console can command the console's object (SM group, or the
        primary): a tick it sent nothing for runs nothing."""
        g = self.group
        return g is not None and (g.group_kind is not GroupKind.MM_SS or g.primary == self.me)

    @property
    def role(self) -> GroupRole:
        """The console's role in its group now."""
        g = self.group
        if g is None:
            return GroupRole.MONITOR
        if g.group_kind is not GroupKind.MM_SS or g.primary == self.me:
            return GroupRole.PRIMARY
        if self.roles is None:
            return GroupRole.OBSERVER  # no announcement yet: may not command
        return (
            GroupRole.AUXILIARY
            if self.roles.roles.get(self.me) is GroupRole.AUXILIARY
            else GroupRole.OBSERVER
        )

    @property
    def object_id(self) -> str | None:
        """The object the console predicts and commands (its group's first)."""
        return self.group.objects[0] if self.group else None

    def commanded(self) -> tuple[str, ...]:
        """The objects the console plans for: all of an SM/MS group, the one of an MM/SS."""
        g = self.group
        if g is None:
            return ()
        return tuple(g.objects) if g.group_kind is not GroupKind.MM_SS else tuple(g.objects[:1])

    def window_primary(self, obj: str, t_e: float) -> str | None:
        """The primary of ``obj`` in the sub-task window that contains ``t_e``."""
        for t0, t1, primaries in reversed(self._windows):
            if t0 <= t_e < t1:
                return primaries.get(obj)
        return None

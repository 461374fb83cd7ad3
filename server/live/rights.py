"""Who may command or relay right now: the live server's authority book.

The sans-IO parties decide permissions (the node's arbiters, or an MM/SS group's
primary in the system mode; see docs/method.md, "Requests and permission"). The live server
must also refuse, *on ingress*, what a console may not send at all
(:mod:`mmteleop.server.live.guard`). :class:`Rights` answers those questions from what the
engine has seen go by:

* the last two group tables, and when the newest became current: a former primary
  keeps its relay rights only for :meth:`Rights.grace_s` after a switch (its answers
  to the switch may still be on their way), never for the whole sub-task;
* the latest permission each object's primary issued (system mode);
* when each console's grant was released: commands sent before the release notice
  could have reached it are left to the arm, which refuses them with the reason.

Nothing here reads a clock or sends anything; the engine feeds it (``note_*``) and
the guard asks.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

from mmteleop.messages import Group, GroupKind, GroupTable, Permission
from mmteleop.method import ArbiterMode
from mmteleop.parties import NODE_ID
from mmteleop.server.links import LinkTable
from mmteleop.server.node import MediationNode
from mmteleop.server.remote import RemoteSite

GRACE_CAP_S = 5.0
"""Longest node -> console delay bound a grace period honours [s]."""
GRACE_MARGIN_S = 0.5
"""Added to the delay bound: the time a notice may take beyond the link [s]."""


class Rights:
    """The ingress authority of every console, from the tables, permissions and releases seen.

    Args:
        node: the mediation node (its current table and grants).
        remotes: the hosted arms (their permitted consoles).
        links: the emulated links (the node -> console delay bounds).
        emulate: whether delays are emulated (if not, no grace is needed).
        arbiter: who arbitrates MM/SS groups (the node, or their primary).
    """

    def __init__(
        self,
        node: MediationNode,
        remotes: Mapping[str, RemoteSite],
        links: LinkTable,
        *,
        emulate: bool,
        arbiter: ArbiterMode,
    ) -> None:
        self.node = node
        self.remotes = remotes
        self.links = links
        self.emulate = emulate
        self.arbiter = arbiter
        self.issued: dict[str, Permission] = {}  # system mode: the primary's latest, by object
        self.released_at: dict[str, float] = {}
        self._tables: deque[GroupTable | None] = deque([None], maxlen=2)  # the last two
        self._table_since = -math.inf  # when the newest of them became current

    # -- what the engine saw --------------------------------------------------------------
    def note_table(self, table: GroupTable | None, t: float) -> None:
        """The node's current table at ``t`` (a new one starts its grace clock)."""
        if table is not self._tables[-1]:
            self._tables.append(table)
            self._table_since = t

    def note_released(self, console: str, t: float) -> None:
        """The node released ``console``'s grant at ``t``."""
        self.released_at[console] = t

    def note_permission(self, perm: Permission) -> None:
        """A (checked) permission a system-mode primary issued; the newest per object counts."""
        old = self.issued.get(perm.object_id)
        if old is None or (perm.t_s, perm.serial) > (old.t_s, old.serial):
            self.issued[perm.object_id] = perm

    # -- what the guard asks -----------------------------------------------------------------
    def grace_s(self, console: str) -> float:
        """How long after losing a right ``console`` may still act on it [s]: the node ->
        console delay bound (capped at :data:`GRACE_CAP_S`) plus :data:`GRACE_MARGIN_S`."""
        hi = self.links.spec(NODE_ID, console).bounds_s[1] if self.emulate else 0.0
        return min(hi, GRACE_CAP_S) + GRACE_MARGIN_S

    def system_mode(self, grp: Group) -> bool:
        """Whether group ``grp`` is arbitrated by its primary (the MM/SS system mode)."""
        return self.arbiter is ArbiterMode.PRIMARY and grp.group_kind is GroupKind.MM_SS

    def is_primary_of(
        self, console: str, other: str | None, now: float, group_id: str | None = None
    ) -> bool:
        """Whether ``console`` is the primary of the MM/SS group of ``other`` (or ``group_id``).

        The previous sub-task's table counts only for :meth:`grace_s` after the
        switch (a primary relays the switch's answers after it), never longer.
        """
        tables = [self.node.table]
        if self._tables[0] is not None and now - self._table_since <= self.grace_s(console):
            tables.append(self._tables[0])
        for table in {id(t): t for t in tables if t is not None}.values():
            grp = table.group_of_console(console)
            if grp is None or grp.group_kind is not GroupKind.MM_SS or grp.primary != console:
                continue
            if group_id is not None and grp.group_id != group_id:
                continue
            if other is None or other in grp.consoles:
                return True
        return False

    def may_command(self, console: str, object_id: str, now: float) -> bool:
        """Whether ``console`` holds (or just held) a grant covering ``object_id``.

        A release leaves the node ahead of its notice; commands sent before the
        notice could arrive (within the node -> console delay bound) are left to
        the arm, which refuses them on arrival with the reason.
        """
        table = self.node.table
        if table is None:
            return False
        grp = table.group_of_console(console)
        if grp is None or object_id not in grp.objects:
            return False
        if self.node.zeta()["o"].get(console):
            return True
        if self.system_mode(grp):  # the primary grants: its latest word, or the arm's
            perm = self.issued.get(object_id)
            if (perm is not None and perm.t_s >= table.t_start and console in perm.consoles) or (
                console in self.remotes[object_id].permitted
            ):
                return True
        t_rel = self.released_at.get(console)
        if t_rel is None:
            return False
        return now - t_rel <= self.grace_s(console)

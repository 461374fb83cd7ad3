"""What a primary does for its MM/SS group besides fusion (Eqs. 20-22, 25-27).

* Roles: from its own delay estimates the primary computes the roles and
  ``tau_T`` (Eqs. 20-22) and announces them every second when they change, and at
  least every five seconds.
* Requests: an auxiliary asks the primary, which forwards the request to the node
  (observers are refused) and relays the answer. An auxiliary joins the primary's
  permission, so a primary whose operator does not want control asks for the group
  when an auxiliary asks, and relays (docs/method.md, "Requests and permission").
* System mode (``arbiter = primary``, Eqs. 25-27): the primary arbitrates its group
  itself with a local :class:`~mmteleop.arbiter.GroupArbiter` and tells the object
  who may command.

See docs/method.md, "Roles" and "System mode".
"""

from __future__ import annotations

import math
from typing import Any

from mmteleop.arbiter import ArbiterEvent, DecisionKind, GroupArbiter
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.settings import ROLES_PERIOD_S, SM_K_P
from mmteleop.console.rules.roles import assign_roles, assign_roles_system
from mmteleop.errors import MMTeleopError, ProtocolError
from mmteleop.messages import (
    BaseMessage,
    Deny,
    DenyReason,
    Grant,
    GroupRole,
    GroupRoles,
    OperationRequest,
    Permission,
    Queued,
    Released,
)
from mmteleop.method import ArbiterMode
from mmteleop.parties import Outgoing

ROLES_RESEND_S = 5.0  # [s] unchanged roles are announced again this often
TAU_T_CHANGE_S = 0.05  # [s] a change of tau_T smaller than this is not announced
MEMBER_WAIT_S = 20.0
"""[s] How long a new primary waits for the estimates of every member before it takes
the unmeasured ones as absent (observers): a present member is measured within a probe
round trip, and planning without it would give a tau_T too short for it."""


class PrimaryDuties:
    """Roles, request forwarding and system-mode arbitration of a primary console."""

    def __init__(self, ctx: PartContext) -> None:
        self.me = ctx.me
        self._node_id = ctx.node_id
        self._settings = ctx.settings
        self._view = ctx.view
        self._links = ctx.links
        self._arbiter: GroupArbiter | None = None  # system mode, while primary
        self._perm_serial = 0
        self._last_roles_sent = -math.inf
        self.next_roles = 0.0
        self._members_asked: set[str] = set()  # auxiliaries whose requests it forwarded
        self._waiting_since: float | None = None  # first roles attempt of this table [s]

    @property
    def arbitrates(self) -> bool:
        """Whether this console arbitrates its group itself (system mode, Eqs. 25-27)."""
        return self._arbiter is not None

    @property
    def members_asked(self) -> bool:
        """Whether an auxiliary asked through this primary in this table (it relays the
        group's permission for them, docs/method.md, "Requests and permission")."""
        return bool(self._members_asked)

    def heard(self, src: str, now: float) -> None:
        """A message of ``src`` arrived: in system mode its lease lives on."""
        if self._arbiter is not None:
            self._arbiter.touch(src, now)

    def lease_ended(self, now: float) -> bool:
        """System mode: whether a lease has run out by ``now`` (this console's own lives
        on while its timer runs)."""
        arb = self._arbiter
        if arb is None:
            return False
        arb.touch(self.me, now)
        end = arb.next_expiry()
        return end is not None and end <= now

    def take_table(self) -> None:
        """A new group table: the system mode's arbiter, if this console arbitrates."""
        self._arbiter = None
        self._members_asked = set()
        self._waiting_since = None
        if self._settings.arbiter is ArbiterMode.PRIMARY and self._view.leads_mm:
            assert self._view.group is not None
            self._arbiter = GroupArbiter(self._view.group, self._settings.lease_s)
            self._perm_serial = 0

    def arbitrate(self, event: ArbiterEvent, now: float, **kw: Any) -> list[Outgoing]:
        """Run the local arbiter: its answers (this console's own among them), then who
        may command, for the object."""
        arb, g = self._arbiter, self._view.group
        if arb is None or g is None:
            return []
        try:
            decisions = arb.handle(event, now, **kw)
        except ProtocolError:
            return []  # e.g. a duplicate release: nothing changes
        out: list[Outgoing] = []
        for d in decisions:
            if d.kind is DecisionKind.GRANT:
                msg: BaseMessage = Grant(
                    console_id=d.console,
                    group_id=g.group_id,
                    object_ids=list(g.objects),
                    t_s=now,
                    lease_s=arb.lease_s,
                )
            elif d.kind is DecisionKind.QUEUED:
                msg = Queued(
                    console_id=d.console, group_id=g.group_id, position=d.position, t_s=now
                )
            elif d.kind is DecisionKind.RELEASED and d.reason is not None:
                msg = Released(console_id=d.console, group_id=g.group_id, reason=d.reason, t_s=now)
            else:
                continue
            out.append((d.console, msg))
        self._perm_serial += 1
        perm = Permission(
            object_id=g.objects[0], consoles=arb.permitted(), t_s=now, serial=self._perm_serial
        )
        return [*out, (g.objects[0], perm)]

    def announce_roles(self, now: float) -> list[Outgoing]:
        """Roles and ``tau_T`` from this console's estimates (Eqs. 20-22; Eq. 27 in
        system mode), to the other group consoles if they changed."""
        view = self._view
        g, obj = view.group, view.object_id
        self.next_roles = now + ROLES_PERIOD_S
        if g is None or obj is None:
            return []
        tau_pu = self._links.estimate(obj)
        others = [c for c in g.consoles if c != self.me]
        tau_pq = {c: self._links.estimate(c) for c in others}
        if tau_pu is None or not tau_pu > 0:
            return []
        unmeasured = any(v is None for v in tau_pq.values())
        if self._waiting_since is None:
            self._waiting_since = now
        if unmeasured and (self._arbiter is not None or now - self._waiting_since < MEMBER_WAIT_S):
            return []  # system mode: Eq. 27 runs over every console; else MEMBER_WAIT_S
        # A member whose link is still not measured after MEMBER_WAIT_S (not connected)
        # is an observer until it is (Eq. 20 cannot place it below tau_T): the primary and
        # the measured members go on. Waiting for every member left a primary alone in its
        # group without roles, so without tau_T, planning nothing while holding control.
        tau_p = {c: float(v) for c, v in tau_pq.items() if v is not None}
        floor = self._links.floor(obj, tau_pu)
        if floor is None:
            return []  # no bound of the uplink yet: no threshold, nothing planned
        if tau_p:
            k_auto = 1.0 + max(max(tau_p.values()), 1e-3) / tau_pu  # Eq. 22's upper bound
            k_p = self._settings.k_p or k_auto
            assign = assign_roles_system if self._arbiter is not None else assign_roles
            members = [self.me, *tau_p]
            try:
                ra = assign(self.me, members, tau_p, tau_pu, k_p, floor_s=floor)
            except MMTeleopError:
                ra = assign_roles(self.me, members, tau_p, tau_pu, k_auto, floor_s=floor)
            roles = {c: ra.role_of(c) if c in members else GroupRole.OBSERVER for c in g.consoles}
            k_used, tau_T = ra.k_p, ra.tau_T_s
        else:  # nobody else measured: the primary alone, as a single console (Eq. 12)
            k_used = self._settings.k_p or SM_K_P
            tau_T = max(k_used * tau_pu, floor)
            roles = {c: GroupRole.PRIMARY if c == self.me else GroupRole.OBSERVER
                     for c in g.consoles}  # fmt: skip
        old = view.roles
        changed = old is None or old.roles != roles or abs(old.tau_T_s - tau_T) > TAU_T_CHANGE_S
        if not changed and now - self._last_roles_sent < ROLES_RESEND_S:
            return []
        view.roles = GroupRoles(
            group_id=g.group_id,
            primary=self.me,
            roles=roles,
            k_p=k_used,
            tau_T_s=tau_T,
            t_s=now,
        )
        self._last_roles_sent = now
        return [(c, view.roles) for c in others]

    def forwards(self, req: OperationRequest, src: str) -> bool:
        """Whether :meth:`forward_request` passes ``req`` on (a group member's own
        request to this primary, not an observer's)."""
        g = self._view.group
        roles = self._view.roles
        return (
            g is not None
            and g.primary == self.me
            and req.console_id == src
            and src in g.consoles
            and src != self.me
            and not (roles is not None and roles.roles.get(src) is GroupRole.OBSERVER)
        )

    def forward_request(self, req: OperationRequest, src: str, now: float) -> list[Outgoing]:
        """An auxiliary's request: refused for an observer, else to the node (or to the
        local arbiter in system mode)."""
        g = self._view.group
        roles = self._view.roles
        if g is None or g.primary != self.me or req.console_id != src:
            return []
        if self.forwards(req, src):
            self._members_asked.add(src)
        if roles is not None and roles.roles.get(src) is GroupRole.OBSERVER:
            deny = Deny(
                console_id=src,
                group_id=g.group_id,
                reason=DenyReason.OBSERVER,
                detail=f"{src} is an observer of {g.group_id} (Eq. 20: tau_p^q >= "
                f"tau_T = {roles.tau_T_s:.3f} s) and may not command",
                t_s=now,
            )
            return [(src, deny)]
        if self._arbiter is not None:
            return self.arbitrate(ArbiterEvent.REQUEST, now, request=req)
        return [(self._node_id, req)]

"""Ingress checks: what a console may send, refused before it touches any state.

Rules (each refusal names the problem; nothing is scheduled or changed):

=====================================  ======  =====================================
input                                   status  code
=====================================  ======  =====================================
not JSON / wrong types / NaN, inf       422     ``malformed`` (field named)
too large                               413     ``too_large``
unknown destination or object           404     ``unknown_party``
a kind consoles do not send             403     ``forbidden_kind``
acting for another console              403     ``other_console``
relaying answers when not the primary   403     ``not_primary``
a permission, but not the system mode's
primary of the object's MM/SS group     403     ``forbidden_kind``/``not_primary``
an observer commanding (Eq. 20)         403     ``observer``
commanding without a grant              403     ``no_permission``
wrong joint count                       422     ``wrong_length``
more commands than ``max_commands``     422     ``too_many_commands``
a ``t_e`` past ``max_horizon_s``         422     ``too_far_ahead``
the arm's queue full (``max_queued``)   429     ``queue_full``
target outside the joint limits         422     ``out_of_limits``
``t_e`` not in the future               422     ``late``
over the rate limit                     429     ``rate_limited``
e-stop latched, commanding              409     ``estopped``
commanding after the session's end      409     ``session_ended``
=====================================  ======  =====================================

The arm's own checks (speed, late on arrival, permission on arrival) still apply
after the emulated delay and come back as :class:`~mmteleop.messages.Rejection`.
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING, Any

import numpy as np

from mmteleop import wire
from mmteleop.errors import MessageError, MMTeleopError
from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    DelayRow,
    Deny,
    Grant,
    GroupKind,
    GroupRole,
    GroupRoles,
    OperationRequest,
    Permission,
    PredictedTrajectory,
    Queued,
    Release,
    Released,
)

if TYPE_CHECKING:
    from mmteleop.server.live.engine import LiveEngine
    from mmteleop.server.live.state import LiveState

RELAYED_ANSWERS = (Grant, Queued, Deny, Released)


class IngressError(MMTeleopError):
    """Input refused at the server's door.

    Attributes:
        status: HTTP status for REST (and in the WS error frame).
        code: machine-readable reason (see the table above).
        field: offending field path, if one.
    """

    def __init__(self, status: int, code: str, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.field = field

    @classmethod
    def from_message_error(cls, err: MessageError) -> IngressError:
        return cls(422, "malformed", str(err), err.field)


def check(engine: LiveEngine, console: str, dst: str, msg: BaseMessage, now: float) -> None:
    """Raise :class:`IngressError` unless console ``console`` may send ``msg`` to ``dst``."""
    if dst == console:
        raise IngressError(422, "unknown_party", f"{console} cannot send to itself")
    if dst not in engine.parties and dst not in engine.console_ids:
        known = [*engine.parties, *engine.console_ids]
        raise IngressError(
            404, "unknown_party", f"unknown destination {dst!r}; parties: {known}", "dst"
        )
    if isinstance(msg, CommandSequence | OperationRequest) and engine.ended(now):
        raise IngressError(409, "session_ended", engine.ended_detail(now))
    rights = engine.rights
    if isinstance(msg, CommandSequence):
        _check_commands(engine, console, dst, msg, now)
    elif isinstance(msg, OperationRequest):
        _check_request(engine, console, msg, now)
    elif isinstance(msg, Release):
        if msg.console_id != console and not rights.is_primary_of(console, msg.console_id, now):
            raise IngressError(
                403,
                "other_console",
                f"{console} may not release for {msg.console_id}",
                "console_id",
            )
    elif isinstance(msg, DelayProbe):
        _same(console, msg.sender, "sender")
    elif isinstance(msg, DelayEcho):
        _same(console, msg.receiver, "receiver")
    elif isinstance(msg, DelayRow | PredictedTrajectory):
        _same(console, msg.console_id, "console_id")
    elif isinstance(msg, GroupRoles):
        _same(console, msg.primary, "primary")
        if not rights.is_primary_of(console, None, now, group_id=msg.group_id):
            raise IngressError(
                403,
                "not_primary",
                f"{console} is not the primary of group {msg.group_id}; only it announces roles",
            )
    elif isinstance(msg, Permission):
        _check_permission(engine, console, dst, msg)
    elif isinstance(msg, RELAYED_ANSWERS):
        if dst != msg.console_id or not rights.is_primary_of(console, msg.console_id, now):
            raise IngressError(
                403,
                "not_primary",
                f"{console} may relay a {wire.kind_of(msg)} only to an "
                "auxiliary of its own MM/SS group as its primary",
            )
    else:
        raise IngressError(
            403, "forbidden_kind", f"consoles may not send {wire.kind_of(msg)!r} messages"
        )


def _same(console: str, claimed: str, field: str) -> None:
    if claimed != console:
        raise IngressError(
            403, "other_console", f"{console} may not send as {claimed} ({field})", field
        )


def _check_permission(engine: LiveEngine, console: str, dst: str, perm: Permission) -> None:
    """Only in the MM/SS system mode, only the group's primary, for its own object."""
    table = engine.node.table
    grp = table.group_of_console(console) if table is not None else None
    if grp is None or not engine.rights.system_mode(grp):
        raise IngressError(
            403,
            "forbidden_kind",
            f"{console} may not issue permissions: only the primary of an MM/SS group "
            "in the system mode (method.arbiter = 'primary') does",
        )
    if grp.primary != console:
        raise IngressError(
            403, "not_primary", f"{console} is not the primary of group {grp.group_id}"
        )
    if perm.object_id not in grp.objects or dst != perm.object_id:
        raise IngressError(
            403,
            "other_object",
            f"permission for {perm.object_id} sent to {dst}; group {grp.group_id} "
            f"has {list(grp.objects)}",
            "object_id",
        )
    strangers = sorted(set(perm.consoles) - set(grp.consoles))
    if strangers:
        raise IngressError(
            403,
            "not_in_group",
            f"{strangers} are not in group {grp.group_id} ({list(grp.consoles)})",
            "consoles",
        )


def _check_request(engine: LiveEngine, console: str, req: OperationRequest, now: float) -> None:
    if req.console_id != console and not engine.rights.is_primary_of(
        console, req.console_id, now=now
    ):
        raise IngressError(
            403, "other_console", f"{console} may not request for {req.console_id}", "console_id"
        )
    unknown = [g for g in req.object_ids if g not in engine.remotes]
    if unknown:
        raise IngressError(
            404,
            "unknown_party",
            f"unknown objects {unknown}; objects: {list(engine.remotes)}",
            "object_ids",
        )


def _check_commands(
    engine: LiveEngine, console: str, dst: str, seq: CommandSequence, now: float
) -> None:
    _same(console, seq.origin, "origin")
    remote = engine.remotes.get(seq.object_id)
    if remote is None:
        raise IngressError(
            404,
            "unknown_party",
            f"unknown object {seq.object_id!r}; objects: {list(engine.remotes)}",
            "object_id",
        )
    if dst in engine.remotes and dst != seq.object_id:
        raise IngressError(
            422, "unknown_party", f"sequence for {seq.object_id} sent to {dst}", "object_id"
        )
    n = len(seq.commands)
    if n > engine.max_commands:
        raise IngressError(
            422,
            "too_many_commands",
            f"{n} commands in one sequence; the limit is {engine.max_commands} "
            "(send longer plans in chunks)",
            "commands",
        )
    t_last = seq.commands[-1].t_e  # t_e strictly increases (checked by the model)
    if t_last > now + engine.max_horizon_s:
        raise IngressError(
            422,
            "too_far_ahead",
            f"commands[{n - 1}].t_e = {t_last:.6g} s is more than {engine.max_horizon_s:g} s "
            f"after the server's time {now:.3f} s",
            f"commands[{n - 1}].t_e",
        )
    queued = remote.queued
    if queued + n > engine.max_queued:
        raise IngressError(
            429,
            "queue_full",
            f"{seq.object_id} has {queued} setpoints queued; {n} more would pass the "
            f"limit of {engine.max_queued}",
        )
    arm = remote.plant.arm
    lo, hi = arm.limits.lower, arm.limits.upper
    for i, c in enumerate(seq.commands):
        if len(c.q) != arm.nq:
            raise IngressError(
                422,
                "wrong_length",
                f"commands[{i}].q has {len(c.q)} joints; {seq.object_id} has {arm.nq}",
                f"commands[{i}].q",
            )
        q = np.asarray(c.q)
        bad = np.flatnonzero((q < lo) | (q > hi))
        if bad.size:
            j = int(bad[0])
            raise IngressError(
                422,
                "out_of_limits",
                f"commands[{i}].q[{j}] = {q[j]:.4f} rad is outside "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] ({arm.joint_names[j]})",
                f"commands[{i}].q[{j}]",
            )
        if not c.t_e > now:
            raise IngressError(
                422,
                "late",
                f"commands[{i}].t_e = {c.t_e:.3f} s is not in the future (server time {now:.3f} s)",
                f"commands[{i}].t_e",
            )
    if engine.estop is not None:
        who = engine.latch.describe()
        raise IngressError(409, "estopped", f"e-stop latched by {who}; reset first")
    grp = engine.node.table.group_of_console(console) if engine.node.table else None
    if grp is not None and grp.group_kind is GroupKind.MM_SS:
        roles = engine.roles.get(grp.group_id)
        if roles is not None and roles.roles.get(console) is GroupRole.OBSERVER:
            raise IngressError(
                403,
                "observer",
                f"{console} is an observer of MM/SS group "
                f"{grp.group_id} (Eq. 20) and may not command",
            )
    if seq.shared and (grp is None or grp.primary != console):
        raise IngressError(
            403,
            "not_primary",
            f"{console} is not a primary; only the primary sends shared (fused) sequences",
        )
    if not engine.rights.may_command(console, seq.object_id, now):
        holders = engine.node.zeta()["o"]
        raise IngressError(
            403,
            "no_permission",
            f"{console} holds no permission for "
            f"{seq.object_id}; holding now: "
            f"{sorted(c for c, b in holders.items() if b)}",
        )


def log_reject(state: LiveState, who: str, err: IngressError, raw: str | None) -> None:
    """Log a refusal with at most ``reject_raw_bytes`` of the input, within the token's budget.

    The row keeps the reason, the input's size and SHA-256 and an excerpt of its
    start (``raw``, ``truncated`` if cut). Once a token has had
    ``reject_log_bytes`` of excerpts stored this run, its refusals keep their
    reason but no excerpt (``raw_dropped``), so refused input cannot fill the disk.
    """
    s = state.settings
    info: dict[str, Any] | None = None
    if raw is not None:
        data = raw.encode("utf-8", "replace")
        used = state.limits.reject_bytes.get(who, 0)
        room = max(0, min(s.reject_raw_bytes, s.reject_log_bytes - used))
        excerpt = data[:room].decode("utf-8", "ignore")
        state.limits.reject_bytes[who] = used + len(excerpt)
        info = {
            "raw": excerpt if room else None,
            "raw_bytes": len(data),
            "raw_sha256": hashlib.sha256(data).hexdigest(),
            "truncated": len(excerpt.encode()) < len(data),
        }
        if not room:
            info["raw_dropped"] = "this token's budget of logged refused bytes is used up"
    state.engine.reject(who, state.now(), err.code, err.detail, info)

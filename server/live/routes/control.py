"""``/consoles/{console_id}``: requests, releases and commands; ``/safety``: e-stop and reset.

Everything an operator does over REST enters the system exactly like a message
from its console's socket: checked (:mod:`mmteleop.server.live.guard`), logged, then sent
over the console's emulated links. Answers (grants, rejections) come back over
the console's WebSocket; the REST answer says where the message went and when it
is due there.
"""

from __future__ import annotations

from typing import Any, TypeVar

from fastapi import APIRouter, status
from pydantic import BaseModel, ConfigDict, Field, field_validator

from mmteleop import wire
from mmteleop.errors import MMTeleopError
from mmteleop.messages import BaseMessage, CommandSequence, GroupKind, OperationRequest, Release
from mmteleop.messages.base import PartyId, check_unique
from mmteleop.parties import NODE_ID
from mmteleop.server.live import guard
from mmteleop.server.live.auth import Role
from mmteleop.server.live.deps import OperatorDep, SafetyDep, StateDep
from mmteleop.server.live.estop import ResetRefused
from mmteleop.server.live.faults import EngineFailed
from mmteleop.server.live.guard import IngressError
from mmteleop.server.live.state import LiveState

T = TypeVar("T")
router = APIRouter(prefix="/consoles/{console_id}", tags=["control"])
safety = APIRouter(prefix="/safety", tags=["safety"])


class Accepted(BaseModel):
    """Where a message went and when it is due there."""

    kind: str = Field(description="Message kind.")
    dst: str = Field(description="Party it was sent to.")
    t_sent: float = Field(description="Session time it entered the system [s].")
    t_due: float | None = Field(description="Emulated arrival time [s]; None if the link lost it.")


def _send(state: LiveState, console: str, dst: str, msg: BaseMessage) -> Accepted:
    now = state.now()
    try:
        guard.check(state.engine, console, dst, msg, now)
    except IngressError as err:
        guard.log_reject(state, console, err, msg.model_dump_json())
        raise
    due = state.engine.ingress(console, dst, msg, now)
    return Accepted(kind=wire.kind_of(msg), dst=dst, t_sent=now, t_due=due)


async def _answer(state: LiveState, answer: T) -> T:
    """``answer``, once the rows it acknowledges are committed (the writer thread's)."""
    await state.log.committed()
    return answer


def _group(state: LiveState, console: str) -> Any:
    now = state.now()
    state.engine.pump(now)
    if state.engine.ended(now):
        raise IngressError(409, "session_ended", state.engine.ended_detail(now))
    table = state.engine.node.table
    grp = table.group_of_console(console) if table else None
    if grp is None:
        sub = state.engine.node.subtask
        raise IngressError(
            409, "not_in_group", f"{console} is in no group of the current sub-task ({sub})"
        )
    return grp


class RequestBody(BaseModel):
    """Optional: which objects (default, or an empty list: all of the console's group)."""

    model_config = ConfigDict(extra="forbid")

    object_ids: list[PartyId] | None = Field(
        default=None,
        max_length=64,
        json_schema_extra={"uniqueItems": True},
        description="Objects to operate, each at most once.",
    )

    @field_validator("object_ids")
    @classmethod
    def _unique(cls, ids: list[str] | None) -> list[str] | None:
        if ids is not None:
            check_unique("object_ids", ids)
        return ids


@router.post("/request", status_code=status.HTTP_202_ACCEPTED, summary="Ask to operate")
async def request(
    console_id: str, state: StateDep, who: OperatorDep, body: RequestBody | None = None
) -> Accepted:
    """Send an operation request (via the primary for an MM/SS auxiliary, Eqs. 17-19)."""
    who.require_console(console_id)
    grp = _group(state, console_id)
    objs = body.object_ids if body and body.object_ids else list(grp.objects)
    req = OperationRequest(
        console_id=console_id, group_id=grp.group_id, object_ids=objs, t_s=state.now()
    )
    mm_aux = grp.group_kind is GroupKind.MM_SS and grp.primary not in (None, console_id)
    dst = grp.primary if mm_aux and grp.primary in state.engine.sockets.sinks else NODE_ID
    return await _answer(state, _send(state, console_id, dst, req))


@router.post("/release", status_code=status.HTTP_202_ACCEPTED, summary="Give the permission back")
async def release(console_id: str, state: StateDep, who: OperatorDep) -> Accepted:
    who.require_console(console_id)
    grp = _group(state, console_id)
    rel = Release(console_id=console_id, group_id=grp.group_id, t_s=state.now())
    return await _answer(state, _send(state, console_id, NODE_ID, rel))


@router.post("/commands", status_code=status.HTTP_202_ACCEPTED, summary="Submit a command sequence")
async def commands(
    console_id: str, seq: CommandSequence, state: StateDep, who: OperatorDep
) -> Accepted:
    """To the arm (SM groups, MM/SS primary) or to the primary (MM/SS auxiliary, Eq. 23)."""
    who.require_console(console_id)
    grp = _group(state, console_id)
    aux = grp.group_kind is GroupKind.MM_SS and grp.primary not in (None, console_id)
    dst = grp.primary if aux else seq.object_id
    return await _answer(state, _send(state, console_id, dst, seq))


class EstopBody(BaseModel):
    reason: str = Field(default="", max_length=500)


@safety.post(
    "/estop",
    summary="Emergency stop: latch on every arm",
    responses={403: {"description": "Observer tokens may not stop."}},
)
async def estop(state: StateDep, who: SafetyDep, body: EstopBody | None = None) -> dict[str, Any]:
    """Every arm holds and refuses commands; every console is told who pressed it."""
    e = state.engine.press_estop(who.name, state.now(), body.reason if body else "")
    return await _answer(
        state,
        {"latched": True, "by": e.by, "t": e.t, "pressed_by": who.name,
         "pressers": state.engine.latch.pressers},
    )  # fmt: skip


@safety.post(
    "/reset",
    summary="Clear a latched e-stop (who pressed it, or a supervisor)",
    responses={
        403: {"description": "Not the presser nor a supervisor."},
        409: {"description": "No e-stop is latched."},
    },
)
async def reset(state: StateDep, who: SafetyDep) -> dict[str, Any]:
    """A deliberate reset: the arms keep holding; motion restarts only with new commands."""
    try:
        state.engine.reset(who.name, state.now(), supervisor=who.role is Role.SUPERVISOR)
    except EngineFailed:
        raise
    except ResetRefused as err:
        raise IngressError(403, err.code, str(err)) from None
    except MMTeleopError as err:
        raise IngressError(409, "not_estopped", str(err)) from None
    standing = state.engine.latch.pressers
    return await _answer(state, {"latched": bool(standing), "pressers": standing, "by": who.name,
                                 "t": state.now()})  # fmt: skip

"""FastAPI dependencies as ``Annotated`` aliases: the server state and the caller.

Every dependency and route handler of the live server is ``async def``: FastAPI runs
plain ``def`` handlers in a thread pool, and the engine and the log belong to the
event-loop thread (one thread, no locks).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from mmteleop.server.live.auth import AuthError, Principal
from mmteleop.server.live.gate import bearer
from mmteleop.server.live.state import LiveState


async def get_state(request: Request) -> LiveState:
    """The running server's state."""
    state: LiveState = request.app.state.live
    return state


StateDep = Annotated[LiveState, Depends(get_state)]


async def get_principal(
    request: Request,
    state: StateDep,
    authorization: Annotated[str | None, Header(description="Bearer <operator token>")] = None,
) -> Principal:
    """The caller from ``Authorization: Bearer <token>``; 401 missing/unknown, 429 flooding.

    The :class:`~mmteleop.server.live.gate.Gate` has checked it (and taken its rate limit)
    before the body was read; this only picks it up.
    """
    checked = request.scope.get("state", {}).get("principal")
    if isinstance(checked, Principal):
        return checked
    p = state.tokens.check(bearer(authorization))
    if not state.limiter(p).allow(state.now()):
        raise AuthError(
            429,
            "rate_limited",
            f"{p.name} is over {state.settings.rest_rate_per_s:g} requests per second",
        )
    return p


PrincipalDep = Annotated[Principal, Depends(get_principal)]


async def get_operator(p: PrincipalDep) -> Principal:
    """The caller, who must be an operator (403 for observers)."""
    p.require_console()
    return p


OperatorDep = Annotated[Principal, Depends(get_operator)]


async def get_safety(p: PrincipalDep) -> Principal:
    """The caller, who may press or reset an e-stop (operators, supervisors; 403 observers)."""
    p.require_safety()
    return p


SafetyDep = Annotated[Principal, Depends(get_safety)]

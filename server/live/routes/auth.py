"""``/auth``: who am I, and short-lived WebSocket tickets."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from mmteleop.server.live.deps import PrincipalDep, StateDep

router = APIRouter(prefix="/auth", tags=["auth"])


@router.get("/whoami", summary="The caller's name and role")
async def whoami(who: PrincipalDep) -> dict[str, Any]:
    return {"name": who.name, "role": who.role.value, "console_id": who.console_id}


@router.post("/ticket", summary="A single-use WebSocket ticket")
async def ticket(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """Send ``{"type": "auth", "ticket": ...}`` as the first WebSocket frame within its TTL."""
    ttl = state.settings.ticket_ttl_s
    return {"ticket": state.tokens.issue_ticket(who, state.now(), ttl), "expires_in_s": ttl}

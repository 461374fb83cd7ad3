"""``/tokens/{name}``: a supervisor revokes or reissues a party's token while the session runs.

Revoking refuses the token (REST, WebSocket, tickets) from then on and closes the
party's sockets with code 4401; reissuing does the same and answers the party's new
token, once (the supervisor hands it to the operator, docs/deployment.md "Tokens").
The token file is rewritten and the log keeps the new token hashes (a resumed
session keeps the reissued token) and one ``token`` event per action (who, whom,
which; never a token).
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter

from mmteleop.server.live.auth import AuthError, Principal, Role
from mmteleop.server.live.deps import PrincipalDep, StateDep
from mmteleop.server.live.state import LiveState

router = APIRouter(prefix="/tokens", tags=["tokens"])

REVOKED_CLOSE = 4401
"""Close code of a socket whose token was revoked (as a failed authentication)."""


def _supervisor(who: Principal, name: str) -> None:
    if who.role is not Role.SUPERVISOR:
        raise AuthError(403, "not_supervisor",
                        f"{who.name} is {who.role.noun} token; only a supervisor "
                        "may revoke or reissue tokens")  # fmt: skip
    if name == who.name:
        raise AuthError(409, "own_token",
                        f"{who.name} may not revoke or reissue its own token")  # fmt: skip


def _apply(state: LiveState, who: Principal, name: str, action: str) -> dict[str, Any]:
    _supervisor(who, name)
    if action == "revoke":
        party = state.tokens.revoke(name)
        token = None
    else:
        token = state.tokens.reissue(name)
        party = state.tokens.parties[name]
    closed = 0
    for conn in list(state.sockets.get(name, ())):
        conn.close(REVOKED_CLOSE)
        closed += 1
    now = state.now()
    state.tokens.write(state.settings.resolved_token_file())
    state.log.set("token_hashes", json.dumps(state.tokens.hashes()))
    state.log.append(now, "event", src=who.name, kind="token",
                     body={"action": action, "party": name, "sockets_closed": closed})  # fmt: skip
    answer: dict[str, Any] = {"party": name, "role": party.role.value, "action": action,
                              "sockets_closed": closed, "t": now}  # fmt: skip
    if token is not None:
        answer["token"] = token
    return answer


@router.post("/{name}/revoke", summary="Revoke a party's token (supervisor)")
async def revoke(name: str, state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """The token is refused from now on and the party's sockets close (4401)."""
    answer = _apply(state, who, name, "revoke")
    await state.log.committed()
    return answer


@router.post("/{name}/reissue", summary="Issue a party a new token (supervisor)")
async def reissue(name: str, state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """A new token for the party (answered once); the old one is revoked as above."""
    answer = _apply(state, who, name, "reissue")
    await state.log.committed()
    return answer

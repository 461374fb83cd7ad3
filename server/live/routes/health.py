"""``GET /health``: liveness, no token needed.

``status`` is ``ok``; ``ended`` once the session is past its ``duration_s`` (reads
still answer, commands get 409 ``session_ended``); ``error`` (HTTP 503) when the
scheduler has failed (``failure`` says where and why; every arm holds).

With ``?challenge=C`` a server started by ``mmteleop up`` (a launch nonce in its
settings) also answers ``proof``: an HMAC keyed with the nonce over C and its
token digest, which only the launcher can check (:mod:`mmteleop.ownership`).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from mmteleop.ownership import CHALLENGE_PATTERN, health_proof, tokens_digest
from mmteleop.server.live.deps import StateDep

router = APIRouter(tags=["health"])


@router.get(
    "/health",
    summary="Liveness (no token)",
    responses={503: {"description": "The scheduler failed; every arm holds."}},
)
async def health(
    state: StateDep,
    challenge: Annotated[
        str | None,
        Query(pattern=CHALLENGE_PATTERN, description="The launcher's challenge (hex)."),
    ] = None,
) -> Any:
    """Whether the server runs, its session time and how far behind the clock it is."""
    eng = state.engine
    now = state.now()
    failure = eng.failure
    if failure is not None:
        status = "error"
    elif now >= state.scenario.end_s:  # a repeating scenario never ends
        status = "ended"
    else:
        status = "ok"
    body: dict[str, Any] = {
        "status": status,
        "t": now,
        "t_engine": eng.t,
        "duration_s": state.scenario.duration_s,
        "scenario": state.scenario.name,
        "estop": eng.estop is not None,
        "estop_by": eng.latch.pressers,
        "lag": eng.lag.summary(),
        "delivery": state.delivery.summary(),
        "connected": sorted(eng.sockets.sinks),
        "failure": None if failure is None else failure.as_dict(),
    }
    nonce = state.settings.launch_nonce
    if challenge is not None and nonce:
        body["proof"] = health_proof(nonce, challenge, tokens_digest(state.tokens.hashes()))
    if failure is not None:
        return JSONResponse(body, status_code=503)
    return body

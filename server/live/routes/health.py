"""``GET /health``: liveness, no token needed."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.live.deps import StateDep

router = APIRouter(tags=["health"])


@router.get("/health", summary="Liveness (no token)")
async def health(state: StateDep) -> dict[str, Any]:
    """Whether the server runs, its session time and how far behind the clock it is."""
    eng = state.engine
    return {
        "status": "ok",
        "t": state.now(),
        "scenario": state.scenario.name,
        "estop": eng.estop is not None,
        "lag": eng.lag.summary(),
        "connected": sorted(eng.sinks),
    }

"""``/session``: scenario and session state (parties, groups, ζ, queues, delays, schedule)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.live.deps import PrincipalDep, StateDep
from server.live.snapshot import session_snapshot

router = APIRouter(prefix="/session", tags=["session"])


def _snap(state: StateDep) -> dict[str, Any]:
    return session_snapshot(state.engine, state.now())


@router.get("", summary="Everything about the session now")
async def session(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """Parties, groups, roles, ζ, queues, delay matrices, schedule, arms, e-stop, time base."""
    return {**_snap(state), "time_base": state.time_base(), "you": who.name, "role": who.role}


@router.get("/scenario", summary="The scenario the server runs")
async def scenario(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """The scenario as JSON (parse with ``scenarios.config.parse_scenario``)."""
    return state.scenario.model_dump(mode="json", exclude_unset=True)


@router.get("/parties", summary="Consoles, objects and the node")
async def parties(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    """Party ids and which consoles are connected."""
    s = _snap(state)
    return {k: s[k] for k in ("consoles", "objects", "node", "connected")}


@router.get("/groups", summary="Group table of the current sub-task and announced roles")
async def groups(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    s = _snap(state)
    return {"subtask": s["subtask"], "groups": s["groups"], "roles": s["roles"]}


@router.get("/zeta", summary="Operating-state vector ζ (Eqs. 17-19)")
async def zeta(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return dict(_snap(state)["zeta"])


@router.get("/queues", summary="Request sets δ_i per group")
async def queues(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return dict(_snap(state)["queues"])


@router.get("/delays", summary="The node's delay matrices (T_c, T_u, T_d, T'_u, T'_d) [s]")
async def delays(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    links = state.engine.links
    emulated = {
        f"{s}->{d}": links.spec(s, d).to_dict()
        for s in [*state.scenario.party_ids, "S"]
        for d in [*state.scenario.party_ids, "S"]
        if s != d
    }
    return {
        "estimated": state.engine.node.delays.to_dict(),
        "emulated": emulated,
        "emulation_on": state.engine.emulate,
    }


@router.get("/schedule", summary="The sub-task schedule")
async def schedule(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return state.engine.node.schedule.model_dump(mode="json")


@router.get("/time", summary="The common time base")
async def time_base(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return state.time_base()

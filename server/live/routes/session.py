"""``/session``: scenario and session state (parties, groups, ζ, queues, delays, schedule).

Documents come from the read cache (:mod:`server.live.reads`): built at most every
``read_period_s`` of session time however many ask, answered as JSON bytes.
"""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from mmteleop.clock import is_realtime
from server.live.deps import PrincipalDep, StateDep
from server.live.reads import FOREVER, json_response, to_json
from server.live.snapshot import session_snapshot

router = APIRouter(prefix="/session", tags=["session"], default_response_class=JSONResponse)


async def _turn(state: StateDep, gap_s: float = 0.004, tries: int = 5) -> None:
    """Wait (a few item periods at most) until the engine's next item is ``gap_s`` away:
    a read then runs between the scheduler's items, not in front of one (real time only:
    on a virtual clock nothing moves while a read waits)."""
    if not is_realtime(state.clock):
        return
    for _ in range(tries):
        gap = state.engine.next_due() - state.now()
        if gap >= gap_s:
            return
        await asyncio.sleep(max(gap, 0.0) + 0.0005)


def _snap(state: StateDep) -> dict[str, Any]:
    now = state.now()
    doc: dict[str, Any] = state.reads.get("session", now,
                                          lambda: session_snapshot(state.engine, now),
                                          version=state.engine.counts["in"])  # fmt: skip
    return doc


def _part(state: StateDep, name: str, build: Any, period_s: float | None = None) -> Response:
    """A cached document's JSON bytes (encoded once per build, too)."""
    body: bytes = state.reads.get(name, state.now(), lambda: to_json(build()), period_s,
                                  state.engine.counts["in"])  # fmt: skip
    return json_response(body)


@router.get("", summary="Everything about the session now", response_model=None)
async def session(state: StateDep, who: PrincipalDep) -> Response:
    """Parties, groups, roles, ζ, queues, delay matrices, schedule, arms, e-stop, time base."""
    await _turn(state)
    doc = {**_snap(state), "time_base": state.time_base(), "you": who.name, "role": who.role}
    return json_response(to_json(doc))


@router.get("/scenario", summary="The scenario the server runs", response_model=None)
async def scenario(state: StateDep, who: PrincipalDep) -> Response:
    """The scenario as JSON (parse with ``scenarios.config.parse_scenario``)."""
    await _turn(state)
    return _part(state, "scenario",
                 lambda: state.scenario.model_dump(mode="json", exclude_unset=True),
                 FOREVER)  # fmt: skip


@router.get("/parties", summary="Consoles, objects and the node", response_model=None)
async def parties(state: StateDep, who: PrincipalDep) -> Response:
    """Party ids and which consoles are connected."""
    await _turn(state)
    s = _snap(state)
    return _part(state, "parties", lambda: {k: s[k] for k in ("consoles", "objects", "node",
                                                               "connected")})  # fmt: skip


@router.get("/groups", summary="Group table of the current sub-task and announced roles",
            response_model=None)  # fmt: skip
async def groups(state: StateDep, who: PrincipalDep) -> Response:
    await _turn(state)
    s = _snap(state)
    return _part(state, "groups",
                 lambda: {"subtask": s["subtask"], "groups": s["groups"], "roles": s["roles"]})


@router.get("/zeta", summary="Operating-state vector ζ (Eqs. 17-19)", response_model=None)
async def zeta(state: StateDep, who: PrincipalDep) -> Response:
    await _turn(state)
    s = _snap(state)
    return _part(state, "zeta", lambda: dict(s["zeta"]))


@router.get("/queues", summary="Request sets δ_i per group", response_model=None)
async def queues(state: StateDep, who: PrincipalDep) -> Response:
    await _turn(state)
    s = _snap(state)
    return _part(state, "queues", lambda: dict(s["queues"]))


def _delays(state: StateDep) -> dict[str, Any]:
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


@router.get("/delays", summary="The node's delay matrices (T_c, T_u, T_d, T'_u, T'_d) [s]",
            response_model=None)  # fmt: skip
async def delays(state: StateDep, who: PrincipalDep) -> Response:
    await _turn(state)
    return _part(state, "delays", lambda: _delays(state))


@router.get("/schedule", summary="The sub-task schedule", response_model=None)
async def schedule(state: StateDep, who: PrincipalDep) -> Response:
    await _turn(state)
    return _part(state, "schedule", lambda: state.engine.node.schedule.model_dump(mode="json"))


@router.get("/time", summary="The common time base")
async def time_base(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return state.time_base()

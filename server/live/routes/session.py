"""``/session``: scenario and session state (parties, groups, ζ, queues, delays, schedule).

Documents come from the read cache (:mod:`mmteleop.server.live.reads`): built at most every
``read_period_s`` of session time however many ask, answered as JSON bytes. Each
document's bytes are made by one function of :data:`READS`; the routes below are
what the API documents, while :class:`mmteleop.server.live.reads.FastReads` answers the same
functions' bytes before FastAPI's routing (docs/live_server.md, "Reads").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from mmteleop.server.live.auth import Principal
from mmteleop.server.live.deps import PrincipalDep, StateDep
from mmteleop.server.live.reads import FOREVER, json_response, to_json
from mmteleop.server.live.snapshot import session_snapshot
from mmteleop.server.live.state import LiveState

router = APIRouter(prefix="/session", tags=["session"], default_response_class=JSONResponse)


def _snap(state: LiveState) -> dict[str, Any]:
    now = state.now()
    doc: dict[str, Any] = state.reads.get("session", now,
                                          lambda: session_snapshot(state.engine, now),
                                          version=state.engine.counts["in"])  # fmt: skip
    return doc


def _part(state: LiveState, name: str, build: Callable[[], Any],
          period_s: float | None = None) -> bytes:  # fmt: skip
    """A cached document's JSON bytes (encoded once per build, too)."""
    body: bytes = state.reads.get(name, state.now(), lambda: to_json(build()), period_s,
                                  state.engine.counts["in"])  # fmt: skip
    return body


def _session(state: LiveState, who: Principal) -> bytes:
    doc = {**_snap(state), "time_base": state.time_base(), "you": who.name, "role": who.role}
    return to_json(doc)


def _scenario(state: LiveState, who: Principal) -> bytes:
    return _part(state, "scenario",
                 lambda: state.scenario.model_dump(mode="json", exclude_unset=True),
                 FOREVER)  # fmt: skip


def _parties(state: LiveState, who: Principal) -> bytes:
    s = _snap(state)
    keys = ("consoles", "objects", "node", "connected")
    return _part(state, "parties", lambda: {k: s[k] for k in keys})


def _groups(state: LiveState, who: Principal) -> bytes:
    s = _snap(state)
    keys = ("subtask", "groups", "roles")
    return _part(state, "groups", lambda: {k: s[k] for k in keys})


def _zeta(state: LiveState, who: Principal) -> bytes:
    s = _snap(state)
    return _part(state, "zeta", lambda: dict(s["zeta"]))


def _queues(state: LiveState, who: Principal) -> bytes:
    s = _snap(state)
    return _part(state, "queues", lambda: dict(s["queues"]))


def _delay_doc(state: LiveState) -> dict[str, Any]:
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


def _delays(state: LiveState, who: Principal) -> bytes:
    return _part(state, "delays", lambda: _delay_doc(state))


def _schedule(state: LiveState, who: Principal) -> bytes:
    return _part(state, "schedule", lambda: state.engine.node.schedule.model_dump(mode="json"))


READS: dict[str, Callable[[LiveState, Principal], bytes]] = {
    "/session": _session,
    "/session/scenario": _scenario,
    "/session/parties": _parties,
    "/session/groups": _groups,
    "/session/zeta": _zeta,
    "/session/queues": _queues,
    "/session/delays": _delays,
    "/session/schedule": _schedule,
}
"""The JSON bytes of every ``GET /session...`` document by path (``/session/time``
is answered by its route: it is the time base itself, never cached)."""


def rebuild_cost(state: LiveState, scope: Any) -> float:
    """Loop time [s] a ``GET /session...`` now may spend rebuilding stale documents (its
    turn books it: mmteleop.server.live.turns); 0 for any other request."""
    if scope.get("method") != "GET" or scope.get("path") not in READS:
        return 0.0
    return state.reads.rebuild_cost_s(state.now(), state.engine.counts["in"])


async def _answer(path: str, state: LiveState, who: Principal) -> Response:
    return json_response(READS[path](state, who))


@router.get("", summary="Everything about the session now", response_model=None)
async def session(state: StateDep, who: PrincipalDep) -> Response:
    """Parties, groups, roles, ζ, queues, delay matrices, schedule, arms, e-stop, time base."""
    return await _answer("/session", state, who)


@router.get("/scenario", summary="The scenario the server runs", response_model=None)
async def scenario(state: StateDep, who: PrincipalDep) -> Response:
    """The scenario as JSON (parse with ``mmteleop.scenarios.schema.config.parse_scenario``)."""
    return await _answer("/session/scenario", state, who)


@router.get("/parties", summary="Consoles, objects and the node", response_model=None)
async def parties(state: StateDep, who: PrincipalDep) -> Response:
    """Party ids and which consoles are connected."""
    return await _answer("/session/parties", state, who)


@router.get("/groups", summary="Group table of the current sub-task and announced roles",
            response_model=None)  # fmt: skip
async def groups(state: StateDep, who: PrincipalDep) -> Response:
    return await _answer("/session/groups", state, who)


@router.get("/zeta", summary="Operating-state vector ζ (Eqs. 17-19)", response_model=None)
async def zeta(state: StateDep, who: PrincipalDep) -> Response:
    return await _answer("/session/zeta", state, who)


@router.get("/queues", summary="Request sets δ_i per group", response_model=None)
async def queues(state: StateDep, who: PrincipalDep) -> Response:
    return await _answer("/session/queues", state, who)


@router.get("/delays", summary="The node's delay matrices (T_c, T_u, T_d, T'_u, T'_d) [s]",
            response_model=None)  # fmt: skip
async def delays(state: StateDep, who: PrincipalDep) -> Response:
    return await _answer("/session/delays", state, who)


@router.get("/schedule", summary="The sub-task schedule", response_model=None)
async def schedule(state: StateDep, who: PrincipalDep) -> Response:
    return await _answer("/session/schedule", state, who)


@router.get("/time", summary="The common time base")
async def time_base(state: StateDep, who: PrincipalDep) -> dict[str, Any]:
    return state.time_base()

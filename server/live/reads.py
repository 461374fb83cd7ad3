"""Reads off the scheduler's path: session documents built at a bounded rate.

Every ``GET /session...`` used to build its document from the engine and have
FastAPI encode it, on the event loop that also stamps and delivers messages: a
flood of reads delayed the scheduler's items (lag p99 326 -> 2 399 ms).
:class:`ReadCache` builds each document at most once per ``period_s`` of session
time, however many read it, and the routes answer with its JSON bytes directly
(no response model, no ``jsonable_encoder``). A document is then up to
``period_s`` old; its ``t`` and ``t_engine`` say when it was taken, and the
per-request parts (the time base, who asks) are always fresh.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import Any

from fastapi.encoders import jsonable_encoder
from fastapi.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send


def to_json(obj: Any) -> bytes:
    """JSON as Starlette's ``JSONResponse`` writes it (compact, no NaN)."""
    return json.dumps(obj, ensure_ascii=False, allow_nan=False, separators=(",", ":"),
                      default=jsonable_encoder).encode()  # fmt: skip


def json_response(body: bytes) -> Response:
    return Response(content=body, media_type="application/json")


class ReadCache:
    """Documents by name, each rebuilt at most once per ``period_s`` [s] of session time.

    The caller passes the session time; ``timer`` (CPU-side, for the build times
    only) measures how long each build took, so that a read that will rebuild can
    book that much loop time (:meth:`rebuild_cost_s`, :mod:`mmteleop.server.live.turns`).
    """

    def __init__(self, period_s: float, timer: Callable[[], float] = time.perf_counter) -> None:
        if not period_s >= 0:
            raise ValueError(f"period_s must be >= 0 s, got {period_s!r}")
        self.period_s = period_s
        self._timer = timer
        self._docs: dict[str, tuple[float, int, Any, float]] = {}  # at, version, doc, period
        self._cost: dict[str, float] = {}  # name -> how long its last build took [s]
        self.builds = 0

    def _fresh(self, entry: tuple[float, int, Any, float], now: float, version: int) -> bool:
        return entry[1] == version and 0 <= now - entry[0] < entry[3]

    def rebuild_cost_s(self, now: float, version: int) -> float:
        """How long rebuilding every stale document took last time [s]: what a read now
        may spend beyond answering (an over-estimate: one read rebuilds what it needs)."""
        return sum(self._cost.get(name, 0.0) for name, e in self._docs.items()
                   if not self._fresh(e, now, version))  # fmt: skip

    def get(self, name: str, now: float, build: Callable[[], Any],
            period_s: float | None = None, version: int = 0) -> Any:  # fmt: skip
        """The document ``name`` as of at most ``period_s`` (default: the cache's) ago,
        and of the same ``version`` (the engine's count of input: a client reading
        after its own call sees what the call did)."""
        hit = self._docs.get(name)
        period = self.period_s if period_s is None else period_s
        if hit is not None and self._fresh(hit, now, version):
            return hit[2]
        t0 = self._timer()
        doc = build()
        self._cost[name] = self._timer() - t0
        self.builds += 1
        self._docs[name] = (now, version, doc, period)
        return doc


FOREVER = math.inf
"""A period for documents that never change while the server runs (the scenario)."""


ReadBytes = Callable[[Any, Any], bytes]
"""A document's JSON bytes from the server state and the caller."""


class FastReads:
    """``GET`` of a cached session document, answered right inside the door.

    An ASGI middleware just inside :class:`~mmteleop.server.live.gate.Gate`: the Gate has
    checked the caller's token, its rate limit and its in-flight bound (and CORS and
    the Origin allowlist are outside both), so what is left of a read is the
    document's bytes. Those come from ``reads`` (path -> function; the routes of
    :mod:`mmteleop.server.live.routes.session` answer the very same bytes), without FastAPI's
    routing, dependency solving, exception layers and response classes: about a
    millisecond of event-loop time per request that a read flood took from the
    scheduler's items (figures in docs/live_server.md). Anything else goes
    on to the app.
    """

    def __init__(self, app: ASGIApp, reads: dict[str, ReadBytes]) -> None:
        self.app = app
        self.reads = reads

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        fn = self.reads.get(scope["path"]) if scope["type"] == "http" else None
        if fn is not None and scope["method"] == "GET":
            state = getattr(getattr(scope.get("app"), "state", None), "live", None)
            who = scope.get("state", {}).get("principal")
            if state is not None and who is not None:
                body = fn(state, who)
                await send({"type": "http.response.start", "status": 200,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})  # fmt: skip
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)

"""The live session's state as one JSON document (``GET /session`` and its parts).

A read: it runs nothing and moves no clock (a read that advanced the engine could
run items before their due time). Everything is as of the engine's last processed
item (``t_engine``); ``now`` is only reported.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mmteleop.parties import NODE_ID

if TYPE_CHECKING:
    from mmteleop.server.live.engine import LiveEngine


def session_snapshot(engine: LiveEngine, now: float) -> dict[str, Any]:
    """Session state: parties, groups, ζ, queues, delays, schedule, arms, faults."""
    node = engine.node
    arms = {}
    for g, r in engine.remotes.items():
        latest = node.sigma[g].latest
        arms[g] = {
            "estop_by": r.estop_by,
            "permitted": sorted(r.permitted),
            "accepted": r.accepted,
            "rejected": len(r.rejections),
            "t_sim": r.plant.tick * r.plant.config.dt,
            "latest": None if latest is None else latest.model_dump(mode="json"),
        }
    failure = engine.failure
    return {
        "t": now,
        "t_engine": engine.t,
        "consoles": engine.console_ids,
        "objects": list(engine.remotes),
        "node": NODE_ID,
        "connected": sorted(engine.sockets.sinks),
        "subtask": node.subtask,
        "groups": None if node.table is None else node.table.model_dump(mode="json"),
        "roles": {k: v.model_dump(mode="json") for k, v in engine.roles.items()},
        "zeta": node.zeta(),
        "queues": node.queues(),
        "delays": node.delays.to_dict(),
        "schedule": node.schedule.model_dump(mode="json"),
        "arms": arms,
        "estop": engine.latch.as_dict(),
        "failure": None if failure is None else failure.as_dict(),
        "emulate_delays": engine.emulate,
        "counts": dict(engine.counts),
        "lag": engine.lag.summary(),
    }

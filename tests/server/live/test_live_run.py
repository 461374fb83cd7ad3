"""A real uvicorn server with three scripted consoles over WebSockets (~20 s, MM/SS)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from mmteleop.console.app.client import ScriptedClient
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import open_readonly
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ServerProcess]:
    srv = ServerProcess(SCENARIO, tmp_path / "run.sqlite")
    try:
        yield srv
    finally:
        srv.stop()


async def test_three_scripted_consoles_share_the_arm(server: ServerProcess) -> None:
    """Grants in both sub-tasks, fused commands, and every command sent is in the log."""
    clients = [
        ScriptedClient(server.url, c, server.tokens[c], duration_s=19.5) for c in ("c1", "c2", "c3")
    ]
    stats = await asyncio.wait_for(asyncio.gather(*(c.run() for c in clients)), 60.0)
    await asyncio.sleep(0.5)
    db = open_readonly(server.log)
    grants = [
        json.loads(b)["detail"]
        for (b,) in db.execute(
            "SELECT body FROM events WHERE dir = 'event' AND kind = 'grant' ORDER BY id"
        )
    ]
    assert {"c1 G1", "c2 G1", "c3 G1"} <= set(grants) and len(grants) >= 6, grants
    for c, st in zip(("c1", "c2", "c3"), stats, strict=True):
        rows = [
            json.loads(b)
            for (b,) in db.execute(
                "SELECT body FROM events WHERE dir = 'in' AND src = ? "
                "AND kind = 'command_sequence'",
                (c,),
            )
        ]
        refused = [
            json.loads(json.loads(b)["raw"])["msg"]
            for (b,) in db.execute(
                "SELECT body FROM events WHERE dir = 'reject' AND src = ? AND body LIKE ?",
                (c, "%command_sequence%"),
            )
        ]
        # Every sequence sent is in the log: accepted ('in') or refused with a reason.
        assert len(rows) + len(refused) == st.sent["command_sequence"] > 0, (c, st)
        n_logged = sum(len(r["commands"]) for r in rows + refused)
        assert n_logged == st.setpoints_sent, c
        assert len(refused) <= 3, [e["detail"] for e in st.errors]
        assert st.acked + len(st.errors) == sum(st.sent.values()), (c, st.errors[:3])
        assert st.offset_s is not None and st.sync_error_s is not None and st.sync_error_s < 0.01
    fused = [
        json.loads(b)
        for (b,) in db.execute(
            "SELECT body FROM events WHERE dir = 'in' AND kind = 'command_sequence'"
        )
    ]
    fused = [f for f in fused if f["shared"] and len(f["fused_from"]) >= 2]
    assert {f["origin"] for f in fused} == {"c1", "c2"}  # the primary of each sub-task fused
    accepted = db.execute(
        "SELECT COUNT(*) FROM events WHERE dir = 'emit' AND src = 'g1' "
        "AND kind = 'execution_report'"
    ).fetchone()[0]
    assert accepted > 0
    lag = db.execute("SELECT COUNT(*) FROM events WHERE kind = 'lag'").fetchone()[0]
    assert lag <= 5  # the engine kept up with the wall clock
    db.close()

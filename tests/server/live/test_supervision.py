"""The scheduler never dies silently; reads never move time (issue 12, item 1)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import numpy as np
import pytest

from mmteleop.clock import WallClock
from mmteleop.robot_model.mujoco_plant import MujocoPlant
from mmteleop.server.live.app import create_app
from tests.server.live.conftest import SCENARIO, Live, auth, open_live, settings_for

READS = [
    "/session/delays",
    "/session",
    "/session/groups",
    "/session/parties",
    "/session/queues",
    "/session/zeta",
]


@pytest.mark.parametrize("path", READS)
async def test_a_read_never_moves_the_delay_clock(live: Live, path: str) -> None:
    """A read between the clock moving and the pump leaves every item runnable."""
    live.advance(0.5)
    eng = live.state.engine
    live.clock.advance_to(1.5)  # state samples to S are due in (0.5, 1.5], not yet run
    assert eng.next_due() < 1.5
    for _ in range(3):
        r = await live.http.get(path, headers=auth("viewer"))
        assert r.status_code == 200, r.text
    n = eng.pump(1.5)  # raised "time went backwards" when /session/delays moved the clock
    assert getattr(eng, "failure", None) is None
    assert n > 50 and eng.t == 1.5  # the reads ran nothing: the pump runs it all
    assert (await live.http.get("/health")).json()["status"] == "ok"


async def test_a_failing_item_stops_the_scheduler_and_every_arm_holds(live: Live) -> None:
    """An error inside an item: logged with where, arms held, /health 503, writes 503."""
    box = live.attach("c1")
    live.advance(0.5)
    eng = live.state.engine
    remote = eng.remotes["g1"]

    def broken(t: float) -> list:
        raise RuntimeError("plant exploded")

    remote.executor.advance_to = broken  # type: ignore[method-assign]
    live.advance(0.6)  # the next plant step fails
    assert eng.failure is not None and "plant exploded" in eng.failure.error
    assert eng.failure.where == "plant step"
    assert remote.estop_by == "server" and not remote.executor.pending
    notice = json.loads(box[-1])
    assert notice["type"] == "notice" and notice["event"] == "failure"
    rows = [r.json() for r in eng.log.rows("dir = 'event' AND kind = 'failure'")]
    assert len(rows) == 1 and "plant exploded" in rows[0]["traceback"] and rows[0]["held"] == ["g1"]
    h = await live.http.get("/health")
    assert h.status_code == 503 and h.json()["status"] == "error"
    assert "plant exploded" in h.json()["failure"]["error"]
    r = await live.http.post("/consoles/c1/request", headers=auth("c1"))
    assert r.status_code == 503 and r.json()["code"] == "engine_failed"
    r = await live.http.post("/safety/reset", headers=auth("c1"))
    assert r.status_code == 503
    assert (await live.http.get("/session", headers=auth("c2"))).status_code == 200
    assert eng.pump(5.0) == 0  # nothing runs any more


async def test_an_unstable_mujoco_arm_stops_the_scheduler_and_is_held(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The live engine over a MuJoCo arm (``plant = "mujoco"``) whose simulation goes
    unstable: MuJoCo's SimulationError is the failure (logged with where, /health 503),
    and the arm is e-stopped with its queue dropped; the server keeps answering reads."""
    text = SCENARIO.read_text().replace("gravity = true", 'gravity = true\nplant = "mujoco"', 1)
    scenario = tmp_path / "live_mujoco.toml"
    scenario.write_text(text)
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    async with open_live(tmp_path, scenario=str(scenario)) as lv:
        lv.advance(0.5)
        eng = lv.state.engine
        remote = eng.remotes["g1"]
        assert isinstance(remote.plant, MujocoPlant)
        remote.plant.reset_state(remote.plant.q, np.full(7, 1e11))  # beyond mjMAXVAL
        lv.advance(0.6)
        assert eng.failure is not None and eng.failure.where == "plant step"
        assert eng.failure.error.startswith("SimulationError: MuJoCo reported an unstable")
        assert remote.estop_by == "server" and not remote.executor.pending
        (row,) = [r.json() for r in eng.log.rows("dir = 'event' AND kind = 'failure'")]
        assert row["held"] == ["g1"]
        assert (await lv.http.get("/health")).status_code == 503
        assert (await lv.http.get("/session", headers=auth("c2"))).status_code == 200


async def test_a_consoles_bad_message_is_confined_to_itself(live: Live) -> None:
    """An echo whose stamps make a negative delay is refused on arrival; the engine runs on."""
    from mmteleop.messages import DelayEcho

    box = live.attach("c1")
    live.advance(3.2)  # S has probed c1 past the warm-up after its connect
    eng = live.state.engine
    probe = [json.loads(f)["msg"] for f in box if '"delay_probe"' in f][-1]
    assert probe["t_send"] >= eng.sockets.warmup_s
    echo = DelayEcho(sender="S", receiver="c1", probe_id=probe["probe_id"],
                     t_send=probe["t_send"], t_recv=-5.0, t_reply=-5.0)  # fmt: skip
    eng.ingress("c1", "S", echo, 3.2)
    live.advance(4.0)
    assert eng.failure is None
    assert eng.log.count("dir = 'event' AND kind = 'refused_on_arrival'") == 1


async def test_the_driver_is_supervised_on_the_wall_clock(tmp_path: Path) -> None:
    """A real-time driver whose engine breaks: failure logged, /health 503, a stop row."""
    settings = settings_for(tmp_path)
    app = create_app(settings, WallClock())
    async with app.router.lifespan_context(app):
        state = app.state.live
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1:8000") as http:
            await asyncio.sleep(0.3)
            h = (await http.get("/health")).json()
            assert h["status"] == "ok" and h["lag"]["items"] > 10

            def broken(t: float) -> list:
                raise ValueError("boom")

            state.engine.remotes["g1"].executor.advance_to = broken  # type: ignore[method-assign]
            await asyncio.sleep(0.3)
            h = await http.get("/health")
            assert h.status_code == 503 and "boom" in h.json()["failure"]["error"]
            assert state.driver.done()
    rows = list(state.log.__class__(settings.log_path).rows("kind IN ('failure', 'stop')"))
    kinds = [r.kind for r in rows]
    # Whichever item reaches the broken arm first fails: a plant step or the arm's timer
    # (which runs the plant up to its sample time); both are the arm's own items.
    assert kinds == ["failure", "stop"]
    assert rows[1].json()["failed"]["where"] in ("plant step", "timer of g1")


async def test_shutdown_writes_a_stop_row_after_a_failure(tmp_path: Path) -> None:
    """Even with the engine failed, the lifespan's shutdown logs its stop row."""
    async with open_live(tmp_path) as lv:
        lv.state.engine.fail(RuntimeError("x"), "test")
        log_path = lv.state.settings.log_path
    from mmteleop.server.live.sessionlog import open_readonly

    db = open_readonly(log_path)
    (body,) = db.execute("SELECT body FROM events WHERE kind = 'stop'").fetchone()
    assert json.loads(body)["failed"]["error"] == "RuntimeError: x"

"""Who may do what (issue 12, item 8): e-stop reset, relay rights, lease, origin, file modes."""

from __future__ import annotations

import math
import stat
from pathlib import Path

import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from mmteleop.cli.main import app as cli_app
from mmteleop.messages import Grant
from mmteleop.server.live import guard
from mmteleop.server.live.guard import IngressError
from mmteleop.server.live.settings import Settings
from tests.server.live.conftest import Live, auth, open_live


async def test_only_the_presser_or_a_supervisor_resets_an_estop(tmp_path: Path) -> None:
    """c2 presses: c1 and observers may not reset (403); c2 may; a supervisor may too."""
    async with open_live(tmp_path, supervisors=["boss"], tokens={"boss": "tok-boss",
                         "c1": "tok-c1", "c2": "tok-c2", "c3": "tok-c3",
                         "viewer": "tok-viewer"}) as lv:  # fmt: skip
        lv.advance(0.5)
        boss = {"Authorization": "Bearer tok-boss"}
        assert (await lv.http.post("/safety/estop", headers=auth("c2"))).status_code == 200
        r = await lv.http.post("/safety/reset", headers=auth("c1"))
        assert r.status_code == 403 and r.json()["code"] == "not_presser"
        assert "pressed by c2" in r.json()["detail"]
        r = await lv.http.post("/safety/reset", headers=auth("viewer"))
        assert r.status_code == 403 and r.json()["code"] == "observer"
        assert lv.state.engine.estop is not None
        assert (await lv.http.post("/safety/reset", headers=auth("c2"))).status_code == 200
        assert (await lv.http.post("/safety/estop", headers=auth("c3"))).status_code == 200
        r = await lv.http.post("/safety/reset", headers=boss)
        assert r.status_code == 200 and lv.state.engine.estop is None
        r = await lv.http.post("/consoles/c1/request", headers=boss)  # may not command
        assert r.status_code == 403 and "boss is a supervisor token" in r.json()["detail"]


async def test_a_second_presser_cannot_clear_the_first_press(tmp_path: Path) -> None:
    """c1 and c2 press; c2's reset clears only c2's press: the arms stay stopped for c1."""
    async with open_live(tmp_path, supervisors=["boss"], tokens={"boss": "tok-boss",
                         "c1": "tok-c1", "c2": "tok-c2", "c3": "tok-c3"}) as lv:  # fmt: skip
        lv.advance(0.5)
        eng = lv.state.engine
        assert (await lv.http.post("/safety/estop", headers=auth("c1"))).status_code == 200
        r = await lv.http.post("/safety/reset", headers=auth("c2"))
        assert r.status_code == 403 and r.json()["code"] == "not_presser"
        assert (await lv.http.post("/safety/estop", headers=auth("c2"))).status_code == 200
        r = await lv.http.post("/safety/reset", headers=auth("c2"))
        assert r.status_code == 200 and r.json()["latched"] is True
        assert r.json()["pressers"] == ["c1"]
        health = (await lv.http.get("/health")).json()
        assert health["estop"] is True and health["estop_by"] == ["c1"]
        assert all(rm.estop_by is not None for rm in eng.remotes.values())
        lv.advance(1.0)
        assert eng.estop is not None and eng.estop.by == "c1"
        assert (await lv.http.post("/safety/reset", headers=auth("c1"))).status_code == 200
        assert eng.estop is None and all(rm.estop_by is None for rm in eng.remotes.values())
        assert (await lv.http.get("/health")).json()["estop"] is False
        for c in ("c1", "c2"):
            assert (await lv.http.post("/safety/estop", headers=auth(c))).status_code == 200
        r = await lv.http.post("/safety/reset", headers={"Authorization": "Bearer tok-boss"})
        assert r.status_code == 200 and r.json()["latched"] is False and eng.estop is None


async def test_a_former_primarys_relay_rights_end_after_the_grace(live: Live) -> None:
    """c1 is primary in sub-task 0 (to 10 s); right after the switch it may still relay
    (its answers may be in flight); past the grace it may not, though the sub-task runs."""
    eng = live.state.engine
    live.advance(10.1)
    grant = Grant(console_id="c3", group_id="G1", object_ids=["g1"], t_s=10.1, lease_s=3.0)
    guard.check(eng, "c1", "c3", grant, 10.1)  # within the grace: allowed
    t = 10.0 + eng.rights.grace_s("c1") + 0.1
    live.advance(t)
    with pytest.raises(IngressError, match="may relay a grant only") as exc:
        guard.check(eng, "c1", "c3", grant, t)
    assert exc.value.code == "not_primary"
    guard.check(eng, "c2", "c3", grant, t)  # the current primary may


@pytest.mark.parametrize("lease", [math.inf, math.nan, 0.0, -5.0, 1e-9, 1e9])
def test_a_lease_out_of_range_is_refused(lease: float) -> None:
    with pytest.raises(ValidationError, match="lease_s"):
        Settings(lease_s=lease)


@pytest.mark.parametrize("lease", ["nan", "0", "-5", "inf"])
def test_the_cli_names_a_bad_lease_without_a_traceback(lease: str, tmp_path: Path) -> None:
    res = CliRunner().invoke(cli_app, ["server", f"--lease={lease}", "--log",
                                       str(tmp_path / "x.sqlite")])  # fmt: skip
    assert res.exit_code == 2, res.output
    assert "--lease" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "x.sqlite").exists()


async def test_the_servers_own_origin_is_allowed(live: Live) -> None:
    """The overview page served by the server calls it from the server's own origin."""
    for origin in ("http://127.0.0.1:8000", "http://localhost:8000"):
        r = await live.http.get("/health", headers={"Origin": origin})
        assert r.status_code == 200 and r.headers["access-control-allow-origin"] == origin


async def test_the_session_log_is_owner_only(live: Live) -> None:
    """Like the token file (0600): the log and its WAL hold every command and state."""
    live.advance(0.5)
    path = live.state.settings.log_path
    for p in (path, path.with_name(path.name + "-wal"),
              live.state.settings.resolved_token_file()):  # fmt: skip
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p

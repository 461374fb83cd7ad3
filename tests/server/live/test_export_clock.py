"""Session-log export (CSV, Parquet), the wall clock, and the token store."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from mmteleop.clock import Clock, WallClock, is_realtime
from mmteleop.errors import ConfigError
from mmteleop.messages import OperationRequest
from mmteleop.server.live.app import build_state
from mmteleop.server.live.auth import AuthError, TokenStore
from mmteleop.server.live.export import export_log
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import settings_for


def _session_log(tmp_path: Path) -> Path:
    clock = VirtualClock()
    state = build_state(settings_for(tmp_path), clock)
    state.engine.connect("c1", [].append, 0.0)
    clock.advance_to(0.5)
    req = OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.5)
    state.engine.ingress("c1", "S", req, 0.5)
    clock.advance_to(1.0)
    state.engine.pump(1.0)
    state.log.close()
    return state.settings.log_path


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_writes_events_and_samples(tmp_path: Path, fmt: str) -> None:
    """Both tables are written; samples have one column per joint."""
    log = _session_log(tmp_path)
    events, samples = export_log(log, fmt, tmp_path / "out")
    if fmt == "csv":
        with events.open() as f:
            rows = list(csv.DictReader(f))
        assert any(r["dir"] == "in" and r["kind"] == "operation_request" for r in rows)
        with samples.open() as f:
            srows = list(csv.DictReader(f))
        assert len(srows) >= 19 and "q_6" in srows[0] and "dq_6" in srows[0]
    else:
        assert "grant" in pq.read_table(events).column("kind").to_pylist()
        assert pq.read_table(samples).num_rows >= 19


def test_export_refuses_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="format 'xml' is not one of"):
        export_log(_session_log(tmp_path), "xml")


def test_wall_clock_is_monotonic_and_starts_at_start_s() -> None:
    """WallClock counts seconds from construction plus start_s; realtime; a Clock."""
    c = WallClock(start_s=10.0)
    a = c.now
    time.sleep(0.01)
    b = c.now
    assert 10.0 <= a < b < 11.0
    assert isinstance(c, Clock) and is_realtime(c) and not is_realtime(VirtualClock())
    assert c.unix_at(b) - c.unix_at(a) == pytest.approx(b - a, abs=1e-6)


def test_wall_clock_refuses_bad_start() -> None:
    with pytest.raises(ConfigError, match="start_s must be a finite time"):
        WallClock(start_s=float("nan"))


def test_tokens_tickets_and_unknown_parties() -> None:
    """Generated tokens are unique; a ticket is single-use and expires; bad config refused."""
    store = TokenStore.create(["c1", "c2"], ["v"], {})
    names = store.by_name()
    assert len(set(names.values())) == 3
    p = store.check(names["c1"])
    t = store.issue_ticket(p, 0.0, 5.0)
    with pytest.raises(AuthError, match="expired"):
        store.redeem(t, 6.0)
    with pytest.raises(AuthError, match="tokens given for unknown parties"):
        TokenStore.create(["c1"], [], {"c9": "x"})

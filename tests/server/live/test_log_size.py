"""The session log stays small and reads back whole (issue 25).

A simulated hour of the default demo must cost at most 1 GB / 24 h on disk, with
every row still there for ``score`` and ``export``; a log written before packing
(``fixtures/old_format_log.sqlite.gz``, made by the code before this change from
the live tests' short MM/SS session) still reads, and packed it reads the same.
"""

from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from mmteleop.console.app.client_ui import human_agent
from mmteleop.scenarios.recording.live_recording import write_log_mcap
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.export import export_log
from mmteleop.server.live.logpack import unzip_body
from mmteleop.server.live.sessionlog import PACK_S, SessionLog, copy_log, open_readonly
from tests.server.live.inprocess import InProcessConsoles

FIXTURES = Path(__file__).resolve().parent / "fixtures"
BUDGET_B_PER_H = 1e9 / 24  # the target: at most 1 GB a day


def _old_log(tmp_path: Path) -> Path:
    path = tmp_path / "old.sqlite"
    path.write_bytes(gzip.decompress((FIXTURES / "old_format_log.sqlite.gz").read_bytes()))
    return path


def test_a_simulated_demo_hour_fits_the_daily_budget(tmp_path: Path) -> None:
    """``up default --scripted c2,c3`` in-process: the consoles' agents as ``up`` builds
    them (c2, c3 play the scenario's behaviours, c1 waits for a person), 10 to 70 s."""
    sc = load_scenario(resolve_scenario("default"))
    log = SessionLog(tmp_path / "demo.sqlite")
    eng = LiveEngine(sc, log)
    consoles = InProcessConsoles(eng, sc)
    for c in sc.console_ids:
        consoles.agents[c] = human_agent(sc, c, scripted=c in ("c2", "c3"))
    sizes: dict[float, int] = {}
    rows: dict[float, int] = {}

    def measure(t: float) -> None:
        sizes[t], rows[t] = log.size_bytes(), log.count()

    consoles.run(70.0, at=[10.0, 70.0], each=measure)
    log.close()
    per_h = (sizes[70.0] - sizes[10.0]) / 60.0 * 3600.0
    assert rows[70.0] - rows[10.0] > 60 * 20 * 4  # samples and their copies, all there
    assert per_h <= BUDGET_B_PER_H, f"{per_h / 1e6:.1f} MB per simulated hour"


@pytest.fixture(scope="module")
def old_and_packed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("oldlog")
    old = _old_log(folder)
    return old, copy_log(old, folder / "packed.sqlite", pack=True)


def test_an_old_log_scores_the_same_packed(old_and_packed: tuple[Path, Path]) -> None:
    """``score`` reads the old log, and its packed copy gives the very same figures."""
    old, packed = old_and_packed
    scenario = FIXTURES / "old_format_log.toml"
    r_old = replay_log(old, scenario)
    m_old, trace_old = r_old.metrics, r_old.trace
    r_new = replay_log(packed, scenario)
    m_new, trace_new = r_new.metrics, r_new.trace
    assert m_old.consoles and m_old == m_new
    assert (trace_old.t_s == trace_new.t_s).all()
    db = open_readonly(packed, unpack=False)
    n_packs = db.execute("SELECT COUNT(*) FROM events WHERE dir = 'packed'").fetchone()[0]
    db.close()
    assert n_packs >= max(1, int(4.0 / PACK_S))  # the copy is packed (4 s of session)
    assert packed.stat().st_size < old.stat().st_size / 2


def _table(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


def test_an_old_log_exports_the_same_packed(old_and_packed: tuple[Path, Path],
                                            tmp_path: Path) -> None:  # fmt: skip
    """``export`` (CSV and MCAP) of the old log and of its packed copy: the same rows."""
    old, packed = old_and_packed
    ev_old, s_old = export_log(old, "csv", tmp_path / "old")
    ev_new, s_new = export_log(packed, "csv", tmp_path / "new")
    assert _table(s_old) == _table(s_new) and len(_table(s_old)) > 50
    # Row by row the same, but the ids (packed rows sit between their neighbours') and
    # the bodies' text (the same values, as Python's json writes them).
    old_rows, new_rows = _table(ev_old)[1:], _table(ev_new)[1:]
    assert len(old_rows) == len(new_rows) > 1000
    for a, b in zip(old_rows, new_rows, strict=True):
        assert a[1:-1] == b[1:-1]
        assert (json.loads(a[-1]) if a[-1] else None) == (json.loads(b[-1]) if b[-1] else None)
    scenario = FIXTURES / "old_format_log.toml"
    rec_a = write_log_mcap(old, tmp_path / "old.mcap", scenario)
    rec_b = write_log_mcap(packed, tmp_path / "new.mcap", scenario)
    assert rec_a.counts == rec_b.counts and sum(rec_a.counts.values()) > 100
    assert _messages(tmp_path / "old.mcap") == _messages(tmp_path / "new.mcap")


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]


def test_an_input_body_sent_to_two_parties_is_stored_once(tmp_path: Path) -> None:
    """A fused chunk goes to the arm and to the node with one body: the second input row
    stores a reference to the first, every reader gets the body back (the rows one by
    one, and a pack whose sample repeats it), and a plain copy holds it twice again."""
    chunk = json.dumps({"type": "command_sequence", "setpoints": [[0.1 * k] * 6
                                                                 for k in range(40)]})  # fmt: skip
    log = SessionLog(tmp_path / "refs.sqlite")
    log.append(1.0, "in", src="c2", dst="S", kind="command_sequence", body=chunk)
    log.append(1.0, "in", src="c2", dst="g1", kind="command_sequence", body=chunk)
    log.append(1.5, "out", src="g1", dst="c3", kind="command_sequence", body=chunk)
    log.append(2.0, "in", src="c3", dst="S", kind="delay_row", body="x" * 200)
    log.flush()
    db = open_readonly(tmp_path / "refs.sqlite", unpack=False)
    stored = db.execute("SELECT dst, LENGTH(body) FROM main.events WHERE dir = 'in' "
                        "ORDER BY id").fetchall()  # fmt: skip
    db.close()
    sizes = dict(stored)
    assert sizes["g1"] < 16 < sizes["S"]  # the g1 row is a reference
    for derived in (False, True):
        got = [(r.dst, r.body) for r in log.rows("src IN ('c2', 'g1')", derived=derived)]
        want = [("S", chunk), ("g1", chunk)] + ([("c3", chunk)] if derived else [])
        assert got == want
    log.close()
    plain = copy_log(tmp_path / "refs.sqlite", tmp_path / "plain.sqlite", pack=False)
    db = open_readonly(plain, unpack=False)
    bodies = db.execute("SELECT body FROM main.events WHERE kind = 'command_sequence' "
                        "ORDER BY id").fetchall()  # fmt: skip
    db.close()
    assert [unzip_body(b) for (b,) in bodies] == [chunk] * 3  # each row holds it whole

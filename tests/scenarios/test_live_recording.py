"""A live session log as a Foxglove recording (``scenarios/recording/live_recording.py``,
``mmteleop export LOG --format mcap``, ``mmteleop score LOG --mcap FILE``), read back
with the ``mcap`` reader and held to the log.

The log is a real SQLite session log: the live engine (node, arm, emulated links)
with the three scripted console agents of the live tests' MM/SS scenario (10 s, a
sub-task switch at 5 s) under one virtual clock, and an e-stop pressed and reset by
c2 in the second sub-task, with a request of c2's in between (denied).
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mmteleop.cli.main import app
from mmteleop.messages import OperationRequest
from mmteleop.recording import read_frame_ids, read_joint_states
from mmteleop.scenarios.recording.live_recording import write_log_mcap
from mmteleop.scenarios.schema.config import load_scenario
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.log_channels import PERMISSION_KINDS
from mmteleop.server.live.sessionlog import SessionLog, SessionLogError, open_readonly
from tests.server.live.inprocess import InProcessConsoles, short_mmss_scenario

ESTOP_AT_S, ASK_AT_S, RESET_AT_S, DURATION_S = 6.0, 6.2, 6.5, 10.0


def _session(folder: Path) -> tuple[Path, Path]:
    scenario = short_mmss_scenario(folder)
    sc = load_scenario(scenario)
    path = folder / "session.sqlite"
    log = SessionLog(path)
    log.set("scenario", sc.name)  # as the live app does
    eng = LiveEngine(sc, log)
    consoles = InProcessConsoles(eng, sc)

    def ask(t: float) -> None:  # denied: the e-stop is latched
        req = OperationRequest(console_id="c2", group_id="G1", object_ids=["g1"], t_s=t)
        eng.ingress("c2", "S", req, t)

    acts = {ESTOP_AT_S: lambda t: eng.press_estop("c2", t, "test"), ASK_AT_S: ask,
            RESET_AT_S: lambda t: eng.reset("c2", t)}  # fmt: skip
    consoles.run(DURATION_S, at=acts, each=lambda t: acts[t](t))
    log.close()
    return path, scenario


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _session(tmp_path_factory.mktemp("live_mcap"))


@pytest.fixture(scope="module")
def exported(session: tuple[Path, Path]) -> Path:
    log, scenario = session
    return write_log_mcap(log, log.with_suffix(".mcap"), scenario).path


def _read(path: Path) -> tuple[dict[str, tuple[str, str]], dict[str, list[tuple[int, bytes]]]]:
    """Topic -> (schema name, message encoding); topic -> [(log time, data)]."""
    schemas: dict[str, tuple[str, str]] = {}
    msgs: dict[str, list[tuple[int, bytes]]] = {}
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            schemas[channel.topic] = (schema.name if schema else "", channel.message_encoding)
            msgs.setdefault(channel.topic, []).append((message.log_time, message.data))
    return schemas, msgs


def _rows(log: Path, sql: str, params: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    with contextlib.closing(open_readonly(log)) as db:  # packed rows read unpacked
        return db.execute(sql, params).fetchall()


def _ns(t: object) -> int:
    return round(float(t) * 1e9)  # type: ignore[arg-type]


def test_channels_and_schemas(session: tuple[Path, Path], exported: Path) -> None:
    """Every topic the issue lists is there, with Foxglove's schemas or JSON."""
    schemas, _ = _read(exported)
    well_known = {"/g1/joint_states": "foxglove.JointStates", "/tf": "foxglove.FrameTransforms",
                  "/scene": "foxglove.SceneUpdate"}  # fmt: skip
    for c in ("c1", "c2", "c3"):
        well_known[f"/{c}/ghost/joint_states"] = "foxglove.JointStates"
        for topic in ("error", "ghost/basis", "delays", "delay_row"):
            assert schemas[f"/{c}/{topic}"][1] == "json", (c, topic)
    for topic, name in well_known.items():
        assert schemas[topic] == (name, "protobuf"), topic
    for topic in ("/commands", "/g1/stamps", "/permission", "/roles", "/estop", "/events"):
        assert schemas[topic][1] == "json", topic
    assert set(schemas) == set(well_known) | {
        f"/{c}/{t}"
        for c in ("c1", "c2", "c3")
        for t in ("error", "ghost/basis", "delays", "delay_row")
    } | {"/commands", "/g1/stamps", "/permission", "/roles", "/estop", "/events", "/rejections"}


def test_measured_states_match_the_log(session: tuple[Path, Path], exported: Path) -> None:
    """One measured joint state per state sample, at its stamp t_m, with its angles."""
    log, _ = session
    _, msgs = _read(exported)
    samples = [json.loads(str(b)) for (b,) in _rows(log, "SELECT body FROM events WHERE "
                                                   "dir = 'sample' ORDER BY id")]  # fmt: skip
    got = msgs["/g1/joint_states"]
    assert len(got) == len(samples) >= 195
    assert [t for t, _ in got] == sorted(_ns(s["t_m"]) for s in samples)
    by_t = {_ns(s["t_m"]): s["q"] for s in samples}
    for t, data in got:
        stamp, names, q = read_joint_states(data)
        assert stamp == t and len(names) == 7
        np.testing.assert_allclose(q, by_t[t][:7], rtol=0, atol=0)


def test_events_match_the_log(session: tuple[Path, Path], exported: Path) -> None:
    """Commands, stamps, permission messages, roles, delay rows and e-stops: one message
    per log row (role announcements once, not once per receiver), at the row's time."""
    log, _ = session
    _, msgs = _read(exported)

    def times(sql: str, params: tuple[object, ...] = ()) -> list[int]:
        return sorted(_ns(t) for (t,) in _rows(log, sql, params))

    cmd = times("SELECT t FROM events WHERE dir = 'in' AND kind = 'command_sequence' "
                "AND dst = 'g1'")  # fmt: skip
    assert [t for t, _ in msgs["/commands"]] == cmd and cmd
    rep = times("SELECT t FROM events WHERE dir = 'emit' AND kind = 'execution_report'")
    assert [t for t, _ in msgs["/g1/stamps"]] == rep and rep
    kinds = ",".join(f"'{k}'" for k in sorted(PERMISSION_KINDS))
    perm = times(f"SELECT t FROM events WHERE dir IN ('in', 'emit') AND kind IN ({kinds})")
    assert [t for t, _ in msgs["/permission"]] == perm
    perm_kinds = {json.loads(d)["kind"] for _, d in msgs["/permission"]}
    assert {"operation_request", "grant", "released", "permission", "deny"} <= perm_kinds
    deny = [json.loads(d) for _, d in msgs["/permission"] if json.loads(d)["kind"] == "deny"]
    assert [(d["to"], d["reason"]) for d in deny] == [("c2", "estopped")]
    roles = {(s, json.loads(str(b))["t_s"]) for s, b in _rows(
        log, "SELECT src, body FROM events WHERE dir = 'in' AND kind = 'group_roles'")}  # fmt: skip
    assert len(msgs["/roles"]) == len(roles) >= 2
    for c in ("c1", "c2", "c3"):
        rows = times("SELECT t FROM events WHERE dir = 'in' AND kind = 'delay_row' AND src = ?",
                     (c,))  # fmt: skip
        assert [t for t, _ in msgs[f"/{c}/delay_row"]] == rows and rows
    estop = [json.loads(d) for _, d in msgs["/estop"]]
    assert [(e["event"], e["by"]) for e in estop] == [("estop", "c2"), ("reset", "c2")]
    assert [t for t, _ in msgs["/estop"]] == [_ns(ESTOP_AT_S), _ns(RESET_AT_S)]


def test_commands_carry_their_five_stamps(exported: Path) -> None:
    """Each execution report becomes the setpoint's five stamps, in their order."""
    _, msgs = _read(exported)
    sent = {}
    for _, data in msgs["/commands"]:
        seq = json.loads(data)
        for c in seq["commands"]:
            sent[(seq["origin"], seq["seq_id"], c["index"])] = (c["t_e"], c["t_s"])
    for _, data in msgs["/g1/stamps"]:
        s = json.loads(data)
        assert (s["t_e"], s["t_s"]) == sent[(s["origin"], s["seq_id"], s["index"])]
        assert s["t_s"] <= s["t_r"] <= s["t_e"] + 1e-9
        if s["status"] != "superseded":
            assert s["t_e"] - 1e-9 <= s["t_E"] <= s["t_E_stable"]
            assert s["late_s"] == pytest.approx(s["t_E"] - s["t_e"])


def test_ghosts_are_the_replay(session: tuple[Path, Path], exported: Path) -> None:
    """Each console's ghost and error are ``mmteleop score``'s replay on the sample grid;
    both arms and ghosts are frames on /tf (and skeletons on /scene)."""
    log, scenario = session
    r = replay_log(log, scenario, record_period_s=0.05)
    _, msgs = _read(exported)
    t_ns = [_ns(t) for t in r.trace.t_s]
    drawn = len(msgs["/g1/joint_states"])
    for c in r.trace.consoles:
        ct = r.trace.console(c)
        has = np.isfinite(ct.q_hat_rad[:, :7]).all(axis=1)
        ghost = msgs[f"/{c}/ghost/joint_states"]
        assert [t for t, _ in ghost] == [t for t, h in zip(t_ns, has, strict=True) if h]
        assert len(ghost) > 150
        q = np.array([read_joint_states(d)[2] for _, d in ghost])
        np.testing.assert_allclose(q, ct.q_hat_rad[has, :7], rtol=0, atol=0)
        err = [json.loads(d)["e_abs_mdeg"] for _, d in msgs[f"/{c}/error"]]
        np.testing.assert_allclose(err, ct.err_abs_rad[has] * 180e3 / np.pi, rtol=1e-12)
        basis = [json.loads(d)["basis"] for _, d in msgs[f"/{c}/ghost/basis"]]
        assert len(basis) == len(r.basis[c]) and {"known"} <= set(basis)
        assert [t for t, _ in msgs[f"/{c}/delays"]] == [_ns(t) for t in ct.delay_t_s]
        drawn += len(ghost)
    assert len(msgs["/tf"]) == len(msgs["/scene"]) == drawn
    frames = {f for _, d in msgs["/tf"] for f in read_frame_ids(d)}
    links = {f.split("/", 2)[2] for f in frames}
    assert len(links) >= 8
    for prefix in ("g1/arm", "c1/ghost", "c2/ghost", "c3/ghost"):
        assert {f"{prefix}/{link}" for link in links} <= frames


def test_times_are_session_times(session: tuple[Path, Path], exported: Path) -> None:
    """Log times lie in the session's time span and the file's metadata names the log."""
    log, _ = session
    ((t0, t1),) = _rows(log, "SELECT MIN(t), MAX(t) FROM events")
    _, msgs = _read(exported)
    every = [t for rows in msgs.values() for t, _ in rows]
    assert _ns(t0) <= min(every) and max(every) <= _ns(t1)
    with exported.open("rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta["mmteleop"]["scenario"] == "live_mmss"
    assert meta["mmteleop"]["source"] == "live session log"


def test_cli_export_and_score(session: tuple[Path, Path], tmp_path: Path) -> None:
    """``export --format mcap`` writes LOG_STEM.mcap; ``score --mcap`` writes the ghosts
    on the scoring grid."""
    log, scenario = session
    runner = CliRunner()
    res = runner.invoke(app, ["export", str(log), "--format", "mcap", "--out", str(tmp_path),
                              "--scenario", str(scenario)])  # fmt: skip
    assert res.exit_code == 0, res.output
    _, msgs = _read(tmp_path / "session.mcap")
    assert len(msgs["/g1/joint_states"]) == len(_rows(log, "SELECT id FROM events WHERE "
                                                           "dir = 'sample'"))  # fmt: skip
    path = tmp_path / "scored.mcap"
    args = ["score", str(log), "--scenario", str(scenario), "--out", str(tmp_path / "score"),
            "--format", "json", "--mcap", str(path)]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    _, scored = _read(path)
    grid = replay_log(log, scenario).trace.console("c1")
    assert len(scored["/c1/ghost/joint_states"]) == int(
        np.isfinite(grid.q_hat_rad[:, :7]).all(axis=1).sum()
    )


def test_bad_logs_are_named(tmp_path: Path) -> None:
    """A missing log, a file that is no SQLite database and one that is no session log
    each get an error naming the file and what is wrong (exit code 2 on the CLI)."""
    with pytest.raises(SessionLogError, match="no such session log"):
        write_log_mcap(tmp_path / "missing.sqlite", tmp_path / "x.mcap")
    bad = tmp_path / "bad.sqlite"
    bad.write_text("not a database")
    with pytest.raises(SessionLogError, match=r"bad\.sqlite: cannot read the session log"):
        write_log_mcap(bad, tmp_path / "x.mcap")
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(SessionLogError, match=r"other\.sqlite: cannot read the session log"):
        write_log_mcap(other, tmp_path / "x.mcap")
    res = CliRunner().invoke(app, ["export", str(bad), "--format", "mcap"])
    assert res.exit_code == 2 and "not a database" in res.output
    assert not (tmp_path / "x.mcap").exists()

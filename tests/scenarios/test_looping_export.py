"""A looped session's log exports to MCAP without ``--scenario``.

A looped scenario (``up --loop``) is no shipped file: the server stores the scenario it
runs in the log (``scenario_json``, server/live/app.py), and ``mmteleop export --format
mcap`` and ``score`` read it from there, unrolled to the log's end
(:func:`mmteleop.scenarios.schema.looping.unrolled`). The session below is the real server state
(:func:`mmteleop.server.live.app.build_state`) on the live tests' 10 s MM/SS scenario, looped,
with its scripted consoles in-process, run 1.5 cycles; the scenario files are deleted
before the export.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from typer.testing import CliRunner

from mmteleop.cli.main import app
from mmteleop.scenarios.schema.config import load_scenario
from mmteleop.scenarios.schema.looping import write_looped
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.server.live.app import build_state
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import settings_for
from tests.server.live.inprocess import InProcessConsoles, short_mmss_scenario

CYCLE_S, RUN_S = 10.0, 15.0  # the short scenario's duration_s; 1.5 cycles of it


def test_export_mcap_of_a_looped_log_needs_no_scenario_file(tmp_path: Path) -> None:
    short = short_mmss_scenario(tmp_path)
    sc = load_scenario(short)
    looped = write_looped(sc, tmp_path / "looped.toml")
    state = build_state(settings_for(tmp_path, scenario=str(looped)), VirtualClock())
    InProcessConsoles(state.engine, load_scenario(looped)).run(RUN_S)
    assert state.engine.node.subtask == len(sc.subtasks) + 1  # cycle 2's second window
    state.log.close()
    log = tmp_path / "s.sqlite"
    short.unlink()
    looped.unlink()  # nothing on disk names the looped scenario now

    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["export", str(log), "--format", "mcap", "--out", str(out)])
    assert res.exit_code == 0, res.output
    times: dict[str, list[float]] = {}
    with (out / "s.mcap").open("rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            times.setdefault(channel.topic, []).append(message.log_time / 1e9)
    # the second cycle is drawn: the arm, the consoles' ghosts and their commands
    for topic in ("/g1/joint_states", "/c1/ghost/joint_states", "/commands"):
        assert max(times[topic]) > CYCLE_S, topic
    # and scored against the unrolled windows, the second cycle's as the first's
    replay = replay_log(log)
    windows = replay.scenario.subtasks
    assert replay.scenario.name == "live_mmss-looped" and len(windows) == 2 * len(sc.subtasks)
    for a, b in zip(windows, windows[len(sc.subtasks) :], strict=False):
        assert (b.t_start - a.t_start, b.primaries) == (CYCLE_S, a.primaries)

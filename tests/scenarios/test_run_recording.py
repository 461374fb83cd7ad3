"""A virtual run as a Foxglove recording, read back with the ``mcap`` reader."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from mmteleop.messages import CommandSequence
from mmteleop.scenarios.recording.run_recording import write_run_mcap
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.schema.trace_frozen import FrozenTrace
from mmteleop.scenarios.virtual.runner import VirtualRun


@cache
def recorded(tmp: Path) -> tuple[VirtualRun, FrozenTrace, Path]:
    sc = load_scenario(resolve_scenario("paper/group4")).with_duration(150.0)
    run = VirtualRun(sc, audit=True, record_messages=True)
    trace = run.run().freeze()
    path = tmp / "run.mcap"
    write_run_mcap(run, trace, path)
    return run, trace, path


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[VirtualRun, FrozenTrace, Path]:
    return recorded(tmp_path_factory.mktemp("mcap"))


def _read(path: Path) -> tuple[dict[str, str], dict[str, list[int]]]:
    schemas: dict[str, str] = {}
    times: dict[str, list[int]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            schemas[channel.topic] = schema.name if schema else ""
            times.setdefault(channel.topic, []).append(message.log_time)
    return schemas, times


def test_channels_use_foxglove_schemas(rec: tuple[VirtualRun, FrozenTrace, Path]) -> None:
    """Joint states, frames and the scene use Foxglove's well-known schemas."""
    _, _, path = rec
    schemas, _ = _read(path)
    assert schemas["/g1/joint_states"] == "foxglove.JointStates"
    assert schemas["/c1/ghost/joint_states"] == "foxglove.JointStates"
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    assert schemas["/scene"] == "foxglove.SceneUpdate"
    for topic in ("/c1/error", "/c1/ghost/basis", "/c1/delays", "/commands", "/permission",
                  "/roles", "/g1/applied"):  # fmt: skip
        assert topic in schemas, topic


def test_counts_and_times_match_the_run(rec: tuple[VirtualRun, FrozenTrace, Path]) -> None:
    """One arm state per recorded sample at its time; one ghost and error per sample the
    console predicted; one command message per sequence sent to the arm."""
    run, trace, path = rec
    _, times = _read(path)
    t_ns = np.round(np.asarray(trace.t_s) * 1e9).astype(np.int64)
    assert times["/g1/joint_states"] == t_ns.tolist()
    for c in trace.consoles:
        has = np.isfinite(np.asarray(trace.console(c).q_hat_rad)).all(axis=1)
        assert times[f"/{c}/ghost/joint_states"] == t_ns[has].tolist()
        assert times[f"/{c}/error"] == t_ns[has].tolist()
    sent = [1 for _, _, dst, m in run.sent or () if isinstance(m, CommandSequence) and dst == "g1"]
    assert len(times["/commands"]) == len(sent) > 0
    applied = run.remotes["g1"].audit
    assert applied is not None and len(times["/g1/applied"]) == len(applied.applied)
    # Each drawn arm (the arm, three ghosts) adds one frame message per sample it is drawn.
    drawn = len(times["/g1/joint_states"]) + sum(len(times[f"/{c}/ghost/joint_states"])
                                                 for c in trace.consoles)  # fmt: skip
    assert len(times["/tf"]) == len(times["/scene"]) == drawn


def test_simulate_cli_writes_the_recording(tmp_path: Path) -> None:
    """``mmteleop simulate ... --mcap FILE`` writes it beside the metrics."""
    from typer.testing import CliRunner

    from mmteleop.cli.main import app

    path = tmp_path / "g1.mcap"
    result = CliRunner().invoke(app, ["simulate", "paper/group1", "--duration", "10",
                                      "--out", str(tmp_path), "--mcap", str(path)])  # fmt: skip
    assert result.exit_code == 0, result.output
    schemas, times = _read(path)
    assert schemas["/g1/joint_states"] == "foxglove.JointStates" and times["/g1/joint_states"]

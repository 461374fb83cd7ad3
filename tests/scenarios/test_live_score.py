"""Scoring a live session from its log (``scenarios/scoring/live_score.py``, ``mmteleop score``).

The log comes from a real live engine (node, arm, emulated links, session log)
with three real console agents attached as sockets, all under one virtual clock
(no network: exact and ~3 s), on the live tests' MM/SS scenario shortened to 10 s.
The agents' own predictions are recorded while it runs, so the replay can be held
to them exactly.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mmteleop.checks import FloatArray
from mmteleop.cli.main import app
from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.config import load_scenario
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.scenarios.scoring.metrics import RunMetrics
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.sessionlog import SessionLog, SessionLogError, copy_log, open_readonly
from tests.server.live.conftest import SCENARIO
from tests.server.live.inprocess import InProcessConsoles, short_mmss_scenario

DURATION_S = 10.0
GRID_S = 0.05  # the agents' predictions are recorded on the sample grid


Seen = dict[str, dict[int, tuple[FloatArray | None, FloatArray | None, FloatArray | None]]]
"""Console -> grid index -> (predicted now, no-sharing shadow, last measured q)."""


@dataclass
class LiveRun:
    scenario: Path
    log: Path
    seen: Seen


def _run(scenario_path: Path, log_path: Path, duration_s: float = DURATION_S,
         leave: tuple[str, float] | None = None) -> LiveRun:  # fmt: skip
    """``leave``: that console's socket closes at that time [s] (its agent goes on)."""
    sc = load_scenario(scenario_path)
    log = SessionLog(log_path)
    log.set("scenario", sc.name)  # as the live app does
    eng = LiveEngine(sc, log)
    consoles = InProcessConsoles(eng, sc)
    seen: Seen = {c: {} for c in sc.console_ids}

    def record(t: float) -> None:
        k = round(t / GRID_S)
        for c, a in consoles.agents.items():
            obj = a.object_id
            last = a.latest.get(obj) if obj is not None else None
            naive = None if last is None else np.asarray(last.q)
            seen[c][k] = (a.predicted_now(t), a.predicted_now(t, shadow=True), naive)

    def each(t: float) -> None:
        if leave is not None and t == leave[1]:
            eng.disconnect(leave[0], consoles.boxes[leave[0]].append, t)
        else:
            record(t)

    n_rec = int(duration_s / GRID_S + 1e-9) + 1
    stops = [k * GRID_S for k in range(n_rec)] + ([leave[1]] if leave is not None else [])
    consoles.run(duration_s, at=stops, each=each)
    log.close()
    return LiveRun(scenario_path, log_path, seen)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> LiveRun:
    folder = tmp_path_factory.mktemp("live_score")
    return _run(short_mmss_scenario(folder), folder / "session.sqlite")


@pytest.fixture(scope="module")
def scored(live_run: LiveRun) -> RunMetrics:
    metrics = replay_log(live_run.log, live_run.scenario).metrics
    return metrics


def _edited_copy(src: Path, dst: Path, sql: str) -> Path:
    copy_log(src, dst, pack=False)  # one row each: plain SQL edits every row
    with sqlite3.connect(dst) as db:
        db.execute(sql)
    return dst


def test_the_replay_is_each_consoles_own_prediction(live_run: LiveRun) -> None:
    """What each console showed (predicted now, naive) is rebuilt exactly from the log."""
    r = replay_log(live_run.log, live_run.scenario)
    trace = r.trace
    assert trace.n_samples == 40 and np.allclose(np.diff(trace.t_s), 0.25)
    for c in trace.consoles:
        ct = trace.console(c)
        compared = 0
        for i, t in enumerate(trace.t_s):
            q_hat, q_shadow, naive = live_run.seen[c][round(t / GRID_S)]
            if q_hat is None:
                assert np.isnan(ct.q_hat_rad[i]).all()
                continue
            np.testing.assert_allclose(ct.q_hat_rad[i, :7], q_hat, atol=1e-9, err_msg=f"{c} {t}")
            assert naive is not None
            np.testing.assert_allclose(ct.q_naive_rad[i, :7], naive, atol=0)
            if c == "c3":  # never primary: its shadow knew exactly its own sequences
                assert q_shadow is not None
                np.testing.assert_allclose(ct.q_noshare_rad[i, :7], q_shadow, atol=1e-9)
            compared += 1
        assert compared >= 38, c
    assert r.notes and "measured" in r.notes[0]


def test_a_console_that_knows_every_command_predicts_well(tmp_path: Path) -> None:
    """c1 alone on the arm (SM group): every executed command is its own; c2, c3 watch."""
    text = SCENARIO.read_text()
    text = text[: text.index("[[subtasks]]")].replace("duration_s = 20.0", "duration_s = 6.0")
    text += '[[subtasks]]\nt_start = 0.0\nt_end = 6.0\nneeds = { c1 = ["g1"] }\n'
    (tmp_path / "sm.toml").write_text(text)
    run = _run(tmp_path / "sm.toml", tmp_path / "sm.sqlite", 6.0)
    metrics = replay_log(run.log, run.scenario).metrics
    c1 = metrics.console("c1")
    assert c1.n_samples >= 20 and c1.e_abs_mdeg is not None and c1.naive_e_abs_mdeg is not None
    assert c1.e_abs_mdeg < 20.0  # sensor noise and model mismatch only
    assert c1.naive_e_abs_mdeg > 10 * c1.e_abs_mdeg  # the arm moved; a stale view lags
    assert c1.sent > 0 and c1.fused == 0 and c1.rejected == 0
    assert metrics.console("c2").n_samples == 0  # in no group: nothing to predict


def test_a_console_is_scored_only_while_connected(tmp_path: Path) -> None:
    """c3's socket closes at 7.0 s: the arm drops its queue, and it has no ghost to
    show any more, so none of its samples after 7.0 s are scored; c1 stays scored."""
    leave_s = 7.0
    run = _run(short_mmss_scenario(tmp_path), tmp_path / "leave.sqlite", leave=("c3", leave_s))
    trace = replay_log(run.log, run.scenario).trace
    after = trace.t_s > leave_s
    assert after.sum() > 0 and np.isfinite(trace.console("c3").err_abs_rad[~after]).sum() > 0
    assert not np.isfinite(trace.console("c3").err_abs_rad[after]).any()
    assert np.isfinite(trace.console("c1").err_abs_rad[after]).all()


def test_mm_ss_metrics(scored: RunMetrics) -> None:
    for cm in scored.consoles:
        assert cm.n_samples >= 38 and cm.e_abs_mdeg is not None
        assert cm.naive_e_abs_mdeg is not None and cm.noshare_e_abs_mdeg is not None
        assert cm.sent > 0 and cm.r is not None and 0 < cm.r < 1
        assert len(cm.e_ma_abs_mdeg) == 2
    c1 = scored.console("c1")  # the primary of the first period fused the others' commands
    # It plans nothing past its window, so the switch drops none of its ticks.
    assert c1.fused > 0 and c1.rejected == 0


def test_a_console_never_told_the_fused_commands_is_worse(
    live_run: LiveRun, scored: RunMetrics, tmp_path: Path
) -> None:
    """The same session with the shared sequences to c3 taken out of the log: c3 then
    predicts from its own commands only, i.e. exactly its no-sharing baseline."""
    untold = _edited_copy(
        live_run.log,
        tmp_path / "untold.sqlite",
        "DELETE FROM events WHERE dir = 'out' AND dst = 'c3' AND kind = 'command_sequence'",
    )
    metrics = replay_log(untold, live_run.scenario).metrics
    told, blind = scored.console("c3"), metrics.console("c3")
    assert blind.e_abs_mdeg is not None and told.e_abs_mdeg is not None
    assert blind.e_abs_mdeg > told.e_abs_mdeg
    assert blind.e_abs_mdeg == pytest.approx(told.noshare_e_abs_mdeg, rel=1e-9)
    for c in ("c1", "c2"):  # the others are untouched
        assert metrics.console(c).e_abs_mdeg == scored.console(c).e_abs_mdeg


def test_truth_is_the_measured_samples(live_run: LiveRun) -> None:
    trace = replay_log(live_run.log, live_run.scenario).trace
    with contextlib.closing(open_readonly(live_run.log)) as db:
        rows = [json.loads(b) for (b,) in db.execute("SELECT body FROM events WHERE dir='sample'")]
    by_t = {round(s["t_m"], 6): s["q"] for s in rows}
    for i, t in enumerate(trace.t_s):
        np.testing.assert_array_equal(trace.q_true_rad["g1"][i], by_t[round(float(t), 6)])


def test_score_command(live_run: LiveRun, tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "score",
            str(live_run.log),
            "--scenario",
            str(live_run.scenario),
            "--out",
            str(tmp_path / "s"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "live_mmss" in res.output and "measurement arrival" in res.output
    data = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert [c["console"] for c in data["consoles"]] == ["c1", "c2", "c3"]
    for row in data["consoles"]:
        for key in ("R", "E_abs_mdeg", "E_ma_abs_mdeg", "naive_E_abs_mdeg",
                    "noshare_E_abs_mdeg", "E_arrival_abs_mdeg"):  # fmt: skip
            assert row[key] is not None, key
    assert "measured" in data["truth"]
    assert (tmp_path / "s" / "metrics.csv").is_file() and (tmp_path / "s" / "errors.csv").is_file()
    # The log names an unshipped scenario: without --scenario the command says what to do.
    res = runner.invoke(app, ["score", str(live_run.log), "--out", str(tmp_path / "t")])
    assert res.exit_code == 2 and "--scenario" in res.output


def test_bad_inputs(live_run: LiveRun, tmp_path: Path) -> None:
    with pytest.raises(SessionLogError, match="no such session log"):
        replay_log(tmp_path / "missing.sqlite", live_run.scenario)
    with pytest.raises(ConfigError, match="not 'paper-group4'"):
        replay_log(live_run.log, "paper/group4")
    empty = _edited_copy(live_run.log, tmp_path / "e.sqlite", "DELETE FROM events")
    with pytest.raises(SessionLogError, match="no state samples"):
        replay_log(empty, live_run.scenario)

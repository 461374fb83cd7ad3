"""The report's section "Real links" (mmteleop.scenarios.report.report_real_links), on short
runs."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from mmteleop.cli.main import app
from mmteleop.scenarios.report.report_config import ReportConfig
from mmteleop.scenarios.report.report_real_links import (
    DUPLICATES,
    LOSSES,
    QUICK_LOSSES,
    SCENARIOS,
    target_misses,
    write_real_links,
)
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.lossy import LossPoint

pytestmark = pytest.mark.slow


def test_the_section_has_the_sweep_and_the_outage_figure(tmp_path: Path) -> None:
    sc = load_scenario(resolve_scenario("paper/group4"))
    md, files = write_real_links(
        [sc], tmp_path, duration_s=40.0, seed=11, losses=(0.0, 0.2), duplicates=(0.02,)
    )
    assert [f.name for f in files] == ["table_real_links.csv", "fig_real_links_outages.png"]
    assert all(f.stat().st_size > 0 for f in files)
    with files[0].open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 + 2 * 2  # ideal, then each loss without and with copies
    assert {(r["loss"], r["copies"]) for r in rows[1:]} == {
        ("0.0", "1"), ("0.0", "3"), ("0.2", "1"), ("0.2", "3")
    }  # fmt: skip
    lossy = {r["copies"]: float(r["off_ticks"]) for r in rows if r["loss"] == "0.2"}
    assert lossy["3"] <= lossy["1"]  # the copies deliver what one copy loses
    assert md.startswith("## Real links") and f"| {sc.name} | 20% | 2% | 3 |" in md
    assert "fig_real_links_outages.png" in md


def _point(loss: float, dup: float, **kw: float) -> LossPoint:
    base: dict[str, Any] = dict(
        scenario="s", loss=loss, duplicate=dup, copies=3, consoles=("c1",), e_abs_mdeg=0.2,
        e_ma_worst_mdeg=0.3, e_p_mdeg=5.0, off_ticks=0.0, known=0.9, msgs_per_s=100.0,
        bytes_per_s=1e5, known_each=(0.9,),
    )  # fmt: skip
    base.update(kw)
    return LossPoint(**base)


def test_the_targets_are_the_issues() -> None:
    """Up to 5 % loss and 2 % duplicates: period mean <= 10 mdeg, E_p <= 2.5 deg, <= 0.1 %
    of ticks off, known within 2 points, <= 2x messages and bytes; up to 10 %: period
    mean <= 50 mdeg; beyond that nothing is asked of the numbers."""
    ideal = _point(0.0, 0.0, copies=1)
    assert target_misses(_point(0.05, 0.02), ideal) == []
    for kw in (
        {"e_ma_worst_mdeg": 10.5},
        {"e_p_mdeg": 2600.0},
        {"off_ticks": 0.0011},
        {"known_each": (0.875,)},
        {"msgs_per_s": 201.0},
        {"bytes_per_s": 2.01e5},
    ):
        assert len(target_misses(_point(0.05, 0.02, **kw), ideal)) == 1, kw
    assert target_misses(_point(0.10, 0.02, e_ma_worst_mdeg=40.0, e_p_mdeg=9e3), ideal) == []
    assert len(target_misses(_point(0.10, 0.02, e_ma_worst_mdeg=51.0), ideal)) == 1
    assert target_misses(_point(0.20, 0.02, e_ma_worst_mdeg=900.0), ideal) == []


def test_quick_runs_the_sweep_on_every_scenario_at_fewer_points(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``report --quick`` runs "Real links" at 5 % and 10 % loss with 2 % duplicates,
    its runs as long as the sweeps'; ``--no-real-links`` leaves it out; the full
    report runs every point."""
    import mmteleop.scenarios.report.report as report_module

    seen: list[ReportConfig] = []

    def capture(config: ReportConfig, *args: object, **kw: object) -> None:
        seen.append(config)
        raise SystemExit(0)

    monkeypatch.setattr(report_module, "run_report", capture)
    for flags in ([], ["--no-real-links"], ["--sweep-duration", "40"]):
        res = CliRunner().invoke(app, ["report", "--quick", "--out", str(tmp_path), *flags])
        assert res.exit_code == 0, res.output
    quick, off, short = seen
    assert quick.real_links and not off.real_links
    assert quick.real_links_losses == QUICK_LOSSES and quick.real_links_duplicates == (0.02,)
    assert short.real_links_duration_s == 40.0
    full = ReportConfig.full()
    assert full.real_links_losses == LOSSES and full.real_links_duplicates == DUPLICATES
    assert set(SCENARIOS) == {"default", *(f"paper/group{g}" for g in range(1, 6))}

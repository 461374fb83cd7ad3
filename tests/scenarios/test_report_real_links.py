"""The report's section "Real links" (scenarios.report_real_links), on short runs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from scenarios.config import load_scenario, resolve_scenario
from scenarios.report_real_links import write_real_links

pytestmark = pytest.mark.slow


def test_the_section_has_the_sweep_and_the_outage_figure(tmp_path: Path) -> None:
    sc = load_scenario(resolve_scenario("paper/group4"))
    md, files = write_real_links(
        sc, tmp_path, duration_s=40.0, seed=11, losses=(0.0, 0.2), duplicates=(0.02,)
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
    assert md.startswith("## Real links") and "| 20% | 2% | 3 |" in md
    assert "fig_real_links_outages.png" in md

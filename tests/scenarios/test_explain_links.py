"""``mmteleop explain`` names loss and outages as causes (docs/method.md, "Real links")."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.audit_io import budget_table, load_audit, write_audit
from mmteleop.scenarios.scoring.budget import audit_run
from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.virtual.runner import VirtualRun


def _text(table: object) -> str:
    con = Console(width=200, record=True)
    con.print(table)
    return con.export_text()


def test_explain_names_loss_and_outages(tmp_path: Path) -> None:
    """A run on lossy links with an outage: the audit keeps what the links did, and
    the budget of each console says so (loss and outage as causes), also read back."""
    outage = [{"party": "c2", "t0_s": 10.0, "t1_s": 20.0, "mode": "hold"}]
    sc = with_loss(load_scenario(resolve_scenario("default")), 0.2, 0.02, copies=1, outages=outage)
    run = VirtualRun(sc, duration_s=40.0, audit=True)
    audit = audit_run(run, run.run().freeze())
    assert audit.links is not None and audit.links.lost > 0 and audit.links.dark > 0
    assert audit.links.loss == 0.2 and audit.links.copies == 1
    back = load_audit(write_audit(audit, tmp_path))
    assert back.links == audit.links
    text = "\n".join(_text(budget_table(back, c)) for c in back.consoles)
    assert "20.0% loss" in text and "messages lost" in text
    assert "cause: loss" in text  # at 20 % loss and one copy some ticks are lost
    assert "outages: [10, 20) hold: " in text and "cause: outage" in text


def test_ideal_links_say_nothing_about_links(tmp_path: Path) -> None:
    """Without loss or outages the budget is as before: no line about the links."""
    sc = load_scenario(resolve_scenario("default"))
    run = VirtualRun(sc, duration_s=20.0, audit=True)
    audit = audit_run(run, run.run().freeze())
    text = "\n".join(_text(budget_table(audit, c)) for c in audit.consoles)
    assert "loss" not in text and "outage" not in text

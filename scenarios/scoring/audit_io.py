"""Audits on disk and on screen: ``audit.json``, ``mmteleop explain`` (the error budget)."""

from __future__ import annotations

import json
from pathlib import Path

from rich.table import Table

from mmteleop.console.agent.book import GhostBasis
from mmteleop.errors import ConfigError
from mmteleop.scenarios.scoring.budget import Cause, ConsoleAudit, LinkFacts, RunAudit
from mmteleop.scenarios.scoring.oracle import Fate

__all__ = ["AUDIT_FILE", "budget_table", "load_audit", "write_audit"]

AUDIT_FILE = "audit.json"


def write_audit(audit: RunAudit, out_dir: str | Path) -> Path:
    """Write ``audit.json`` into ``out_dir`` (created if missing); returns its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / AUDIT_FILE
    path.write_text(json.dumps(audit.to_json_dict(), indent=1) + "\n")
    return path


def load_audit(path: str | Path) -> RunAudit:
    """Read an ``audit.json`` (or the one in a run folder).

    Raises:
        ConfigError: Missing file, or not an audit.
    """
    p = Path(path)
    if p.is_dir():
        p = p / AUDIT_FILE
    if not p.is_file():
        raise ConfigError(
            f"{p} not found: run `mmteleop simulate SCENARIO --out DIR` (it writes {AUDIT_FILE})"
        )
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{p} is not JSON: {err}") from None
    if not isinstance(d, dict) or d.get("format") != "mmteleop.audit":
        raise ConfigError(f"{p} is not an mmteleop audit file")
    return RunAudit(
        str(d["scenario"]),
        int(d["seed"]),
        float(d["duration_s"]),
        tuple(ConsoleAudit.from_json_dict(c) for c in d["consoles"]),
        LinkFacts.from_json_dict(d["links"]) if isinstance(d.get("links"), dict) else None,
    )


def _fmt(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def budget_table(audit: RunAudit, console: ConsoleAudit) -> Table:
    """One console's error budget: a row per cause (share of samples, mean, contribution)."""
    caption = _fates_line(console)
    if audit.links is not None:
        caption = "\n".join([caption, *audit.links.lines(console)])
    t = Table(
        title=f"{audit.scenario} {console.console}: mean |E| {_fmt(console.e_abs_mdeg)} mdeg",
        caption=caption,
    )
    t.add_column("cause")
    t.add_column("samples", justify="right")
    t.add_column("mean |e|", justify="right")
    t.add_column("adds", justify="right")
    t.add_column("peak", justify="right")
    for row in console.budget:
        if not row.samples and row.cause is not Cause.MODEL:
            continue
        t.add_row(
            row.cause.value,
            f"{100 * row.share:.1f} %",
            _fmt(row.mean_abs_mdeg),
            _fmt(row.contribution_mdeg, 3),
            _fmt(row.peak_mdeg, 1),
        )
    return t


def _fates_line(c: ConsoleAudit) -> str:
    held = sum(c.fates.values())
    parts = [f"{c.fates.get(f, 0)} {f.value}" for f in Fate if c.fates.get(f)]
    known = 100 * c.basis.get(GhostBasis.KNOWN, 0.0)
    return (
        f"mdeg; 'adds' sums to the mean. Ticks: {held} checked, {', '.join(parts) or 'none'}; "
        f"ghost on known commands {known:.0f} % of the time"
    )

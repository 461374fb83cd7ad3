"""The report's tables: rows of the CSVs (and of the Markdown built on them).

Every number of ours is read from a run's :class:`~mmteleop.scenarios.scoring.metrics.RunMetrics`
(or its arrival error or audit); CSV cells hold the exact float (``repr``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mmteleop.console.agent.book import GhostBasis
from mmteleop.scenarios.report.jobs import RunOutcome
from mmteleop.scenarios.report.paper_tables import PaperRow, paper_row
from mmteleop.scenarios.report.sweeps import SweepPoint, fastest_route
from mmteleop.scenarios.scoring.budget import Cause
from mmteleop.scenarios.scoring.oracle import Fate

__all__ = [
    "Row",
    "all_sharing_label",
    "budget_rows",
    "max_of",
    "paper_label",
    "paper_table_rows",
    "rule_label",
    "rule_rows",
    "sweep_rows",
    "write_csv",
]

Row = dict[str, Any]


def paper_label(group: int) -> str:
    return f"paper/group{group}"


def rule_label(group: int) -> str:
    """Label of group ``group`` run under the paper's threshold rule."""
    return f"paper-rule/group{group}"


def all_sharing_label(group: int) -> str:
    """Label of group ``group`` run with every console sharing."""
    return f"all-sharing/group{group}"


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def write_csv(rows: Sequence[Row], path: Path) -> Path:
    """Rows as CSV (columns of the first row, empty cells for ``None``)."""
    header: list[str] = []
    for row in rows:
        header += [k for k in row if k not in header]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([[_cell(row.get(k)) for k in header] for row in rows])
    return path


def _tau_c_text(row: PaperRow) -> str:
    return "/".join("-" if t is None else f"{t:g}" for t in row.tau_c_s)


def _or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def paper_table_rows(outcomes: Mapping[str, RunOutcome], groups: Sequence[int]) -> list[Row]:
    """Per console of ``groups``: the paper's values beside ours (CSV columns)."""
    rows: list[Row] = []
    for g in groups:
        out = outcomes.get(paper_label(g))
        if out is None:
            continue
        for cm in out.metrics.consoles:
            p = paper_row(g, cm.console)
            arr = out.arrival[cm.console]
            up, down, tau_c = out.delays_s[cm.console]
            row: Row = {
                "group": g,
                "console": cm.console,
                "uses_method": p.uses_method,
                "R_paper": p.r_text,
                "R_paper_value": p.r,
                "R_config": p.r_config,
                "R": cm.r,
                "tau_u_paper_s": p.tau_u_s,
                "tau_d_paper_s": p.tau_d_s,
                "loop_fluct_paper_s": p.loop_fluct_s,
                "tau_c_paper_s": _tau_c_text(p),
                "tau_c_fluct_paper_s": p.tau_c_fluct_s,
                "tau_u_s": _or_none(up),
                "tau_d_s": _or_none(down),
                "tau_c_mean_s": _or_none(tau_c),
                "E_paper": p.e_mdeg,
                "E_signed_mdeg": cm.e_signed_mdeg,
                "E_abs_mdeg": cm.e_abs_mdeg,
            }
            for i in range(3):
                row[f"E_ma{i + 1}_paper"] = p.e_ma_mdeg[i] if p.e_ma_mdeg else None
                sig, ab = cm.e_ma_signed_mdeg, cm.e_ma_abs_mdeg
                row[f"E_ma{i + 1}_signed_mdeg"] = sig[i] if i < len(sig) else None
                row[f"E_ma{i + 1}_abs_mdeg"] = ab[i] if i < len(ab) else None
            row |= {
                "E_p_paper": p.e_p_mdeg,
                "E_p_mdeg": cm.e_p_mdeg,
                "t_p_paper_s": p.t_p_s,
                "t_p_s": cm.t_p_s,
                "n_peaks": cm.n_peaks,
                "n_peaks_unsettled": cm.n_peaks_unsettled,
                "E_arr_signed_mdeg": arr.e_signed_mdeg,
                "E_arr_abs_mdeg": arr.e_abs_mdeg,
                "E_arr_p_mdeg": arr.e_p_mdeg,
                "naive_E_abs_mdeg": cm.naive_e_abs_mdeg,
                "naive_E_p_mdeg": cm.naive_e_p_mdeg,
                "noshare_E_abs_mdeg": cm.noshare_e_abs_mdeg,
                "noshare_E_p_mdeg": cm.noshare_e_p_mdeg,
                "late": cm.late,
                "rejected": cm.rejected,
                "fused": cm.fused,
                "sent": cm.sent,
            }
            rows.append(row)
    return rows


def budget_rows(outcomes: Mapping[str, RunOutcome], groups: Sequence[int]) -> list[Row]:
    """Per console of the audited paper runs: the oracle's counts and the error budget."""
    rows: list[Row] = []
    for g in groups:
        out = outcomes.get(paper_label(g))
        if out is None or out.audit is None:
            continue
        for c in out.audit.consoles:
            row: Row = {"group": g, "console": c.console, "E_abs_mdeg": c.e_abs_mdeg}
            for r in c.budget:
                key = r.cause.name.lower()
                row[f"{key}_mdeg"] = r.contribution_mdeg
                row[f"{key}_share"] = r.share
            row["model_peak_mdeg"] = c.budget[list(Cause).index(Cause.MODEL)].peak_mdeg
            for fate in Fate:
                row[f"ticks_{fate.value}"] = int(c.fates.get(fate, 0))
            row["ghost_known_share"] = c.basis.get(GhostBasis.KNOWN, 0.0)
            rows.append(row)
    return rows


def rule_rows(outcomes: Mapping[str, RunOutcome], groups: Sequence[int]) -> list[Row]:
    """Per console of ``groups``: the paper's threshold rule beside ours (the margin rule)."""
    rows: list[Row] = []
    for g in groups:
        ours, paper = outcomes.get(paper_label(g)), outcomes.get(rule_label(g))
        if ours is None or paper is None:
            continue
        for cm in ours.metrics.consoles:
            pm = paper.metrics.console(cm.console)
            rows.append(
                {
                    "group": g,
                    "console": cm.console,
                    "late_paper_rule": pm.late,
                    "late_margin_rule": cm.late,
                    "rejected_paper_rule": pm.rejected,
                    "rejected_margin_rule": cm.rejected,
                    "sent_paper_rule": pm.sent,
                    "sent_margin_rule": cm.sent,
                    "E_abs_paper_rule_mdeg": pm.e_abs_mdeg,
                    "E_abs_margin_rule_mdeg": cm.e_abs_mdeg,
                    "E_ma_max_paper_rule_mdeg": max_of(list(pm.e_ma_abs_mdeg)),
                    "E_ma_max_margin_rule_mdeg": max_of(list(cm.e_ma_abs_mdeg)),
                    "E_p_paper_rule_mdeg": pm.e_p_mdeg,
                    "E_p_margin_rule_mdeg": cm.e_p_mdeg,
                }
            )
    return rows


def _mean(vals: Sequence[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return sum(xs) / len(xs) if xs else None


def max_of(vals: Sequence[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return max(xs) if xs else None


def _summary(out: RunOutcome) -> Row:
    cms = out.metrics.consoles
    n = len(cms)
    return {
        "R": _mean([c.r for c in cms]),
        "E_signed_mdeg": _mean([c.e_signed_mdeg for c in cms]),
        "E_abs_mdeg": _mean([c.e_abs_mdeg for c in cms]),
        "E_p_mdeg": max_of([c.e_p_mdeg for c in cms]),
        "t_p_s": _mean([c.t_p_s for c in cms]),
        "n_peaks": sum(c.n_peaks for c in cms),
        "n_peaks_unsettled": sum(c.n_peaks_unsettled for c in cms),
        "E_arr_abs_mdeg": _mean([a.e_abs_mdeg for a in out.arrival.values()]),
        "naive_E_abs_mdeg": _mean([c.naive_e_abs_mdeg for c in cms]),
        "noshare_E_abs_mdeg": _mean([c.noshare_e_abs_mdeg for c in cms]),
        "fused": sum(c.fused for c in cms),
        "late": sum(c.late for c in cms),
        "rejected": sum(c.rejected for c in cms),
        "sent": sum(c.sent for c in cms),
        "fused_per_console": sum(c.fused for c in cms) / n,
        "late_per_console": sum(c.late for c in cms) / n,
        "wall_s": out.wall_s,
        "wall_per_virtual_s": out.wall_s / out.metrics.duration_s,
        "events": out.events,
        "messages": out.messages,
    }


def sweep_rows(
    outcomes: Mapping[str, RunOutcome], points: Sequence[SweepPoint], sweep: str
) -> list[Row]:
    """One row per point of ``sweep``: its parameters and the means over its consoles.

    ``E_abs``, ``E_signed``, ``t_p``, ``R`` and baselines are means over consoles,
    ``E_p`` the maximum, counts are totals. Route rows also name the faster route
    of their case by the delay matrix (``fastest``).
    """
    rows = []
    for p in points:
        if p.sweep != sweep or p.label not in outcomes:
            continue
        row: Row = {"label": p.label, **p.params}
        if sweep == "route":
            row["fastest"] = fastest_route(p.table)
            row["is_fastest"] = row["fastest"] == p.params["route"]
        rows.append(row | _summary(outcomes[p.label]))
    return rows

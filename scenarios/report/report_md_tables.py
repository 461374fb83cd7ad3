"""The report's Markdown tables, rendered from the CSV rows it wrote.

A number in a table is the CSV's number rounded (:func:`md_cell`), nothing
recomputed. :mod:`mmteleop.scenarios.report.report_md` puts them into ``report.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mmteleop.scenarios.report.report_tables import Row

__all__ = [
    "budget_markdown",
    "md_cell",
    "md_escape",
    "md_pair",
    "md_table",
    "paper_markdown",
    "rule_markdown",
    "sweep_markdown",
]


def md_cell(v: Any, digits: int = 2) -> str:
    """A cell: ``-`` for missing, numbers to ``digits`` decimals."""
    if v is None or v == "":
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def md_pair(paper: Any, ours: Any, digits: int = 2) -> str:
    """A cell *paper / ours*."""
    return f"{md_cell(paper, digits)} / {md_cell(ours, digits)}"


def md_escape(text: str) -> str:
    """A cell's text with its pipes escaped (``|E|`` would split a GFM table's cell)."""
    return text.replace("\\|", "|").replace("|", "\\|")


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown (GFM) table; pipes in the cells are escaped (:func:`md_escape`)."""

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(md_escape(str(c)) for c in cells) + " |"

    lines = [line(header), "|" + "---|" * len(header)]
    lines += [line(r) for r in rows]
    return "\n".join(lines)


def paper_markdown(rows: Sequence[Row]) -> str:
    """Table 1/2 rows: paper / ours per metric, then the baselines."""
    main = []
    base = []
    for r in rows:
        who = [str(r["group"]), r["console"] + ("" if r["uses_method"] else " (no sharing)")]
        main.append(
            [
                *who,
                md_pair(r["R_paper"], r["R"], 3),
                f"{r['tau_u_paper_s']:g}({r['loop_fluct_paper_s']:g}) / {md_cell(r['tau_u_s'])}",
                f"{r['tau_d_paper_s']:g}({r['loop_fluct_paper_s']:g}) / {md_cell(r['tau_d_s'])}",
                f"{r['tau_c_paper_s']} ({r['tau_c_fluct_paper_s']:g}) / "
                + md_cell(r["tau_c_mean_s"]),
                md_pair(r["E_paper"], r["E_signed_mdeg"]),
                *(md_pair(r[f"E_ma{i}_paper"], r[f"E_ma{i}_signed_mdeg"]) for i in (1, 2, 3)),
                md_pair(r["E_p_paper"], r["E_p_mdeg"], 1),
                md_pair(r["t_p_paper_s"], r["t_p_s"]),
            ]
        )
        base.append(
            [
                *who,
                md_cell(r["E_abs_mdeg"]),
                *(md_cell(r[f"E_ma{i}_abs_mdeg"]) for i in (1, 2, 3)),
                md_cell(r["E_arr_signed_mdeg"]),
                md_cell(r["E_arr_abs_mdeg"]),
                md_cell(r["E_arr_p_mdeg"], 1),
                md_cell(r["naive_E_abs_mdeg"]),
                md_cell(r["noshare_E_abs_mdeg"]),
                f"{r['n_peaks']} ({r['n_peaks_unsettled']})",
                str(r["late"]),
                str(r["fused"]),
            ]
        )
    head = [
        "group",
        "console",
        "R",
        "tau_u [s]",
        "tau_d [s]",
        "tau_c c1/c2/c3 [s]",
        "E",
        "E_ma c1",
        "E_ma c2",
        "E_ma c3",
        "E_p",
        "t_p [s]",
    ]
    head2 = [
        "group",
        "console",
        "|E|",
        "|E_ma| c1",
        "|E_ma| c2",
        "|E_ma| c3",
        "E_arr",
        "|E_arr|",
        "E_arr_p",
        "naive |E|",
        "no-share |E|",
        "peaks (unsettled)",
        "late",
        "fused",
    ]
    return (
        "Each cell is *paper / ours*. Errors in mdeg (1e-3 deg), signed like the paper's; "
        "delays: the paper's base(fluctuation) / our measured mean.\n\n"
        + md_table(head, main)
        + "\n\nOurs only: absolute errors, the paper-style arrival error, and the baselines "
        "(naive: the last measured state; no-share: own commands only).\n\n" + md_table(head2, base)
    )


def budget_markdown(rows: Sequence[Row]) -> str:
    """The error budget of every console of the paper runs, and the oracle's counts."""
    head = [
        "group",
        "console",
        "|E|",
        "model + noise",
        "unknown tick",
        "late/refused",
        "stale intent",
        "switch",
        "oracle mismatch",
        "model peak",
        "ticks checked",
        "mismatched",
        "ghost on known",
    ]
    body = []
    for r in rows:
        checked = sum(int(r[k]) for k in r if k.startswith("ticks_"))
        body.append(
            [
                str(r["group"]),
                r["console"],
                md_cell(r["E_abs_mdeg"]),
                md_cell(r["model_mdeg"], 3),
                md_cell(r["unknown_mdeg"], 3),
                md_cell(r["refused_mdeg"], 3),
                md_cell(r["stale_mdeg"], 3),
                md_cell(r["switch_mdeg"], 3),
                md_cell(r["bug_mdeg"], 3),
                md_cell(r["model_peak_mdeg"], 1),
                str(checked),
                str(r["ticks_mismatch"]),
                f"{100 * float(r['ghost_known_share']):.0f} %",
            ]
        )
    return (
        "Each console's mean |E| split by cause (mdeg; the causes add up to |E|): for every "
        "scored sample, the commands that ran between the measurement the ghost rests on and "
        "now are compared with what the console held (`scenarios/scoring/oracle.py`, "
        "`scenarios/scoring/budget.py`). *Mismatched* ticks (held as known, and something else "
        "ran) "
        "would be a bug. *Ghost on known*: share of the time every command from the "
        "measurement to now was known.\n\n" + md_table(head, body)
    )


def rule_markdown(rows: Sequence[Row]) -> str:
    """Groups 1-5 under the paper's threshold rule beside the margin rule."""
    head = ["group", "console", "late", "rejected", "|E|", "worst |E_ma|", "E_p"]
    body = [
        [
            str(r["group"]),
            r["console"],
            md_pair(r["late_paper_rule"], r["late_margin_rule"]),
            md_pair(r["rejected_paper_rule"], r["rejected_margin_rule"]),
            md_pair(r["E_abs_paper_rule_mdeg"], r["E_abs_margin_rule_mdeg"]),
            md_pair(r["E_ma_max_paper_rule_mdeg"], r["E_ma_max_margin_rule_mdeg"]),
            md_pair(r["E_p_paper_rule_mdeg"], r["E_p_margin_rule_mdeg"], 1),
        ]
        for r in rows
    ]
    return (
        "Each cell is *paper's rule / margin rule*, same scenario and seed. The paper's rule "
        "sets `tau_T = k_p tau_u` (Eq. 21, `k_p` inside Eq. 22); the margin rule never lets "
        "`tau_T` below a bound of the uplink delay: the largest recent delay plus five "
        "root-mean-square changes of the delay over the age of the console's information "
        "(`console/rules/threshold.py`, docs/method.md). Late: commands the arm refused as late "
        "plus auxiliary commands that reached the primary after it had sent their tick.\n\n"
        + md_table(head, body)
    )


def sweep_markdown(rows: Sequence[Row], cols: Sequence[tuple[str, str, int]]) -> str:
    """A sweep's table: ``cols`` are (CSV key, header, digits)."""
    return md_table(
        [c[1] for c in cols], [[md_cell(r.get(k), d) for k, _, d in cols] for r in rows]
    )

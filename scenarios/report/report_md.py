"""``report.md``: the report's text, findings and figures around its tables.

Called by :func:`mmteleop.scenarios.report.report.run_report` with the CSV rows it wrote; the tables
are :mod:`mmteleop.scenarios.report.report_md_tables`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from mmteleop.estimators import EstimatorPolicy
from mmteleop.method import ShareRoute
from mmteleop.scenarios.report import figures
from mmteleop.scenarios.report.findings import (
    DISTURB_FACTOR,
    FLAT_LEVEL_MDEG,
    Finding,
    check_buildups,
    check_flat,
    check_nonsharing_disturbs,
    check_sharing_spares,
)
from mmteleop.scenarios.report.jobs import RunOutcome
from mmteleop.scenarios.report.paper_tables import PAPER_ROWS
from mmteleop.scenarios.report.report_config import ReportConfig
from mmteleop.scenarios.report.report_md_tables import (
    budget_markdown,
    md_cell,
    paper_markdown,
    rule_markdown,
    sweep_markdown,
)
from mmteleop.scenarios.report.report_plants import plants_markdown
from mmteleop.scenarios.report.report_tables import Row
from mmteleop.scenarios.report.sweeps import NODE_SPOKES_S


def report_findings(outcomes: Mapping[str, RunOutcome], ratio_rows: Sequence[Row]) -> list[Finding]:
    """The four findings of the paper checked on the report's runs (report.md's list)."""
    runs = {
        int(str(o.params["group"])): o.metrics for o in outcomes.values() if "group" in o.params
    }
    nonsharing = {r.group: r.console for r in PAPER_ROWS if not r.uses_method}
    references = {
        int(str(o.params["variant_of"])): o.metrics
        for o in outcomes.values()
        if o.params.get("variant") == "all-sharing"
    }
    arrival = {
        int(str(o.params["group"])): {c: a.e_abs_mdeg for c, a in o.arrival.items()}
        for o in outcomes.values()
        if "group" in o.params
    }
    return [
        check_flat(runs, arrival_abs_mdeg=arrival),
        check_buildups(runs.get(5), ratio_rows),
        check_nonsharing_disturbs(runs, nonsharing, references),
        check_sharing_spares(runs, nonsharing, references),
    ]


def _tie(a: float, b: float) -> bool:
    """Equal within 1 % (or both below 0.01 mdeg)."""
    return abs(a - b) <= max(0.01, 0.01 * max(abs(a), abs(b)))


def _beyond_text(tables: Mapping[str, Sequence[Row]]) -> dict[str, str]:
    text: dict[str, str] = {}
    ratio = tables["sweep_ratio.csv"]
    by = {(r["estimator"], r["R_set"]): r for r in ratio}
    run_max, window = EstimatorPolicy.RUNNING_MAX, EstimatorPolicy.SLIDING_WINDOW_MAX
    wins = [
        (rs, by[(window, rs)]["E_abs_mdeg"], by[(run_max, rs)]["E_abs_mdeg"])
        for (est, rs) in by
        if est == run_max and (window, rs) in by
    ]
    wins = [w for w in wins if w[1] is not None and w[2] is not None]
    if wins:
        n = sum(s < r and not _tie(s, r) for _, s, r in wins)
        ties = sum(_tie(s, r) for _, s, r in wins)
        text["ratio"] = (
            f"The sliding-window estimator has the lower mean |E| at {n} of {len(wins)} ratios, "
            f"ties (within 1 %) at {ties} "
            + "("
            + ", ".join(f"R {rs:g}: {s:.2f} vs {r:.2f} mdeg" for rs, s, r in wins)
            + ")."
        )
    team = tables["sweep_team.csv"]
    if team:
        lo, hi = min(team, key=lambda r: r["consoles"]), max(team, key=lambda r: r["consoles"])
        text["team"] = (
            f"From {lo['consoles']} consoles on {lo['arms']} arm(s) to {hi['consoles']} on "
            f"{hi['arms']}: mean |E| {md_cell(lo['E_abs_mdeg'])} -> "
            f"{md_cell(hi['E_abs_mdeg'])} mdeg, late commands per console "
            f"{md_cell(lo['late_per_console'], 1)} -> {md_cell(hi['late_per_console'], 1)}, "
            f"fused per console {md_cell(lo['fused_per_console'], 1)} -> "
            f"{md_cell(hi['fused_per_console'], 1)}, wall time per virtual second "
            f"{md_cell(lo['wall_per_virtual_s'], 3)} -> {md_cell(hi['wall_per_virtual_s'], 3)} s."
        )
    route = tables["sweep_route.csv"]
    cases = sorted({(r["R_set"], r["node"]) for r in route})
    parts = []
    for rs, node in cases:
        rows = {r["route"]: r for r in route if (r["R_set"], r["node"]) == (rs, node)}
        if ShareRoute.DIRECT in rows and ShareRoute.NODE in rows:
            f = rows[ShareRoute.DIRECT]["fastest"]
            d, v = rows[ShareRoute.DIRECT]["E_abs_mdeg"], rows[ShareRoute.NODE]["E_abs_mdeg"]
            if d is not None and v is not None:
                better = ShareRoute.DIRECT if d < v else ShareRoute.NODE
                verdict = (
                    "both routes give the same error"
                    if _tie(d, v)
                    else f"the fastest route is {'' if f == better else 'not '}the one with "
                    "the lower error"
                )
                parts.append(
                    f"R {rs:g}, {node} node: fastest = {f}; mean |E| direct {d:.2f}, via node "
                    f"{v:.2f} mdeg, so {verdict}"
                )
    if parts:
        text["route"] = "; ".join(parts) + "."
    return text


def _config_text(config: ReportConfig, executor: str, wall_s: float) -> str:
    paper = (
        "as in the files (700 s)"
        if config.paper_duration_s is None
        else (f"{config.paper_duration_s:g} s (sub-task windows scaled)")
    )
    return (
        f"Mode **{config.mode}**: paper runs {paper}; sweeps {config.sweep_duration_s:g} s each. "
        f"Executor `{executor}`; all runs took {wall_s:.1f} s of wall time."
    )


def write_report(
    out: Path,
    config: ReportConfig,
    outcomes: Mapping[str, RunOutcome],
    tables: Mapping[str, Sequence[Row]],
    *,
    executor: str,
    wall_s: float,
) -> tuple[Path, list[Path]]:
    """Draw the figures and write ``out/report.md``; returns it and the figure paths."""
    figs: list[Path] = []
    g5, g6, g7 = (outcomes.get(f"paper/group{g}") for g in (5, 6, 7))
    if g5 is not None and g5.figures is not None:
        figs.append(
            figures.delay_figure(
                g5.figures,
                out / "fig5_delays.png",
                "Group 5: simulated time-varying delays (cf. Fig. 5)",
            )
        )
        figs.append(
            figures.joints_figure(
                g5.figures,
                "c1",
                "g1",
                out / "fig6_joints.png",
                "Group 5: joint angles of console c1 (cf. Fig. 6)",
            )
        )
    for g, o, name in (
        (5, g5, "fig7_group5_errors.png"),
        (6, g6, "fig8_group6_errors.png"),
        (7, g7, "fig9_group7_errors.png"),
    ):
        if o is not None and o.figures is not None:
            title = f"Group {g}: prediction error of each console (cf. Fig. {g + 2})"
            figs.append(figures.errors_figure(o.figures, out / name, title))
    figs.append(figures.ratio_sweep_figure(tables["sweep_ratio.csv"], out / "sweep_ratio.png"))
    figs.append(figures.team_sweep_figure(tables["sweep_team.csv"], out / "sweep_team.png"))
    figs.append(figures.route_sweep_figure(tables["sweep_route.csv"], out / "sweep_route.png"))

    finds = report_findings(outcomes, tables["sweep_ratio.csv"])
    beyond = _beyond_text(tables)
    md = [
        "# Reproduction report: Li, Zhang & Feng (2021), Tables 1-2 and beyond",
        "",
        _config_text(config, executor, wall_s),
        "",
        "**Our error** `E` is `compute_metrics`' predicted-now error: each console's predicted "
        "joint angles minus the true ones, mean over joints, sampled on the recorder grid. "
        "`E_arr` is the paper-style error: the prediction for time `t_m` that the console held "
        "when the measurement of `t_m` arrived. `E_ma c1/c2/c3` are the periods where c1, c2, "
        "c3 are primary. `t_p` is the mean time a peak (|e| > 50 mdeg) takes to settle.",
        "",
        "## Table 1 (Type 1: every console shares)",
        "",
        paper_markdown(tables["table1.csv"]),
        "",
        "## Table 2 (Type 2: one console does not share)",
        "",
        "The paper gives Table 2's conditions only (its results are Figs. 8-9), so the paper "
        "side of the result cells is empty.",
        "",
        paper_markdown(tables["table2.csv"]),
        "",
        "## Findings",
        "",
        f"Criteria: flat = every period's mean |e| below {FLAT_LEVEL_MDEG:g} mdeg; a "
        f"disturbance = a period's mean |e| at least x{DISTURB_FACTOR:g} the same console's in "
        "the same scenario run with every console sharing (same seed, delays and operators). "
        "See `scenarios/report/findings.py`.",
        "",
    ]
    for k, fnd in enumerate(finds, 1):
        md += [f"{k}. **{fnd.claim}** — *{fnd.verdict}*. {fnd.evidence}", ""]
    md += [
        "## Error budget (consistency oracle)",
        "",
        budget_markdown(tables["table_budget.csv"]),
        "",
        "## Threshold rule: the paper's (Eq. 21 alone) beside ours (margin rule)",
        "",
        rule_markdown(tables["table_rule.csv"]),
        "",
    ]
    if tables.get("table_plants.csv"):
        md += [
            "## Plant engines: the arm in MuJoCo beside the Pinocchio plant",
            "",
            plants_markdown(tables["table_plants.csv"], config.paper_duration_s or 700.0),
            "",
        ]
    md += ["## Figures", ""]
    md += [f"![{p.stem}]({p.name})" for p in figs if p.name.startswith("fig")]
    md += [
        "",
        "## Beyond the paper",
        "",
        "### Delay ratio R from 0 to 2, running max vs sliding window",
        "",
        "Three consoles, one arm, `tau_u` 6(2) s, `tau_d` 11(2) s, every console link "
        "`tau_c = R (tau_u + tau_d)` (0.5 s fluctuation). Means over the consoles; E_p is the "
        "largest console peak.",
        "",
        sweep_markdown(
            tables["sweep_ratio.csv"],
            [
                ("estimator", "estimator", 0),
                ("R_set", "R set", 2),
                ("R", "R measured", 3),
                ("E_abs_mdeg", "|E|", 2),
                ("E_p_mdeg", "E_p", 1),
                ("t_p_s", "t_p [s]", 2),
                ("n_peaks_unsettled", "unsettled", 0),
                ("E_arr_abs_mdeg", "|E_arr|", 2),
                ("naive_E_abs_mdeg", "naive |E|", 1),
            ],
        ),
        "",
        beyond.get("ratio", ""),
        "",
        "![sweep_ratio](sweep_ratio.png)",
        "",
        "### Team size",
        "",
        "`n` consoles on `k` arms, each arm an MM/SS group of `n/k` consoles with rotating "
        "primary; console sites cycle through group 4's delays, console links 3(0.5) s.",
        "",
        sweep_markdown(
            tables["sweep_team.csv"],
            [
                ("consoles", "consoles", 0),
                ("arms", "arms", 0),
                ("E_abs_mdeg", "|E|", 2),
                ("E_p_mdeg", "E_p", 1),
                ("fused", "fused", 0),
                ("late", "late", 0),
                ("rejected", "rejected", 0),
                ("messages", "messages", 0),
                ("wall_s", "wall [s]", 1),
                ("wall_per_virtual_s", "wall / virtual s", 3),
            ],
        ),
        "",
        beyond.get("team", ""),
        "",
        "![sweep_team](sweep_team.png)",
        "",
        "### Routing shared intent at R > 1",
        "",
        'Shared intent over the direct console links (`share_route = "direct"`) or through '
        f'the node (`"node"`), with the node near ({NODE_SPOKES_S["near"]:g} s spokes) or '
        f'far ({NODE_SPOKES_S["far"]:g} s). The runner treats `"fastest"` as direct, so the '
        "*fastest* policy is chosen here per scenario from the delay matrix: the route whose "
        "mean configured delay over console pairs is smaller (`fastest` column).",
        "",
        sweep_markdown(
            tables["sweep_route.csv"],
            [
                ("R_set", "R set", 2),
                ("node", "node", 0),
                ("route", "route", 0),
                ("fastest", "fastest", 0),
                ("E_abs_mdeg", "|E|", 2),
                ("E_p_mdeg", "E_p", 1),
                ("t_p_s", "t_p [s]", 2),
                ("late", "late", 0),
            ],
        ),
        "",
        beyond.get("route", ""),
        "",
        "![sweep_route](sweep_route.png)",
        "",
        "## Files",
        "",
        "`table1.csv`, `table2.csv` (paper beside ours, exact values), `sweep_*.csv`, "
        "`runs/<run>/metrics.json|csv` (each run's `compute_metrics`), the PNG figures.",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(md), encoding="utf-8")
    return path, figs

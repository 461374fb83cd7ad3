"""The reproduction report: the paper's seven groups beside the paper, and sweeps beyond it.

Theory of operation
-------------------
:func:`build_jobs` turns a :class:`ReportConfig` into one
:class:`~mmteleop.scenarios.report.jobs.RunJob` per run: the seven paper scenarios
(``scenarios/paper/group1..7.toml``, shortened with ``Scenario.with_duration`` if asked) and the
points of the three sweeps of
:mod:`mmteleop.scenarios.report.sweeps`. :func:`run_report` hands all of them to one executor
(:mod:`mmteleop.scenarios.report.executors`) so the runs share the cores, then writes, under the
output folder:

- ``report.md``: tables, findings (:mod:`mmteleop.scenarios.report.findings`) and figures;
- ``table1.csv``, ``table2.csv``: per console, the paper's value beside ours;
- ``table_budget.csv``: per console of the paper runs, the consistency oracle's tick
  counts and the error budget (:mod:`mmteleop.scenarios.scoring.budget`);
- ``table_rule.csv``: groups 1-5 under the paper's threshold rule (Eq. 21 alone)
  beside ours (the margin rule, :mod:`mmteleop.console.rules.threshold`);
- ``table_plants.csv``: every paper group with its arm on the Pinocchio plant and in
  MuJoCo, each console's error and model-mismatch term side by side
  (:mod:`mmteleop.scenarios.report.report_plants`);
- ``sweep_ratio.csv``, ``sweep_team.csv``, ``sweep_route.csv``;
- ``runs/<label>/metrics.json|csv`` (and ``audit.json`` for audited runs);
- ``fig5_delays.png`` ... ``fig9_group7_errors.png`` and the sweep figures;
- with ``real_links``: ``table_real_links.csv``, ``fig_real_links_outages.png`` and the
  section "Real links" at the end of ``report.md``
  (:mod:`mmteleop.scenarios.report.report_real_links`).

Every number of ours is read from the run's :class:`~mmteleop.scenarios.scoring.metrics.RunMetrics`
(or the arrival error of :class:`~mmteleop.scenarios.report.jobs.ArrivalMetrics`); CSV cells hold
the exact float (``repr``), the Markdown rounds it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mmteleop.method import ThresholdRule
from mmteleop.scenarios.report.executors import JobExecutor, SerialExecutor
from mmteleop.scenarios.report.findings import Finding
from mmteleop.scenarios.report.jobs import RunJob, RunOutcome, run_job
from mmteleop.scenarios.report.paper_tables import PAPER_GROUPS
from mmteleop.scenarios.report.report_config import ReportConfig
from mmteleop.scenarios.report.report_plants import plant_jobs, plant_rows
from mmteleop.scenarios.report.report_tables import (
    Row,
    all_sharing_label,
    budget_rows,
    max_of,
    paper_label,
    paper_table_rows,
    rule_label,
    rule_rows,
    sweep_rows,
    write_csv,
)
from mmteleop.scenarios.report.sweeps import SweepPoint, ratio_sweep, route_sweep, team_sweep
from mmteleop.scenarios.schema.config import (
    Scenario,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)
from mmteleop.scenarios.scoring.audit_io import write_audit
from mmteleop.scenarios.scoring.metrics_io import write_metrics

__all__ = ["FIGURE_FILES", "TABLE_FILES", "ReportResult", "build_jobs", "run_report", "variant"]

TABLE_FILES = (
    "table1.csv",
    "table2.csv",
    "table_budget.csv",
    "table_rule.csv",
    "table_plants.csv",
    "sweep_ratio.csv",
    "sweep_team.csv",
    "sweep_route.csv",
)
FIGURE_FILES = (
    "fig5_delays.png",
    "fig6_joints.png",
    "fig7_group5_errors.png",
    "fig8_group6_errors.png",
    "fig9_group7_errors.png",
    "sweep_ratio.png",
    "sweep_team.png",
    "sweep_route.png",
)
FIGURE_GROUPS = (5, 6, 7)
"""Groups whose time series are kept for figures."""
RULE_GROUPS = (1, 2, 3, 4, 5)
"""Groups also run under the paper's threshold rule (Eq. 21 alone)."""
TYPE2_GROUPS = (6, 7)
"""Groups with a non-sharing console; each also runs with every console sharing (same
seed, delays and operators): the reference of findings 3 and 4."""

Progress = Callable[[int, int, str], None]
"""Told (runs done, runs in all, label of the one that finished) after every run."""


@dataclass(frozen=True)
class ReportResult:
    """A written report.

    Attributes:
        out_dir: The output folder.
        report_path: ``report.md``.
        outcomes: Every run's outcome by job label.
        wall_s: Wall time of the whole report [s].
        files: Every file written.
    """

    out_dir: Path
    report_path: Path
    outcomes: Mapping[str, RunOutcome]
    wall_s: float
    files: tuple[Path, ...] = field(default=())
    tables: Mapping[str, Sequence[Row]] = field(default_factory=dict)
    findings: tuple[Finding, ...] = field(default=())

    def summary_rows(self) -> list[Row]:
        """Per console of the paper runs: its mean and worst period error, peak and late
        commands beside the paper's mean (the CLI's summary)."""
        rows = []
        for name in ("table1.csv", "table2.csv"):
            for r in self.tables.get(name, ()):
                ema = [r.get(f"E_ma{i}_abs_mdeg") for i in (1, 2, 3)]
                rows.append(
                    {
                        "group": r["group"],
                        "console": r["console"],
                        "shares": r["uses_method"],
                        "R": r["R"],
                        "E_abs_mdeg": r["E_abs_mdeg"],
                        "E_ma_max_mdeg": max_of(ema),
                        "E_p_mdeg": r["E_p_mdeg"],
                        "late": r["late"],
                        "E_paper_mdeg": r["E_paper"],
                    }
                )
        return rows


def variant(
    sc: Scenario, *, threshold: ThresholdRule | None = None, all_sharing: bool = False
) -> Scenario:
    """The same scenario (seed, delays, operators) with another threshold rule, or with
    every console using the method."""
    data = sc.model_dump(mode="json")
    if threshold is not None:
        data["method"]["threshold"] = threshold
    if all_sharing:
        for c in data["consoles"]:
            c["uses_method"] = True
    return parse_scenario(data, f"{sc.name} (variant)")


def build_jobs(config: ReportConfig) -> tuple[list[RunJob], list[SweepPoint]]:
    """The paper runs and the sweep points of ``config`` (jobs in report order)."""
    jobs = []
    paper: dict[int, Scenario] = {}
    for g in PAPER_GROUPS:
        sc = load_scenario(resolve_scenario(paper_label(g)))
        if config.paper_duration_s is not None:
            sc = sc.with_duration(config.paper_duration_s)
        paper[g] = sc
        jobs.append(
            RunJob(paper_label(g), sc, figures=g in FIGURE_GROUPS, params={"group": g}, audit=True)
        )
        if g in RULE_GROUPS:
            rule: dict[str, float | int | str] = {"variant_of": g, "variant": "paper-rule"}
            jobs.append(
                RunJob(rule_label(g), variant(sc, threshold=ThresholdRule.PAPER), params=rule)
            )
        if g in TYPE2_GROUPS:
            ref: dict[str, float | int | str] = {"variant_of": g, "variant": "all-sharing"}
            jobs.append(RunJob(all_sharing_label(g), variant(sc, all_sharing=True), params=ref))
    if config.plants:
        jobs += plant_jobs(paper)
    d = config.sweep_duration_s
    points = [
        *ratio_sweep(config.ratios, duration_s=d),
        *team_sweep(config.team_sizes, duration_s=d),
        *route_sweep(config.route_ratios, duration_s=d),
    ]
    jobs += [RunJob(p.label, p.scenario(), params=p.params) for p in points]
    return jobs, points


def _cost(job: RunJob) -> float:
    sc = job.scenario
    return len(sc.consoles) * sc.duration_s


def _run_all(
    jobs: Sequence[RunJob], executor: JobExecutor, progress: Progress | None = None
) -> dict[str, RunOutcome]:
    # Longest first, so the pool is not left waiting on one big run at the end.
    order = sorted(jobs, key=_cost, reverse=True)
    done = [0]

    def on_done(i: int) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], len(order), order[i].label)

    return {o.label: o for o in executor.map(run_job, order, on_done)}


def run_report(
    config: ReportConfig,
    out_dir: str | Path,
    executor: JobExecutor | None = None,
    progress: Progress | None = None,
) -> ReportResult:
    """Run everything in ``config`` on ``executor`` (default: serial) and write the report;
    ``progress`` hears of every finished run."""
    # figures import matplotlib: only when used
    from mmteleop.scenarios.report.report_md import report_findings, write_report

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ex = executor if executor is not None else SerialExecutor()
    jobs, points = build_jobs(config)
    plants = {int(j.params["plant_of"]): j.scenario for j in jobs if "plant_of" in j.params}
    outcomes = _run_all(jobs, ex, progress)
    files: list[Path] = []
    for label, o in outcomes.items():
        folder = out / "runs" / label.replace("/", "_")
        files += write_metrics(o.metrics, folder)
        if o.audit is not None:
            files.append(write_audit(o.audit, folder))
    tables = {
        "table1.csv": paper_table_rows(outcomes, (1, 2, 3, 4, 5)),
        "table2.csv": paper_table_rows(outcomes, (6, 7)),
        "table_budget.csv": budget_rows(outcomes, PAPER_GROUPS),
        "table_rule.csv": rule_rows(outcomes, RULE_GROUPS),
        "table_plants.csv": plant_rows(outcomes, plants),
        "sweep_ratio.csv": sweep_rows(outcomes, points, "ratio"),
        "sweep_team.csv": sweep_rows(outcomes, points, "team"),
        "sweep_route.csv": sweep_rows(outcomes, points, "route"),
    }
    files += [write_csv(rows, out / name) for name, rows in tables.items()]
    run_wall = time.perf_counter() - t0
    report_path, figs = write_report(
        out, config, outcomes, tables, executor=ex.name, wall_s=run_wall
    )
    files += [*figs, report_path]
    if config.real_links:
        from mmteleop.scenarios.report.report_real_links import write_real_links

        md, extra = write_real_links(
            None,
            out,
            duration_s=config.real_links_duration_s,
            losses=config.real_links_losses,
            duplicates=config.real_links_duplicates,
            executor=ex,
        )
        report_path.write_text(report_path.read_text().rstrip("\n") + "\n\n" + md)
        files += extra
    finds = tuple(report_findings(outcomes, tables["sweep_ratio.csv"]))
    wall = time.perf_counter() - t0
    return ReportResult(out, report_path, outcomes, wall, tuple(files), tables, finds)

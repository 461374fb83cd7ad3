"""The reproduction report: the paper's seven groups beside the paper, and sweeps beyond it.

Theory of operation
-------------------
:func:`build_jobs` turns a :class:`ReportConfig` into one :class:`~scenarios.jobs.RunJob`
per run: the seven paper scenarios (``scenarios/paper/group1..7.toml``, shortened
with ``Scenario.with_duration`` if asked) and the points of the three sweeps of
:mod:`scenarios.sweeps`. :func:`run_report` hands all of them to one executor
(:mod:`scenarios.executors`) so the runs share the cores, then writes, under the
output folder:

- ``report.md``: tables, findings (:mod:`scenarios.findings`) and figures;
- ``table1.csv``, ``table2.csv``: per console, the paper's value beside ours;
- ``table_budget.csv``: per console of the paper runs, the consistency oracle's tick
  counts and the error budget (:mod:`scenarios.budget`);
- ``table_rule.csv``: groups 1-5 under the paper's threshold rule (Eq. 21 alone)
  beside ours (the margin rule, :mod:`console.threshold`);
- ``sweep_ratio.csv``, ``sweep_team.csv``, ``sweep_route.csv``;
- ``runs/<label>/metrics.json|csv`` (and ``audit.json`` for audited runs);
- ``fig5_delays.png`` ... ``fig9_group7_errors.png`` and the sweep figures.

Every number of ours is read from the run's :class:`~scenarios.metrics.RunMetrics`
(or the arrival error of :class:`~scenarios.jobs.ArrivalMetrics`); CSV cells hold
the exact float (``repr``), the Markdown rounds it.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mmteleop.errors import ConfigError
from scenarios.audit_io import write_audit
from scenarios.budget import Cause
from scenarios.config import Scenario, load_scenario, parse_scenario, resolve_scenario
from scenarios.executors import Executor, SerialExecutor
from scenarios.jobs import RunJob, RunOutcome, run_job
from scenarios.metrics_io import write_metrics
from scenarios.paper_tables import PAPER_GROUPS, PaperRow, paper_row
from scenarios.sweeps import SweepPoint, fastest_route, ratio_sweep, route_sweep, team_sweep

__all__ = [
    "FIGURE_FILES",
    "TABLE_FILES",
    "ReportConfig",
    "ReportResult",
    "all_sharing_label",
    "budget_rows",
    "build_jobs",
    "paper_table_rows",
    "rule_label",
    "rule_rows",
    "run_report",
    "sweep_rows",
    "variant",
]

TABLE_FILES = (
    "table1.csv",
    "table2.csv",
    "table_budget.csv",
    "table_rule.csv",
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

Row = dict[str, Any]
Progress = Callable[[int, int, str], None]
"""Told (runs done, runs in all, label of the one that finished) after every run."""


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs.

    Attributes:
        paper_duration_s: Length of the paper runs [s]; ``None``: the files' 700 s.
        sweep_duration_s: Length of every sweep run [s].
        ratios: Delay ratios of the ratio sweep.
        team_sizes: ``(consoles, arms)`` of the team sweep.
        route_ratios: Delay ratios (> 1) of the routing sweep.
        mode: ``"full"``, ``"quick"`` or ``"custom"`` (printed in the report).
    """

    paper_duration_s: float | None = None
    sweep_duration_s: float = 300.0
    ratios: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    team_sizes: tuple[tuple[int, int], ...] = ((3, 1), (6, 1), (6, 2), (12, 2), (12, 4), (24, 4))
    route_ratios: tuple[float, ...] = (1.25, 2.0)
    mode: str = "full"

    def __post_init__(self) -> None:
        for name in ("paper_duration_s", "sweep_duration_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")

    @classmethod
    def full(cls) -> ReportConfig:
        """The paper's 700 s runs and 300 s sweeps (about 15 min on 2 cores)."""
        return cls()

    @classmethod
    def quick(cls) -> ReportConfig:
        """120 s paper runs and sweeps with few points (a couple of minutes on 2 cores)."""
        return cls(
            paper_duration_s=120.0,
            sweep_duration_s=120.0,
            ratios=(0.0, 1.0, 2.0),
            team_sizes=((3, 1), (6, 2), (12, 3)),
            route_ratios=(1.5,),
            mode="quick",
        )

    def with_durations(
        self, paper_s: float | None = None, sweep_s: float | None = None
    ) -> ReportConfig:
        """A copy with the durations that are given replaced."""
        return replace(
            self,
            paper_duration_s=self.paper_duration_s if paper_s is None else paper_s,
            sweep_duration_s=self.sweep_duration_s if sweep_s is None else sweep_s,
        )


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
                        "E_ma_max_mdeg": _max(ema),
                        "E_p_mdeg": r["E_p_mdeg"],
                        "late": r["late"],
                        "E_paper_mdeg": r["E_paper"],
                    }
                )
        return rows


def _paper_label(group: int) -> str:
    return f"paper/group{group}"


def variant(sc: Scenario, *, threshold: str | None = None, all_sharing: bool = False) -> Scenario:
    """The same scenario (seed, delays, operators) with another threshold rule, or with
    every console using the method."""
    data = sc.model_dump(mode="json")
    if threshold is not None:
        data["method"]["threshold"] = threshold
    if all_sharing:
        for c in data["consoles"]:
            c["uses_method"] = True
    return parse_scenario(data, f"{sc.name} (variant)")


def rule_label(group: int) -> str:
    """Label of group ``group`` run under the paper's threshold rule."""
    return f"paper-rule/group{group}"


def all_sharing_label(group: int) -> str:
    """Label of group ``group`` run with every console sharing."""
    return f"all-sharing/group{group}"


def build_jobs(config: ReportConfig) -> tuple[list[RunJob], list[SweepPoint]]:
    """The paper runs and the sweep points of ``config`` (jobs in report order)."""
    jobs = []
    for g in PAPER_GROUPS:
        sc = load_scenario(resolve_scenario(_paper_label(g)))
        if config.paper_duration_s is not None:
            sc = sc.with_duration(config.paper_duration_s)
        jobs.append(
            RunJob(_paper_label(g), sc, figures=g in FIGURE_GROUPS, params={"group": g}, audit=True)
        )
        if g in RULE_GROUPS:
            rule: dict[str, float | int | str] = {"variant_of": g, "variant": "paper-rule"}
            jobs.append(RunJob(rule_label(g), variant(sc, threshold="paper"), params=rule))
        if g in TYPE2_GROUPS:
            ref: dict[str, float | int | str] = {"variant_of": g, "variant": "all-sharing"}
            jobs.append(RunJob(all_sharing_label(g), variant(sc, all_sharing=True), params=ref))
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
    jobs: Sequence[RunJob], executor: Executor, progress: Progress | None = None
) -> dict[str, RunOutcome]:
    # Longest first, so the pool is not left waiting on one big run at the end.
    order = sorted(jobs, key=_cost, reverse=True)
    done = [0]

    def on_done(i: int) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], len(order), order[i].label)

    return {o.label: o for o in executor.map(run_job, order, on_done)}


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
        out = outcomes.get(_paper_label(g))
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
        out = outcomes.get(_paper_label(g))
        if out is None or out.audit is None:
            continue
        for c in out.audit.consoles:
            row: Row = {"group": g, "console": c.console, "E_abs_mdeg": c.e_abs_mdeg}
            for r in c.budget:
                key = r.cause.name.lower()
                row[f"{key}_mdeg"] = r.contribution_mdeg
                row[f"{key}_share"] = r.share
            row["model_peak_mdeg"] = c.budget[list(Cause).index(Cause.MODEL)].peak_mdeg
            for fate in ("match", "mismatch", "stale", "refused", "lost", "unknown", "guessed"):
                row[f"ticks_{fate}"] = int(c.fates.get(fate, 0))
            row["ghost_known_share"] = c.basis.get("known", 0.0)
            rows.append(row)
    return rows


def rule_rows(outcomes: Mapping[str, RunOutcome], groups: Sequence[int]) -> list[Row]:
    """Per console of ``groups``: the paper's threshold rule beside ours (the margin rule)."""
    rows: list[Row] = []
    for g in groups:
        ours, paper = outcomes.get(_paper_label(g)), outcomes.get(rule_label(g))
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
                    "E_ma_max_paper_rule_mdeg": _max(list(pm.e_ma_abs_mdeg)),
                    "E_ma_max_margin_rule_mdeg": _max(list(cm.e_ma_abs_mdeg)),
                    "E_p_paper_rule_mdeg": pm.e_p_mdeg,
                    "E_p_margin_rule_mdeg": cm.e_p_mdeg,
                }
            )
    return rows


def _mean(vals: Sequence[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return sum(xs) / len(xs) if xs else None


def _max(vals: Sequence[float | None]) -> float | None:
    xs = [v for v in vals if v is not None]
    return max(xs) if xs else None


def _summary(out: RunOutcome) -> Row:
    cms = out.metrics.consoles
    n = len(cms)
    return {
        "R": _mean([c.r for c in cms]),
        "E_signed_mdeg": _mean([c.e_signed_mdeg for c in cms]),
        "E_abs_mdeg": _mean([c.e_abs_mdeg for c in cms]),
        "E_p_mdeg": _max([c.e_p_mdeg for c in cms]),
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


def run_report(
    config: ReportConfig,
    out_dir: str | Path,
    executor: Executor | None = None,
    progress: Progress | None = None,
) -> ReportResult:
    """Run everything in ``config`` on ``executor`` (default: serial) and write the report;
    ``progress`` hears of every finished run."""
    from scenarios.report_md import write_report  # figures import matplotlib: only when used

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ex = executor if executor is not None else SerialExecutor()
    jobs, points = build_jobs(config)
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
    return ReportResult(out, report_path, outcomes, time.perf_counter() - t0, tuple(files), tables)

"""The reproduction report: files, numbers traced to compute_metrics, executors, findings."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mmteleop.cli.main import app
from mmteleop.errors import ConfigError
from mmteleop.estimators import EstimatorPolicy
from mmteleop.method import ShareRoute, ThresholdRule
from mmteleop.scenarios.report.executors import (
    LocalPoolExecutor,
    RayExecutor,
    SerialExecutor,
    make_executor,
    ray_available,
)
from mmteleop.scenarios.report.findings import FLAT_LEVEL_MDEG, check_flat, rank_correlation
from mmteleop.scenarios.report.jobs import RunJob, RunOutcome, arrival_metrics, run_job
from mmteleop.scenarios.report.paper_tables import PAPER_ROWS, paper_row
from mmteleop.scenarios.report.report import FIGURE_FILES, TABLE_FILES
from mmteleop.scenarios.report.report_config import ReportConfig
from mmteleop.scenarios.report.report_md_tables import md_cell
from mmteleop.scenarios.report.sweeps import fastest_route, ratio_sweep, route_sweep, team_sweep
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun

PAPER_S = 24.0  # shortened paper runs [s]
SWEEP_S = 16.0  # shortened sweep runs [s]


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One shortened ``mmteleop report --quick`` on the local pool, shared by the tests."""
    out = tmp_path_factory.mktemp("report")
    result = CliRunner().invoke(
        app,
        ["report", "--quick", "--out", str(out), "--duration", str(PAPER_S),
         "--sweep-duration", str(SWEEP_S), "--workers", "2", "--no-real-links"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    (out / "cli_output.txt").write_text(result.output)
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _read_metrics(run_dir: Path) -> RunMetrics:
    """The metrics.json a run directory of the report holds."""
    return RunMetrics.from_json_dict(json.loads((run_dir / "metrics.json").read_text("utf-8")))


def _num(cell: str) -> float | None:
    return None if cell == "" else float(cell)


def test_report_writes_every_table_and_figure(report_dir: Path) -> None:
    """report.md, every CSV and every PNG exist, and report.md embeds the figures."""
    md = (report_dir / "report.md").read_text(encoding="utf-8")
    for name in TABLE_FILES:
        assert _rows(report_dir / name), name
    for name in FIGURE_FILES:
        assert (report_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"]({name})" in md, name
    assert len(_rows(report_dir / "table1.csv")) == 15
    assert len(_rows(report_dir / "table2.csv")) == 6
    assert len(_rows(report_dir / "table_rule.csv")) == 15
    for heading in ("## Table 1", "## Table 2", "## Findings", "## Beyond the paper"):
        assert heading in md


def test_report_tables_equal_compute_metrics_of_the_same_run(report_dir: Path) -> None:
    """Group 5's rows (CSV exact, Markdown rounded) equal compute_metrics of a fresh run."""
    sc = load_scenario(resolve_scenario("paper/group5")).with_duration(PAPER_S)
    run = VirtualRun(sc)
    metrics = compute_metrics(run.run().freeze())
    rows = [r for r in _rows(report_dir / "table1.csv") if r["group"] == "5"]
    md = (report_dir / "report.md").read_text(encoding="utf-8")
    assert [r["console"] for r in rows] == [cm.console for cm in metrics.consoles]
    for row, cm in zip(rows, metrics.consoles, strict=True):
        assert _num(row["R"]) == cm.r
        assert _num(row["E_signed_mdeg"]) == cm.e_signed_mdeg
        assert _num(row["E_abs_mdeg"]) == cm.e_abs_mdeg
        for i in range(3):
            assert _num(row[f"E_ma{i + 1}_signed_mdeg"]) == cm.e_ma_signed_mdeg[i]
            assert _num(row[f"E_ma{i + 1}_abs_mdeg"]) == cm.e_ma_abs_mdeg[i]
        assert _num(row["E_p_mdeg"]) == cm.e_p_mdeg
        assert _num(row["t_p_s"]) == cm.t_p_s
        assert _num(row["naive_E_abs_mdeg"]) == cm.naive_e_abs_mdeg
        assert _num(row["noshare_E_abs_mdeg"]) == cm.noshare_e_abs_mdeg
        assert int(row["late"]) == cm.late and int(row["fused"]) == cm.fused
        arr = arrival_metrics(run.arrival_err[cm.console])
        assert _num(row["E_arr_abs_mdeg"]) == arr.e_abs_mdeg
        p = paper_row(5, cm.console)
        cell = f"{md_cell(p.e_mdeg)} / {md_cell(cm.e_signed_mdeg)}"
        assert re.search(rf"\| 5 \| {cm.console} \|[^\n]*\| {re.escape(cell)} \|", md)
    assert _read_metrics(report_dir / "runs" / "paper_group5") == metrics


def test_sweep_rows_equal_compute_metrics(report_dir: Path) -> None:
    """A team-sweep row's means are the means of compute_metrics over its consoles."""
    point = team_sweep([(3, 1)], duration_s=SWEEP_S)[0]
    metrics = compute_metrics(VirtualRun(point.scenario()).run().freeze())
    (row,) = [r for r in _rows(report_dir / "sweep_team.csv") if r["label"] == point.label]
    e_abs = [cm.e_abs_mdeg for cm in metrics.consoles if cm.e_abs_mdeg is not None]
    assert _num(row["E_abs_mdeg"]) == pytest.approx(sum(e_abs) / len(e_abs), rel=1e-12)
    assert int(row["fused"]) == sum(cm.fused for cm in metrics.consoles)
    assert int(row["late"]) == sum(cm.late for cm in metrics.consoles)


def test_report_findings_have_a_verdict_each(report_dir: Path) -> None:
    """The findings section gives one computed verdict per paper finding."""
    md = (report_dir / "report.md").read_text(encoding="utf-8")
    section = md.split("## Findings", 1)[1].split("## Figures", 1)[0]
    verdicts = re.findall(r"— \*(holds|partly holds|does not hold|not enough data)\*", section)
    assert len(verdicts) == 4


def _jobs() -> list[RunJob]:
    g5 = load_scenario(resolve_scenario("paper/group5")).with_duration(12.0)
    point = ratio_sweep([1.5], duration_s=12.0)[0]
    return [RunJob("g5", g5), RunJob(point.label, point.scenario(), params=point.params)]


def _key(outcomes: list[RunOutcome]) -> list[tuple[str, RunMetrics, object]]:
    return [(o.label, o.metrics, dict(o.arrival)) for o in outcomes]


@pytest.fixture(scope="module")
def serial_outcomes() -> list[RunOutcome]:
    """The reference: the jobs run serially in this process."""
    return SerialExecutor().map(run_job, _jobs())


def test_local_pool_gives_the_serial_results(serial_outcomes: list[RunOutcome]) -> None:
    """For fixed seeds the process pool reproduces the serial results exactly."""
    assert _key(LocalPoolExecutor(2).map(run_job, _jobs())) == _key(serial_outcomes)


@pytest.mark.skipif(not ray_available(), reason="Ray not installed (pip install 'mmteleop[ray]')")
def test_ray_gives_the_serial_results(serial_outcomes: list[RunOutcome]) -> None:
    """A local Ray instance (Ray >= 2.10 has no local_mode) reproduces the serial results."""
    assert _key(RayExecutor(num_cpus=2).map(run_job, _jobs())) == _key(serial_outcomes)


def test_make_executor_rejects_unknown_names_and_bad_workers() -> None:
    """Unknown executors list the valid ones; a pool needs at least one worker."""
    with pytest.raises(ConfigError, match="executors: local, serial, ray"):
        make_executor("dask")
    with pytest.raises(ConfigError, match="workers must be >= 1"):
        make_executor("local", 0)


def test_ratio_sweep_sets_tau_c_from_r() -> None:
    """Every console link of a ratio point is R times the loop delay."""
    (point,) = ratio_sweep([1.5], duration_s=30.0)[:1]
    pairs = point.table["links"]["pairs"]
    assert pairs["c1<->c2"]["base_s"] == pytest.approx(1.5 * 17.0)
    assert point.scenario().method.estimator is EstimatorPolicy.RUNNING_MAX


def test_fastest_route_follows_the_delay_matrix() -> None:
    """A near node (3 s spokes) beats 25 s console links; a far one (15 s) does not."""
    by = {(p.params["node"], p.params["route"]): p for p in route_sweep([1.5], duration_s=30.0)}
    assert fastest_route(by[("near", ShareRoute.DIRECT)].table) is ShareRoute.NODE
    assert fastest_route(by[("far", ShareRoute.DIRECT)].table) is ShareRoute.DIRECT


def test_team_sweep_rejects_more_arms_than_consoles() -> None:
    """A team needs at least one console per arm."""
    with pytest.raises(ConfigError, match="1 <= arms <= consoles"):
        team_sweep([(2, 3)], duration_s=30.0)


def test_team_sweep_splits_consoles_over_arms() -> None:
    """12 consoles on 3 arms: three MM/SS groups of four, each with its own primary."""
    sc = team_sweep([(12, 3)], duration_s=30.0)[0].scenario()
    needs = sc.subtasks[0].needs
    assert sorted({objs[0] for objs in needs.values()}) == ["g1", "g2", "g3"]
    assert len(set(sc.subtasks[0].primaries.values())) == 3


def test_paper_tables_hold_three_consoles_per_group() -> None:
    """Every group 1-7 has rows c1-c3; ratios parse from the printed text."""
    for g in range(1, 8):
        assert [paper_row(g, c).console for c in ("c1", "c2", "c3")] == ["c1", "c2", "c3"]
    assert paper_row(5, "c3").r == pytest.approx(10 / 9)
    assert [r.console for r in PAPER_ROWS if not r.uses_method] == ["c3", "c2"]
    with pytest.raises(ConfigError, match="no row for group 8"):
        paper_row(8, "c1")


def test_flat_verdict_follows_the_numbers(serial_outcomes: list[RunOutcome]) -> None:
    """check_flat says 'holds' below the flat level and 'does not hold' above it."""
    base = serial_outcomes[0].metrics

    def with_level(v: float) -> RunMetrics:
        cms = tuple(dataclasses.replace(c, e_ma_abs_mdeg=(v, v, v)) for c in base.consoles)
        return dataclasses.replace(base, consoles=cms)

    assert check_flat({1: with_level(FLAT_LEVEL_MDEG / 2)}, groups=(1,)).verdict == "holds"
    assert check_flat({1: with_level(FLAT_LEVEL_MDEG * 2)}, groups=(1,)).verdict == "does not hold"


def test_rank_correlation() -> None:
    """Spearman: monotone up is +1, down is -1, constant or too short is None."""
    assert rank_correlation([0.5, 0.8, 1.1], [5.0, 6.0, 10.0]) == pytest.approx(1.0)
    assert rank_correlation([0.5, 0.8, 1.1], [3.0, 2.0, 1.0]) == pytest.approx(-1.0)
    assert rank_correlation([1.0], [2.0]) is None
    assert rank_correlation([1.0, 1.0], [2.0, 3.0]) is None


def test_report_config_rejects_bad_durations() -> None:
    """Durations must be finite and positive."""
    with pytest.raises(ConfigError, match="sweep_duration_s must be a finite number > 0"):
        ReportConfig(sweep_duration_s=math.inf)


def test_budget_table_is_the_runs_audit(report_dir: Path) -> None:
    """Every console of the paper runs has a budget row, equal to its run's audit.json;
    the causes add up to its mean |E|."""
    from mmteleop.scenarios.scoring.audit_io import load_audit

    rows = _rows(report_dir / "table_budget.csv")
    assert len(rows) == 21
    audit = load_audit(report_dir / "runs" / "paper_group7")
    for c in audit.consoles:
        (row,) = [r for r in rows if r["group"] == "7" and r["console"] == c.console]
        assert _num(row["E_abs_mdeg"]) == c.e_abs_mdeg
        parts = [_num(row[f"{k}_mdeg"]) or 0.0 for k in ("model", "unknown", "refused",
                                                         "stale", "switch", "bug")]  # fmt: skip
        assert sum(parts) == pytest.approx(c.e_abs_mdeg or 0.0, rel=1e-9)
        assert int(row["ticks_mismatch"]) == c.mismatches == 0
    md = (report_dir / "report.md").read_text(encoding="utf-8")
    assert "## Error budget" in md and "## Threshold rule" in md


def test_rule_table_compares_both_rules_on_the_same_scenario(report_dir: Path) -> None:
    """Groups 1-5 run under the paper's rule too; the table holds both, per console."""
    rows = _rows(report_dir / "table_rule.csv")
    assert sorted({r["group"] for r in rows}) == ["1", "2", "3", "4", "5"]
    paper = _read_metrics(report_dir / "runs" / "paper-rule_group2")
    for r in [r for r in rows if r["group"] == "2"]:
        assert int(r["late_paper_rule"]) == paper.console(r["console"]).late


def test_variants_change_only_what_they_say() -> None:
    """The reference runs of findings 3-4 and the paper-rule runs keep seed and delays."""
    from mmteleop.scenarios.report.report import variant

    sc = load_scenario(resolve_scenario("paper/group6"))
    shared = variant(sc, all_sharing=True)
    assert all(c.uses_method for c in shared.consoles) and not sc.consoles[2].uses_method
    assert shared.seed == sc.seed and shared.link_config() == sc.link_config()
    assert variant(sc, threshold=ThresholdRule.PAPER).method.threshold is ThresholdRule.PAPER


def test_disturbance_is_judged_against_the_all_sharing_run(
    serial_outcomes: list[RunOutcome],
) -> None:
    """A Type-2 run equal to its all-sharing reference disturbs nobody (finding 3 does
    not hold, finding 4 holds); ten times its error everywhere disturbs everyone."""
    from mmteleop.scenarios.report.findings import check_nonsharing_disturbs, check_sharing_spares
    from mmteleop.scenarios.schema.trace_frozen import Period

    base = serial_outcomes[0].metrics
    periods = (Period(0.0, 1.0, "c1"), Period(1.0, 2.0, "c2"), Period(2.0, 3.0, "c3"))

    def scaled(v: float) -> RunMetrics:
        cms = tuple(dataclasses.replace(c, e_ma_abs_mdeg=(v, v, v)) for c in base.consoles)
        return dataclasses.replace(base, consoles=cms, periods=periods)

    ref, same, worse = scaled(5.0), scaled(5.0), scaled(50.0)
    assert check_nonsharing_disturbs({6: same}, {6: "c3"}, {6: ref}).verdict == "does not hold"
    assert check_sharing_spares({6: same}, {6: "c3"}, {6: ref}).verdict == "holds"
    assert check_nonsharing_disturbs({6: worse}, {6: "c3"}, {6: ref}).verdict == "holds"
    assert check_sharing_spares({6: worse}, {6: "c3"}, {6: ref}).verdict == "does not hold"


def test_report_prints_a_summary_that_fits_80_columns(report_dir: Path) -> None:
    """The CLI ends with one row per console of the paper runs, in 80 columns."""
    text = (report_dir / "cli_output.txt").read_text()
    assert "the paper's groups: our errors" in text
    lines = text.splitlines()
    rows = [ln for ln in lines if re.match(r"\s+[1-7]\s+c[123]", ln)]
    assert len(rows) == 21
    assert max(len(ln) for ln in lines) <= 80


def test_summary_rows_as_json_and_csv() -> None:
    """--format json|csv prints the same summary rows for scripts."""
    import json

    from mmteleop.cli.output import OutputFormat
    from mmteleop.cli.runs import rows_text

    rows = [{"group": 1, "console": "c1", "E_abs_mdeg": 0.5}]
    assert json.loads(rows_text(rows, OutputFormat.json)) == rows
    assert rows_text(rows, OutputFormat.csv).splitlines() == [
        "group,console,E_abs_mdeg",
        "1,c1,0.5",
    ]


def test_no_build_up_at_all_counts_as_bounded(serial_outcomes: list[RunOutcome]) -> None:
    """Finding 2 with no excursion anywhere at R > 1: it holds, and says nothing built up;
    with an unsettled peak it does not."""
    from mmteleop.scenarios.report.findings import check_buildups

    base = serial_outcomes[0].metrics
    calm = dataclasses.replace(
        base,
        consoles=tuple(
            dataclasses.replace(c, n_peaks=0, n_peaks_unsettled=0, t_p_s=None)
            for c in base.consoles
        ),
    )
    quiet = [{"estimator": "running_max", "R_set": 1.5, "n_peaks": 0, "n_peaks_unsettled": 0}]
    f = check_buildups(calm, quiet)
    assert f.verdict == "holds" and f.evidence.startswith("No error build-up at all")
    loud = [{"estimator": "running_max", "R_set": 1.5, "n_peaks": 2, "n_peaks_unsettled": 1}]
    assert check_buildups(calm, loud).verdict != "holds"


@pytest.mark.parametrize(("flag", "plants"), [([], True), (["--no-mujoco"], False)])
def test_no_mujoco_leaves_out_the_plant_runs(
    flag: list[str], plants: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``report --no-mujoco`` runs no paper group on a MuJoCo arm (the default runs all
    seven beside the Pinocchio ones); everything else is the same."""
    import mmteleop.scenarios.report.report as report_module

    seen: list[ReportConfig] = []

    def capture(config: ReportConfig, *args: object, **kw: object) -> None:
        seen.append(config)
        raise SystemExit(0)  # nothing is run

    monkeypatch.setattr(report_module, "run_report", capture)
    res = CliRunner().invoke(app, ["report", "--quick", "--out", str(tmp_path), *flag])
    assert res.exit_code == 0, res.output
    (config,) = seen
    assert config.plants is plants
    jobs, _ = report_module.build_jobs(config)
    mujoco = [j.label for j in jobs if "plant_of" in j.params]
    assert len(mujoco) == (7 if plants else 0)
    others, _ = report_module.build_jobs(dataclasses.replace(config, plants=True))
    assert len(others) - len(jobs) == 7 - len(mujoco)

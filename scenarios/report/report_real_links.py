"""The report's section "Real links": a loss sweep and the error through 60 s outages.

docs/method.md, "Real links". On the default scenario and the paper's groups 1-5
(:data:`SCENARIOS`), each with its own operators, offsets and delays:

- the loss sweep: every loss of :data:`LOSSES` with every duplication of
  :data:`DUPLICATES` on every link (node's and console-to-console links included),
  without the mechanism (``copies = 1``) and with it (``copies = 3``), scored by
  :func:`mmteleop.scenarios.scoring.lossy.run_point` on the consoles with ``R <= 1`` on ideal links
  (:func:`mmteleop.scenarios.scoring.lossy.ideal_point`, fixed before loss is added): worst mean
  ``|E|``, worst period mean, ``E_p``, share of ticks run otherwise than commanded,
  share of time on known commands and its largest fall against ideal links, and
  messages and bytes per second against ideal links with ``copies = 1`` (today's
  protocol); a verdict per scenario against the real-link targets
  (:func:`target_misses`);
- the outages (group 4): one run per kind of 60 s outage (an auxiliary dark, the
  primary's uplink dark, a console's downlink dark), with the redundancy on; a figure
  of each console's ``|e|`` over time with the window shaded.

Every run goes through the report's executor. :func:`write_real_links` writes
``table_real_links.csv``, ``fig_real_links_outages.png`` and returns the Markdown of
the section.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from mmteleop.scenarios.report.executors import JobExecutor, SerialExecutor
from mmteleop.scenarios.schema.config import Scenario, load_scenario, resolve_scenario
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG
from mmteleop.scenarios.scoring.lossy import LossPoint, ideal_point, run_point, with_loss
from mmteleop.scenarios.virtual.runner import VirtualRun

__all__ = [
    "DUPLICATES",
    "LOSSES",
    "OUTAGES",
    "QUICK_DUPLICATES",
    "QUICK_LOSSES",
    "SCENARIOS",
    "SEED",
    "target_misses",
    "write_real_links",
]

SCENARIOS = ("default", *(f"paper/group{g}" for g in range(1, 6)))
"""The scenarios of the sweep: the real-link targets name the default and groups 1-5."""
LOSSES = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)
DUPLICATES = (0.01, 0.02)
QUICK_LOSSES = (0.05, 0.10)  # the 5 % target and the 10 % one
QUICK_DUPLICATES = (0.02,)
SEED = 11  # not the scenarios' own seeds: another draw of the same scenarios
COPIES = 3
T0, T1 = 15.0, 75.0  # [s] each outage (60 s inside the first window)
OUTAGE_SCENARIO = "paper/group4"
OUTAGES: dict[str, list[dict[str, Any]]] = {
    "auxiliary c3 dark (hold)": [{"party": "c3", "t0_s": T0, "t1_s": T1, "mode": "hold"}],
    "primary uplink c1->g1 dark (hold)": [
        {"link": "c1->g1", "t0_s": T0, "t1_s": T1, "mode": "hold"}
    ],
    "downlink of c1 dark (drop)": [
        {"link": f"{src}->c1", "t0_s": T0, "t1_s": T1} for src in ("S", "g1", "c2", "c3")
    ],
}
TOL = 1e-12


def target_misses(p: LossPoint, ideal: LossPoint) -> list[str]:
    """The real-link targets (docs/method.md, "Real links") that ``p`` misses
    (empty: all met; the 50 mdeg aim for ``E_p`` is not a target). Up to 5 % loss
    and 2 % duplicates: every period mean <= 10 mdeg, ``E_p`` <= 2.5 deg, <= 0.1 %
    of ticks off, every console's share on known commands within 2 points of
    ``ideal``, <= 2x messages/s and bytes/s. Up to 10 % loss: every period mean
    <= 50 mdeg. Beyond: none (20 % asks only for an honest status)."""
    out: list[str] = []
    if not p.consoles:
        return out  # nothing judged (a run too short for any console to be scored)
    if p.loss <= 0.05 + TOL and p.duplicate <= 0.02 + TOL:
        if not p.e_ma_worst_mdeg <= 10.0:
            out.append(f"worst period mean {p.e_ma_worst_mdeg:.1f} > 10 mdeg")
        if not p.e_p_mdeg <= 2500.0:
            out.append(f"E_p {p.e_p_mdeg:.0f} > 2500 mdeg")
        if not p.off_ticks <= 0.001:
            out.append(f"{100 * p.off_ticks:.3f} % of ticks off > 0.1 %")
        if not p.known_drop(ideal) <= 0.02:
            out.append(f"on known commands {100 * p.known_drop(ideal):.1f} points below ideal")
        if p.msgs_per_s > 2 * ideal.msgs_per_s or p.bytes_per_s > 2 * ideal.bytes_per_s:
            out.append("overhead > 2x")
    elif p.loss <= 0.10 + TOL and not p.e_ma_worst_mdeg <= 50.0:
        out.append(f"worst period mean {p.e_ma_worst_mdeg:.1f} > 50 mdeg at <= 10 % loss")
    return out


def _ideal_job(job: tuple[Scenario, float, int]) -> LossPoint:
    sc, duration_s, seed = job
    return ideal_point(sc, duration_s=duration_s, seed=seed)


def _point_job(job: tuple[Scenario, float, float, int, float, int, tuple[str, ...]]) -> LossPoint:
    sc, loss, dup, copies, duration_s, seed, judged = job
    return run_point(
        sc, loss, dup, copies=copies, duration_s=duration_s, seed=seed, consoles=judged
    )


def loss_sweep(
    scenarios: Sequence[Scenario],
    *,
    duration_s: float,
    seed: int,
    losses: Sequence[float] = LOSSES,
    duplicates: Sequence[float] = DUPLICATES,
    copies: int = COPIES,
    executor: JobExecutor | None = None,
) -> list[tuple[LossPoint, list[LossPoint]]]:
    """Per scenario, the ideal run (``copies = 1``) and every sweep point, without and
    with ``copies``, all on ``executor`` (default: serial)."""
    ex = executor if executor is not None else SerialExecutor()
    ideals = ex.map(_ideal_job, [(sc, duration_s, seed) for sc in scenarios])
    jobs = [
        (sc, lo, du, n, duration_s, seed, ideal.consoles)
        for sc, ideal in zip(scenarios, ideals, strict=True)
        for lo in losses
        for du in duplicates
        for n in (1, copies)
    ]
    points = ex.map(_point_job, jobs)
    per = len(points) // len(scenarios) if scenarios else 0
    return [(ideal, points[i * per : (i + 1) * per]) for i, ideal in enumerate(ideals)]


def _outage_job(job: tuple[Scenario, list[dict[str, Any]], float, int]) -> dict[str, Any]:
    """The time axis and each console's ``|e|`` [mdeg] through one outage."""
    sc, outage, duration_s, seed = job
    run = VirtualRun(
        with_loss(sc, 0.0, copies=COPIES, outages=outage), duration_s=duration_s, seed=seed
    )
    tr = run.run().freeze()
    return {
        "t_s": np.asarray(tr.t_s),
        "e": {c: np.abs(tr.console(c).err_abs_rad) * RAD_TO_MDEG for c in tr.consoles},
    }


def _figure(traces: dict[str, dict[str, Any]], path: Path) -> Path:
    fig = Figure(figsize=(10, 2.6 * len(traces)), layout="constrained")
    axes = fig.subplots(len(traces), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (label, tr) in zip(axes, traces.items(), strict=True):
        for c, e in tr["e"].items():
            ax.plot(tr["t_s"], e, lw=0.8, label=c)
        ax.axvspan(T0, T1, color="0.85", zorder=0)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel("|e| [mdeg]")
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s] (shaded: the 60 s outage)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def _md_row(p: LossPoint, ideal: LossPoint) -> str:
    return (
        f"| {p.scenario} | {p.loss:.0%} | {p.duplicate:.0%} | {p.copies} | "
        f"{p.e_abs_mdeg:.2f} | {p.e_ma_worst_mdeg:.2f} | {p.e_p_mdeg:.1f} | "
        f"{100 * p.off_ticks:.3f} | {100 * p.known:.1f} | {100 * p.known_drop(ideal):.1f} | "
        f"{_ratio(p.msgs_per_s, ideal.msgs_per_s):.2f}x | "
        f"{_ratio(p.bytes_per_s, ideal.bytes_per_s):.2f}x |"
    )


def write_real_links(
    scenarios: Sequence[Scenario] | None,
    out_dir: str | Path,
    *,
    duration_s: float,
    seed: int = SEED,
    losses: Sequence[float] = LOSSES,
    duplicates: Sequence[float] = DUPLICATES,
    executor: JobExecutor | None = None,
) -> tuple[str, list[Path]]:
    """Run the sweep on ``scenarios`` (``None``: :data:`SCENARIOS`) and the outages on
    group 4; write the CSV and the figure; return the Markdown."""
    out = Path(out_dir)
    if scenarios is None:
        scenarios = [load_scenario(resolve_scenario(n)) for n in SCENARIOS]
    ex = executor if executor is not None else SerialExecutor()
    sweep = loss_sweep(
        scenarios,
        duration_s=duration_s,
        seed=seed,
        losses=losses,
        duplicates=duplicates,
        executor=ex,
    )
    csv_path = out / "table_real_links.csv"
    out.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as f:
        fields = [k for k in asdict(sweep[0][0]) if k not in ("consoles", "r", "known_each")]
        w = csv.DictWriter(
            f, fieldnames=[*fields, "known_drop", "msgs_ratio", "bytes_ratio", "misses"]
        )
        w.writeheader()
        for ideal, points in sweep:
            for p in [ideal, *points]:
                row: dict[str, Any] = {k: v for k, v in asdict(p).items() if k in fields}
                row["known_drop"] = repr(p.known_drop(ideal))
                row["msgs_ratio"] = repr(_ratio(p.msgs_per_s, ideal.msgs_per_s))
                row["bytes_ratio"] = repr(_ratio(p.bytes_per_s, ideal.bytes_per_s))
                row["misses"] = "; ".join(target_misses(p, ideal)) if p.copies > 1 else ""
                w.writerow(row)
    group4 = load_scenario(resolve_scenario(OUTAGE_SCENARIO))
    traces = ex.map(_outage_job, [(group4, o, duration_s, seed) for o in OUTAGES.values()])
    fig_path = _figure(dict(zip(OUTAGES, traces, strict=True)), out / "fig_real_links_outages.png")
    verdicts = []
    for ideal, points in sweep:
        miss = [
            f"{p.loss:.0%}/{p.duplicate:.0%}: {m}"
            for p in points
            if p.copies > 1
            for m in target_misses(p, ideal)
        ]
        verdicts.append(
            f"- {ideal.scenario} (judged {', '.join(ideal.consoles) or 'none'}): "
            + ("every target met" if not miss else "missed: " + "; ".join(miss))
        )
    lines = [
        "## Real links",
        "",
        f"{duration_s:g} s runs, seed {seed}: loss and duplicates on every link "
        "(node and console-to-console links included), the same operators, offsets and "
        "delays; each scenario judged on its consoles with R <= 1 on ideal links. "
        f"`copies` 1 is today's protocol, {COPIES} the redundant transmission of "
        'docs/method.md, "Real links". Overhead is against ideal links with copies 1; '
        '"known drop" is the largest fall of any judged console\'s share of time on known '
        "commands against ideal links [points]. Targets up to 5 % loss and 2 % "
        "duplicates: every period mean <= 10 mdeg, E_p <= 2.5 deg (aim 50 mdeg), "
        "<= 0.1 % of ticks off, known within 2 points of ideal, overhead <= 2x; at 10 % "
        "loss every period mean <= 50 mdeg.",
        "",
        "Verdicts (with the mechanism):",
        "",
        *verdicts,
        "",
        "| scenario | loss | dup | copies | mean abs E mdeg | worst period mdeg | E_p mdeg "
        "| ticks off % | known % | known drop | msgs/s | bytes/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *(_md_row(p, ideal) for ideal, points in sweep for p in [ideal, *points]),
        "",
        f"![error through 60 s outages, {OUTAGE_SCENARIO}]({fig_path.name})",
        "",
    ]
    return "\n".join(lines), [csv_path, fig_path]

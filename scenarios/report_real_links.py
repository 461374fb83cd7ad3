"""The report's section "Real links": a loss sweep and the error through 60 s outages.

docs/method.md, "Real links". On one scenario (group 4 by default) with its own
operators, offsets and delays:

- the loss sweep: every loss of :data:`LOSSES` with every duplication of
  :data:`DUPLICATES` on every link, without the mechanism (``copies = 1``) and with
  it (``copies = 3``), scored by :func:`scenarios.lossy.run_point` on the consoles
  with ``R <= 1`` on ideal links (fixed before loss is added): worst mean ``|E|``,
  worst period mean, ``E_p``, share of ticks run otherwise than commanded, share of
  time on known commands, and messages and bytes per second against ideal links
  with ``copies = 1`` (today's protocol);
- the outages: one run per kind of 60 s outage (an auxiliary dark, the primary's
  uplink dark, a console's downlink dark), with the redundancy on; a figure of each
  console's ``|e|`` over time with the window shaded.

:func:`write_real_links` writes ``table_real_links.csv``, ``fig_real_links_outages.png``
and returns the Markdown of the section.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from scenarios.config import Scenario
from scenarios.lossy import LossPoint, run_point, with_loss
from scenarios.runner import VirtualRun
from scenarios.trace_frozen import RAD_TO_MDEG

__all__ = ["DUPLICATES", "LOSSES", "OUTAGES", "write_real_links"]

LOSSES = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)
DUPLICATES = (0.01, 0.02)
T0, T1 = 15.0, 75.0  # [s] each outage (60 s inside the first window)
OUTAGES: dict[str, list[dict[str, Any]]] = {
    "auxiliary c3 dark (hold)": [{"party": "c3", "t0_s": T0, "t1_s": T1, "mode": "hold"}],
    "primary uplink c1->g1 dark (hold)": [
        {"link": "c1->g1", "t0_s": T0, "t1_s": T1, "mode": "hold"}
    ],
    "downlink of c1 dark (drop)": [
        {"link": f"{src}->c1", "t0_s": T0, "t1_s": T1} for src in ("S", "g1", "c2", "c3")
    ],
}


def loss_sweep(
    sc: Scenario,
    *,
    duration_s: float,
    seed: int,
    losses: Sequence[float] = LOSSES,
    duplicates: Sequence[float] = DUPLICATES,
    copies: int = 3,
) -> tuple[LossPoint, list[LossPoint]]:
    """The ideal run (``copies = 1``) and every sweep point, without and with copies."""
    ideal = run_point(sc, 0.0, 0.0, copies=1, duration_s=duration_s, seed=seed)
    judged = tuple(c for c, r in zip(ideal.consoles, ideal.r, strict=True) if r is None or r <= 1)
    ideal = run_point(sc, 0.0, 0.0, copies=1, duration_s=duration_s, seed=seed, consoles=judged)
    points = [
        run_point(sc, lo, du, copies=n, duration_s=duration_s, seed=seed, consoles=judged)
        for lo in losses
        for du in duplicates
        for n in (1, copies)
    ]
    return ideal, points


def _outage_traces(sc: Scenario, duration_s: float, seed: int) -> dict[str, Any]:
    out = {}
    for label, outage in OUTAGES.items():
        run = VirtualRun(
            with_loss(sc, 0.0, copies=3, outages=outage), duration_s=duration_s, seed=seed
        )
        out[label] = run.run().freeze()
    return out


def _figure(traces: dict[str, Any], path: Path) -> Path:
    fig = Figure(figsize=(10, 2.6 * len(traces)), layout="constrained")
    axes = fig.subplots(len(traces), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (label, tr) in zip(axes, traces.items(), strict=True):
        for c in tr.consoles:
            ct = tr.console(c)
            ax.plot(tr.t_s, np.abs(ct.err_abs_rad) * RAD_TO_MDEG, lw=0.8, label=c)
        ax.axvspan(T0, T1, color="0.85", zorder=0)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel("|e| [mdeg]")
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s] (shaded: the 60 s outage)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _md_row(p: LossPoint, ideal: LossPoint) -> str:
    return (
        f"| {p.loss:.0%} | {p.duplicate:.0%} | {p.copies} | {p.e_abs_mdeg:.2f} | "
        f"{p.e_ma_worst_mdeg:.2f} | {p.e_p_mdeg:.1f} | {100 * p.off_ticks:.3f} | "
        f"{100 * p.known:.1f} | {p.msgs_per_s / ideal.msgs_per_s:.2f}x | "
        f"{p.bytes_per_s / ideal.bytes_per_s:.2f}x |"
    )


def write_real_links(
    sc: Scenario,
    out_dir: str | Path,
    *,
    duration_s: float,
    seed: int,
    losses: Sequence[float] = LOSSES,
    duplicates: Sequence[float] = DUPLICATES,
) -> tuple[str, list[Path]]:
    """Run the sweep and the outages; write the CSV and the figure; return the Markdown."""
    out = Path(out_dir)
    ideal, points = loss_sweep(
        sc, duration_s=duration_s, seed=seed, losses=losses, duplicates=duplicates
    )
    csv_path = out / "table_real_links.csv"
    out.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as f:
        fields = [k for k in asdict(ideal) if k not in ("consoles", "r")]
        w = csv.DictWriter(f, fieldnames=[*fields, "msgs_ratio", "bytes_ratio"])
        w.writeheader()
        for p in [ideal, *points]:
            row = {k: v for k, v in asdict(p).items() if k in fields}
            row["msgs_ratio"] = repr(p.msgs_per_s / ideal.msgs_per_s)
            row["bytes_ratio"] = repr(p.bytes_per_s / ideal.bytes_per_s)
            w.writerow(row)
    fig_path = _figure(_outage_traces(sc, duration_s, seed), out / "fig_real_links_outages.png")
    lines = [
        "## Real links",
        "",
        f"{sc.name}, {duration_s:g} s, seed {seed}: loss and duplicates on every link "
        f"(node and console-to-console links included), consoles judged: "
        f"{', '.join(ideal.consoles)} (R <= 1 on ideal links). `copies` 1 is today's "
        'protocol, 3 the redundant transmission of docs/method.md, "Real links". '
        "Overhead is against ideal links with copies 1. Targets up to 5 % loss and 2 % "
        "duplicates: every period mean <= 10 mdeg, E_p <= 2.5 deg (aim 50 mdeg), "
        "<= 0.1 % of ticks off, known within 2 points of ideal, overhead <= 2x.",
        "",
        "| loss | dup | copies | mean abs E mdeg | worst period mdeg | E_p mdeg | ticks off % "
        "| known % | msgs/s | bytes/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
        _md_row(ideal, ideal),
        *(_md_row(p, ideal) for p in points),
        "",
        f"![error through 60 s outages]({fig_path.name})",
        "",
    ]
    return "\n".join(lines), [csv_path, fig_path]

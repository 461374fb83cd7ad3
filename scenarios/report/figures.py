"""The report's figures (PNG), drawn with matplotlib's object API on the Agg canvas.

No ``pyplot``: every figure is a :class:`matplotlib.figure.Figure` of its own, so
nothing global is switched (no backend selection, no open-figure registry) and
drawing is safe in worker processes and tests.

- :func:`delay_figure`: one-way delays of a run's links over the mission (paper Fig. 5).
- :func:`joints_figure`: one console's predicted joint angles with the truth, the
  sub-task switches (dashed, "-> new primary") and the other sequence starts
  (dotted, "seq"; a switch also starts a sequence) marked (Fig. 6).
- :func:`errors_figure`: every console's signed prediction error over time
  (Figs. 7-9), on a symmetric-log axis so 1 mdeg noise and 1000 mdeg build-ups
  both show.
- :func:`ratio_sweep_figure`, :func:`team_sweep_figure`, :func:`route_sweep_figure`:
  the sweeps beyond the paper.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from mmteleop.scenarios.report.jobs import FigureData
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG

__all__ = [
    "delay_figure",
    "errors_figure",
    "joints_figure",
    "ratio_sweep_figure",
    "route_sweep_figure",
    "team_sweep_figure",
]

_DPI = 110
SweepRow = Mapping[str, float | int | str | None]


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    return path


def _mark_mission(ax: Axes, data: FigureData, *, labels: bool) -> None:
    """Sub-task switches (dashed, labelled with the new primary) and sequence starts (dotted)."""
    switches = {p.t_start_s: p.primary for p in data.periods[1:]}
    for t in data.sequence_starts_s:
        if t not in switches:
            ax.axvline(t, color="0.5", lw=0.8, ls=":")
            if labels:
                ax.annotate("seq", (t, 1.0), xycoords=("data", "axes fraction"),
                            xytext=(2, -10), textcoords="offset points", fontsize=7)  # fmt: skip
    for t, primary in switches.items():
        ax.axvline(t, color="k", lw=0.8, ls="--")
        if labels:
            ax.annotate(f"-> {primary or '?'}", (t, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -10), textcoords="offset points", fontsize=7)  # fmt: skip


def delay_figure(data: FigureData, path: Path, title: str) -> Path:
    """Uplink, downlink and console-link delays of a run over time (Fig. 5)."""
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for name, delay in data.delays_s.items():
        ax.plot(data.delay_t_s, delay, lw=0.9, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("one-way delay [s]")
    ax.set_title(title)
    if data.delays_s:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return _save(fig, path)


def joints_figure(data: FigureData, console: str, obj: str, path: Path, title: str) -> Path:
    """``console``'s predicted joint angles and the truth of ``obj`` (Fig. 6)."""
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.add_subplot()
    q_hat = np.degrees(data.q_hat_rad[console])
    q_true = np.degrees(data.q_true_rad[obj])
    for j in range(q_true.shape[1]):
        (line,) = ax.plot(data.t_s, q_hat[:, j], lw=1.0, label=f"joint {j + 1}")
        ax.plot(data.t_s, q_true[:, j], lw=0.6, ls="--", color=line.get_color())
    _mark_mission(ax, data, labels=True)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint angle [deg] (solid: predicted, dashed: true)")
    ax.set_title(title)
    ax.legend(ncol=4, fontsize=7, loc="lower left")
    return _save(fig, path)


def errors_figure(data: FigureData, path: Path, title: str) -> Path:
    """Each console's signed prediction error over time (Figs. 7-9)."""
    consoles = list(data.err_rad)
    fig = Figure(figsize=(9, 2.2 * max(1, len(consoles)) + 0.6), layout="constrained")
    axes = fig.subplots(len(consoles), 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, c) in enumerate(zip(axes, consoles, strict=True)):
        e = data.err_rad[c] * RAD_TO_MDEG
        ok = np.isfinite(e)
        ax.plot(data.t_s[ok], e[ok], lw=0.7)
        ax.set_yscale("symlog", linthresh=10.0)
        lo, hi = ax.get_ylim()
        ax.set_ylim(min(lo, -20.0), max(hi, 20.0))  # below linthresh the log ticks degenerate
        ax.set_ylabel(f"{c} error [mdeg]")
        _mark_mission(ax, data, labels=k == 0)
        for p in data.periods:
            if p.primary == c:
                ax.axvspan(p.t_start_s, p.t_end_s, color="tab:orange", alpha=0.08)
    axes[-1].set_xlabel("time [s] (shaded: the console is primary)")
    fig.suptitle(title)
    return _save(fig, path)


def _series(
    rows: Sequence[SweepRow], key: str, x: str, y: str
) -> dict[str, tuple[list[float], list[float]]]:
    out: dict[str, tuple[list[float], list[float]]] = {}
    for row in rows:
        xv, yv = row.get(x), row.get(y)
        if isinstance(xv, int | float) and isinstance(yv, int | float) and np.isfinite(yv):
            xs, ys = out.setdefault(str(row[key]), ([], []))
            xs.append(float(xv))
            ys.append(float(yv))
    return out


def _panel(ax: Axes, rows: Sequence[SweepRow], key: str, x: str, y: str, ylabel: str) -> None:
    series = _series(rows, key, x, y)
    for name, (xs, ys) in series.items():
        order = np.argsort(xs)
        ax.plot(np.array(xs)[order], np.array(ys)[order], marker="o", label=name)
    ax.set_ylabel(ylabel)
    if series:
        ax.legend(fontsize=7)


def ratio_sweep_figure(rows: Sequence[SweepRow], path: Path) -> Path:
    """Mean |E|, peak and ``t_p`` against the delay ratio, per estimator."""
    fig = Figure(figsize=(10, 3.4), layout="constrained")
    axes = fig.subplots(1, 3)
    _panel(axes[0], rows, "estimator", "R_set", "E_abs_mdeg", "mean |E| [mdeg]")
    _panel(axes[1], rows, "estimator", "R_set", "E_p_mdeg", "peak E_p [mdeg]")
    _panel(axes[2], rows, "estimator", "R_set", "t_p_s", "t_p [s]")
    for ax in axes:
        ax.set_xlabel("delay ratio R = tau_c / (tau_u + tau_d)")
        ax.axvline(1.0, color="0.6", lw=0.8, ls=":")
    axes[1].set_yscale("log")
    fig.suptitle("Delay-ratio sweep (mean over consoles)")
    return _save(fig, path)


def team_sweep_figure(rows: Sequence[SweepRow], path: Path) -> Path:
    """Mean |E|, fused/late commands and wall time against the team size, per arm count."""
    fig = Figure(figsize=(10, 3.4), layout="constrained")
    axes = fig.subplots(1, 3)
    _panel(axes[0], rows, "arms", "consoles", "E_abs_mdeg", "mean |E| [mdeg]")
    _panel(axes[1], rows, "arms", "consoles", "late_per_console", "late commands / console")
    _panel(axes[2], rows, "arms", "consoles", "wall_s", "wall time [s]")
    for ax in axes:
        ax.set_xlabel("consoles (lines: arms)")
        ax.set_xscale("log", base=2)
    fig.suptitle("Team-size sweep")
    return _save(fig, path)


def route_sweep_figure(rows: Sequence[SweepRow], path: Path) -> Path:
    """Mean |E| per route for each (R, node placement)."""
    fig = Figure(figsize=(8, 3.6), layout="constrained")
    ax = fig.add_subplot()
    cases = sorted({(float(r["R_set"] or 0), str(r["node"])) for r in rows})
    routes = sorted({str(r["route"]) for r in rows})
    width = 0.8 / max(1, len(routes))
    for k, route in enumerate(routes):
        ys = []
        for case in cases:
            match = [
                r
                for r in rows
                if (float(r["R_set"] or 0), str(r["node"])) == case and r["route"] == route
            ]
            v = match[0].get("E_abs_mdeg") if match else None
            ys.append(float(v) if isinstance(v, int | float) else np.nan)
        ax.bar(np.arange(len(cases)) + k * width, ys, width, label=route)
    ax.set_xticks(np.arange(len(cases)) + width * (len(routes) - 1) / 2)
    ax.set_xticklabels([f"R={r:g}\nnode {w}" for r, w in cases])
    ax.set_ylabel("mean |E| [mdeg]")
    ax.set_yscale("log")
    ax.set_title("Shared-intent routing at R > 1")
    if routes:
        ax.legend(fontsize=8)
    return _save(fig, path)

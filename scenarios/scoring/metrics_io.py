"""Metrics on disk and on screen: ``metrics.json``, ``metrics.csv`` and the CLI table."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from rich import box
from rich.table import Table

from mmteleop.errors import ConfigError
from mmteleop.scenarios.scoring.metrics import JSON_KEYS, RunMetrics

__all__ = ["CONSOLES_PER_TABLE", "metrics_tables", "metrics_text", "write_metrics"]


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def _csv_rows(metrics: RunMetrics) -> tuple[list[str], list[list[str]]]:
    n_periods = len(metrics.periods)
    header = ["scenario", "seed", "duration_s"]
    for key, name in JSON_KEYS:
        if name == "settle_times_s":
            continue  # variable length: in metrics.json only
        if name in ("e_ma_abs_mdeg", "e_ma_signed_mdeg"):
            stem = "E_ma" if name == "e_ma_abs_mdeg" else "E_ma_signed"
            header += [f"{stem}_{i + 1}" for i in range(n_periods)]
        else:
            header.append(key)
    rows = []
    for cm in metrics.consoles:
        row: list[Any] = [metrics.scenario, metrics.seed, metrics.duration_s]
        for _, name in JSON_KEYS:
            if name == "settle_times_s":
                continue
            value = getattr(cm, name)
            row += list(value) if isinstance(value, tuple) else [value]
        rows.append([_csv_cell(v) for v in row])
    return header, rows


def write_metrics(metrics: RunMetrics, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``out_dir/metrics.json`` and ``out_dir/metrics.csv`` (created if missing).

    The CSV has one row per console with flat columns; ``E_ma`` becomes
    ``E_ma_1, E_ma_2, ...`` (absolute) and ``E_ma_signed_1, ...``; empty cells
    stand for ``None``. The per-peak settle times are in the JSON only.

    Returns:
        The JSON and CSV paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "metrics.json"
    csv_path = out / "metrics.csv"
    json_path.write_text(
        json.dumps(metrics.to_json_dict(), indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    header, rows = _csv_rows(metrics)
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return json_path, csv_path


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


CONSOLES_PER_TABLE = 4
"""Console columns per table, so a table fits an 80-column terminal."""


def metrics_tables(metrics: RunMetrics) -> list[Table]:
    """The run's metrics for the CLI: one row per metric, one column per console, at
    most :data:`CONSOLES_PER_TABLE` consoles a table (fits 80 columns)."""
    cms = list(metrics.consoles)
    chunks = [cms[i : i + CONSOLES_PER_TABLE] for i in range(0, len(cms), CONSOLES_PER_TABLE)]
    tables = []
    for n, chunk in enumerate(chunks or [[]]):
        part = f", part {n + 1}/{len(chunks)}" if len(chunks) > 1 else ""
        t = Table(
            title=f"{metrics.scenario} (seed {metrics.seed}, {metrics.duration_s:g} s{part})",
            caption="errors in mdeg (1e-3 deg), ghost now vs arm now",
            box=box.SIMPLE_HEAD,
        )
        t.add_column("metric")
        for cm in chunk:
            t.add_column(cm.console, justify="right")
        rows: list[tuple[str, list[str]]] = [
            ("R (delay ratio)", [_fmt(c.r, 3) for c in chunk]),
            ("E signed", [_fmt(c.e_signed_mdeg) for c in chunk]),
            ("|E| mean", [_fmt(c.e_abs_mdeg) for c in chunk]),
        ]
        for i, p in enumerate(metrics.periods):
            who = f" ({p.primary} primary)" if p.primary else ""
            rows.append((f"|E| period {i + 1}{who}", [_fmt(c.e_ma_abs_mdeg[i]) for c in chunk]))
        rows += [
            ("E_p peak", [_fmt(c.e_p_mdeg, 1) for c in chunk]),
            ("t_p settle (s)", [_fmt(c.t_p_s) for c in chunk]),
            ("late / sent", [f"{c.late} / {c.sent}" for c in chunk]),
            ("rejected", [str(c.rejected) for c in chunk]),
            ("fused", [str(c.fused) for c in chunk]),
            ("naive |E|", [_fmt(c.naive_e_abs_mdeg) for c in chunk]),
            ("no-sharing |E|", [_fmt(c.noshare_e_abs_mdeg) for c in chunk]),
        ]
        for label, cells in rows:
            t.add_row(label, *cells)
        tables.append(t)
    return tables


def metrics_text(metrics: RunMetrics, fmt: str) -> str:
    """The metrics as ``json`` (the metrics.json document) or ``csv`` (metrics.csv)."""
    if fmt == "json":
        return json.dumps(metrics.to_json_dict(), indent=2, allow_nan=False)
    if fmt == "csv":
        header, rows = _csv_rows(metrics)
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(header)
        writer.writerows(rows)
        return buf.getvalue().rstrip("\n")
    raise ConfigError(f"unknown format {fmt!r}; formats: table, json, csv")

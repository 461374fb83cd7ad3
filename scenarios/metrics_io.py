"""Metrics on disk and on screen: ``metrics.json``, ``metrics.csv`` and the CLI table."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from rich.table import Table

from scenarios.metrics import _JSON_KEYS, RunMetrics

__all__ = ["metrics_table", "read_metrics", "write_metrics"]


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def _csv_rows(metrics: RunMetrics) -> tuple[list[str], list[list[str]]]:
    n_periods = len(metrics.periods)
    header = ["scenario", "seed", "duration_s"]
    for key, name in _JSON_KEYS:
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
        for _, name in _JSON_KEYS:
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


def read_metrics(path: str | Path) -> RunMetrics:
    """Read a ``metrics.json`` (or the directory holding one) written by :func:`write_metrics`.

    Raises:
        ConfigError: Not a metrics document.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    return RunMetrics.from_json_dict(json.loads(p.read_text(encoding="utf-8")))


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def metrics_table(metrics: RunMetrics) -> Table:
    """A rich table of the run's metrics for the CLI (one row per console)."""
    table = Table(
        title=f"{metrics.scenario}  (seed {metrics.seed}, {metrics.duration_s:g} s)",
        caption="errors in mdeg (1e-3 deg); E signed, |E| absolute; E_ma per period (|e|)",
    )
    table.add_column("console")
    table.add_column("R", justify="right")
    table.add_column("E", justify="right")
    table.add_column("|E|", justify="right")
    for i, p in enumerate(metrics.periods):
        label = f" [{p.primary}]" if p.primary else ""
        table.add_column(f"E_ma{i + 1}{label}", justify="right")
    for name in ("E_p", "t_p [s]", "late", "rej.", "fused", "naive |E|", "noshare |E|"):
        table.add_column(name, justify="right")
    for cm in metrics.consoles:
        table.add_row(
            cm.console,
            _fmt(cm.r, 3),
            _fmt(cm.e_signed_mdeg),
            _fmt(cm.e_abs_mdeg),
            *(_fmt(v) for v in cm.e_ma_abs_mdeg),
            _fmt(cm.e_p_mdeg, 1),
            _fmt(cm.t_p_s),
            str(cm.late),
            str(cm.rejected),
            str(cm.fused),
            _fmt(cm.naive_e_abs_mdeg),
            _fmt(cm.noshare_e_abs_mdeg),
        )
    return table

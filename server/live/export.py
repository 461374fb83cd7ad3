"""``mmteleop export``: a session log as CSV or Parquet tables.

Writes two tables next to each other:

- ``events``: every row of the log (see :mod:`mmteleop.server.live.sessionlog`);
- ``samples``: one row per measured state sample: ``t_m``, ``object``, ``q_0..``,
  ``dq_0..`` [rad, rad/s], ``t_logged`` (what the metrics code scores against).
"""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path
from typing import Any

from mmteleop.errors import ConfigError
from mmteleop.server.live.sessionlog import COLUMNS, SessionLogError, open_readonly

FORMATS = ("csv", "parquet")
"""Table formats (``mmteleop export --format mcap`` is
:mod:`mmteleop.scenarios.recording.live_recording`)."""


def _samples(rows: list[tuple[Any, ...]]) -> tuple[list[str], list[list[Any]]]:
    out: list[list[Any]] = []
    n = 0
    for t, src, body in rows:
        s = json.loads(body)
        n = max(n, len(s["q"]))
        out.append([s["t_m"], src, t, *s["q"], *s["dq"]])
    cols = ["t_m", "object", "t_logged", *[f"q_{i}" for i in range(n)],
            *[f"dq_{i}" for i in range(n)]]  # fmt: skip
    return cols, out


def export_log(log: str | Path, fmt: str = "csv", out_dir: str | Path | None = None) -> list[Path]:
    """Export ``log`` to ``out_dir`` (default: beside the log); returns the files written."""
    if fmt not in FORMATS:
        raise ConfigError(f"format {fmt!r} is not one of {FORMATS}")
    log = Path(log)
    db = open_readonly(log)
    try:
        events = db.execute("SELECT " + ", ".join(COLUMNS) + " FROM events ORDER BY id").fetchall()
        srows = db.execute(
            "SELECT t, src, body FROM events WHERE dir = 'sample' ORDER BY id"
        ).fetchall()
    except sqlite3.Error as err:
        raise SessionLogError(f"{log}: cannot read the session log: {err}") from None
    finally:
        db.close()
    out = Path(out_dir) if out_dir is not None else log.parent
    out.mkdir(parents=True, exist_ok=True)
    stem = log.name.removesuffix(".sqlite")
    scols, samples = _samples(srows)
    tables = {"events": (list(COLUMNS), [list(r) for r in events]), "samples": (scols, samples)}
    written = []
    for name, (cols, rows) in tables.items():
        path = out / f"{stem}.{name}.{fmt}"
        if fmt == "csv":
            with path.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(cols)
                w.writerows(rows)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            data = {c: [r[i] for r in rows] for i, c in enumerate(cols)}
            pq.write_table(pa.table(data), path)
        written.append(path)
    return written

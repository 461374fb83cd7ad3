"""``mmteleop simulate``: one scenario in virtual time, scored and written to disk.

Writes into ``out``:

* ``metrics.json`` / ``metrics.csv`` -- the metrics of :mod:`mmteleop.scenarios.scoring.metrics`
  (the paper's names) plus, per console, the paper-style error ``E_arrival_*``: the
  prediction the console held for a stamp ``t_m`` at the moment the measurement
  of ``t_m`` arrived, against the truth at ``t_m`` (what the paper's state set
  compares; docs/method.md, "The state set and the release");
* ``errors.csv`` -- per-console error traces for plotting;
* ``trace.npz`` -- the whole recorded run (reload with
  ``mmteleop.scenarios.schema.trace.load_npz``);
* ``audit.json`` -- the consistency oracle's tick counts and each console's error
  budget (:mod:`mmteleop.scenarios.scoring.budget`; ``mmteleop explain`` prints it);
* with ``mcap``, a Foxglove recording of the run
  (:mod:`mmteleop.scenarios.recording.run_recording`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.scenarios.recording.run_recording import write_run_mcap
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace
from mmteleop.scenarios.scoring.audit_io import write_audit
from mmteleop.scenarios.scoring.budget import RunAudit, audit_run
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.scoring.metrics_io import write_metrics
from mmteleop.scenarios.virtual.runner import RunStats, VirtualRun


@dataclass(frozen=True)
class SimulationResult:
    """What one simulation produced."""

    metrics: RunMetrics
    trace: FrozenTrace
    arrival: dict[str, dict[str, float | None]]  # console -> E_arrival_* [mdeg]
    stats: RunStats
    files: tuple[Path, ...]
    audit: RunAudit | None = None


def arrival_metrics(run: VirtualRun, warmup_s: float = 0.0) -> dict[str, dict[str, float | None]]:
    """Paper-style error per console, from the run's arrival records [mdeg]."""
    out: dict[str, dict[str, float | None]] = {}
    for cid, rows in run.arrival_err.items():
        a = np.array([r for r in rows if r[0] >= warmup_s]).reshape(-1, 3)
        out[cid] = {
            "E_arrival_signed_mdeg": float(a[:, 1].mean() * RAD_TO_MDEG) if len(a) else None,
            "E_arrival_abs_mdeg": float(a[:, 2].mean() * RAD_TO_MDEG) if len(a) else None,
            "E_arrival_p_mdeg": float(a[:, 2].max() * RAD_TO_MDEG) if len(a) else None,
        }
    return out


def simulate(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    out: Path | None = None,
    progress: Callable[[float], None] | None = None,
    audit: bool = True,
    mcap: Path | None = None,
) -> SimulationResult:
    """Run ``scenario`` in virtual time; score it; write files when ``out`` is given.

    With ``audit`` (the default) the run keeps what the consistency oracle needs and
    the result carries its audit (tick fates, error budget).
    """
    run = VirtualRun(
        scenario, duration_s=duration_s, seed=seed, audit=audit, record_messages=mcap is not None
    )
    trace = run.run(progress=progress).freeze()
    metrics = compute_metrics(trace)
    arrival = arrival_metrics(run)
    checked = audit_run(run, trace) if audit else None
    files: list[Path] = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        json_path, csv_path = write_metrics(metrics, out)
        data: dict[str, Any] = json.loads(json_path.read_text())
        for row in data["consoles"]:
            row.update(arrival.get(row["console"], {}))
        data["wall_s"] = run.stats.wall_s
        data["events"] = run.stats.events
        json_path.write_text(json.dumps(data, indent=2))
        files += [
            json_path,
            csv_path,
            trace.errors_csv(out / "errors.csv"),
            trace.save_npz(out / "trace.npz"),
        ]
        if checked is not None:
            files.append(write_audit(checked, out))
    if mcap is not None:
        files.append(write_run_mcap(run, trace, mcap).path)
    return SimulationResult(metrics, trace, arrival, run.stats, tuple(files), checked)

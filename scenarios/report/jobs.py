"""One scenario run as a picklable job, and what it returns.

:func:`run_job` is what every executor runs: it plays the scenario in virtual time
(:class:`~mmteleop.scenarios.virtual.runner.VirtualRun`), scores it with
:func:`~mmteleop.scenarios.scoring.metrics.compute_metrics` (default parameters, so the report's
numbers are exactly what ``compute_metrics`` gives for that run) and returns a
:class:`RunOutcome` of plain values: the metrics, the paper-style arrival error,
the measured mean delays, the run's cost and, if asked, the data the figures need.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace, Period
from mmteleop.scenarios.scoring.budget import RunAudit, audit_run
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun

__all__ = ["ArrivalMetrics", "FigureData", "RunJob", "RunOutcome", "arrival_metrics", "run_job"]

DELAY_TRACE_STEP_S = 1.0
"""Sampling step of the delay traces kept for Fig. 5 [s]."""


@dataclass(frozen=True)
class RunJob:
    """A scenario to run.

    Attributes:
        label: Unique label in its batch.
        scenario: The validated scenario (pydantic models pickle).
        seed: Seed override (``None``: the scenario's).
        figures: Keep the time series of :class:`FigureData`.
        params: Sweep parameters carried through to the outcome.
        audit: Check the run with the consistency oracle and make its error budget.
    """

    label: str
    scenario: Scenario
    seed: int | None = None
    figures: bool = False
    params: Mapping[str, float | int | str] = field(default_factory=dict)
    audit: bool = False


@dataclass(frozen=True)
class ArrivalMetrics:
    """The paper-style error of one console: the prediction for ``t_m`` held when
    the measurement of ``t_m`` arrived, minus the truth at ``t_m``, mean over joints.

    Attributes:
        e_signed_mdeg: Mean signed error over the arrivals [mdeg].
        e_abs_mdeg: Mean absolute error [mdeg].
        e_p_mdeg: Peak absolute error [mdeg].
        n: Number of arrivals scored.
    """

    e_signed_mdeg: float | None
    e_abs_mdeg: float | None
    e_p_mdeg: float | None
    n: int


@dataclass(frozen=True)
class FigureData:
    """Time series for the figures (angles in rad, errors in rad).

    Attributes:
        t_s: Sample times [s].
        q_true_rad: Per object, ``(n, nq)`` true joint angles.
        q_hat_rad: Per console, ``(n, nq)`` predicted-now angles (NaN where none).
        err_rad: Per console, ``(n,)`` signed prediction error (NaN where none).
        periods: Sub-task periods.
        sequence_starts_s: Times new command sequences start [s].
        delay_t_s: Times of the delay traces [s].
        delays_s: ``"src->dst"`` -> ``(m,)`` one-way delay of that link [s].
    """

    t_s: FloatArray
    q_true_rad: Mapping[str, FloatArray]
    q_hat_rad: Mapping[str, FloatArray]
    err_rad: Mapping[str, FloatArray]
    periods: tuple[Period, ...]
    sequence_starts_s: tuple[float, ...]
    delay_t_s: FloatArray
    delays_s: Mapping[str, FloatArray]


@dataclass(frozen=True)
class RunOutcome:
    """What :func:`run_job` returns.

    Attributes:
        label: The job's label.
        params: The job's sweep parameters.
        metrics: ``compute_metrics`` of the run.
        arrival: Per console, the paper-style arrival error.
        delays_s: Per console, measured mean ``(tau_u, tau_d, tau_c)`` [s] (NaN if none).
        wall_s: Wall time of the run (simulation only) [s].
        events: Events processed.
        messages: Messages sent.
        figures: Time series, if the job asked for them.
        audit: The oracle's tick counts and the error budget, if the job asked for them.
    """

    label: str
    params: Mapping[str, float | int | str]
    metrics: RunMetrics
    arrival: Mapping[str, ArrivalMetrics]
    delays_s: Mapping[str, tuple[float, float, float]]
    wall_s: float
    events: int
    messages: int
    figures: FigureData | None = None
    audit: RunAudit | None = None


def arrival_metrics(samples: Sequence[tuple[float, float, float]]) -> ArrivalMetrics:
    """Score ``(t_m, signed_rad, abs_rad)`` arrival samples (see :class:`ArrivalMetrics`)."""
    if not samples:
        return ArrivalMetrics(None, None, None, 0)
    a = np.asarray(samples, dtype=np.float64)
    return ArrivalMetrics(
        float(a[:, 1].mean() * RAD_TO_MDEG),
        float(a[:, 2].mean() * RAD_TO_MDEG),
        float(a[:, 2].max() * RAD_TO_MDEG),
        int(a.shape[0]),
    )


def _mean_delays(frozen: FrozenTrace, console: str) -> tuple[float, float, float]:
    ct = frozen.console(console)

    def mean(x: FloatArray) -> float:
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    return mean(ct.tau_u_s), mean(ct.tau_d_s), mean(ct.tau_c_mean_s)


def _figure_data(run: VirtualRun, frozen: FrozenTrace) -> FigureData:
    sc = run.scenario
    times = np.arange(0.0, sc.duration_s + 1e-9, DELAY_TRACE_STEP_S)
    delays: dict[str, FloatArray] = {}
    for obj in sc.object_ids[:1]:
        for c in sc.console_ids:
            delays[f"{c}->{obj}"] = run.links.trace(c, obj, times)
            delays[f"{obj}->{c}"] = run.links.trace(obj, c, times)
    for i, a in enumerate(sc.console_ids):
        for b in sc.console_ids[i + 1 :]:
            delays[f"{a}->{b}"] = run.links.trace(a, b, times)
    return FigureData(
        t_s=np.array(frozen.t_s),
        q_true_rad={o: np.array(q) for o, q in frozen.q_true_rad.items()},
        q_hat_rad={c: np.array(frozen.console(c).q_hat_rad) for c in frozen.consoles},
        err_rad={c: np.array(frozen.console(c).err_rad) for c in frozen.consoles},
        periods=tuple(frozen.periods),
        sequence_starts_s=tuple(frozen.sequence_starts_s),
        delay_t_s=times,
        delays_s=delays,
    )


def run_job(job: RunJob) -> RunOutcome:
    """Run one scenario and score it (module docstring)."""
    run = VirtualRun(job.scenario, seed=job.seed, audit=job.audit)
    frozen = run.run().freeze()
    metrics = compute_metrics(frozen)
    checked = audit_run(run, frozen) if job.audit else None
    return RunOutcome(
        label=job.label,
        params=dict(job.params),
        metrics=metrics,
        arrival={c: arrival_metrics(v) for c, v in run.arrival_err.items()},
        delays_s={c: _mean_delays(frozen, c) for c in frozen.consoles},
        wall_s=run.stats.wall_s,
        events=run.stats.events,
        messages=run.stats.messages,
        figures=_figure_data(run, frozen) if job.figures else None,
        audit=checked,
    )

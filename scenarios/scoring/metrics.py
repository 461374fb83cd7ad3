"""The paper's metrics (Tables 1-2), computed from a :class:`FrozenTrace`.

Definitions, per console; angles in mdeg (1e-3 degree), converted from rad:

- **Prediction error** ``e(t) = mean_j (q_hat_j(t) - q_j(t))``: the console's
  predicted-now joint angles minus the true angles of the object it predicts,
  averaged over the joints; ``|e|(t) = mean_j |q_hat_j(t) - q_j(t)|``.
- **Scored samples**: samples where the console has a prediction (before its
  first prediction, and wherever it has none, there is nothing to score and the
  sample is left out), and not in the first ``warmup_s`` seconds of the trace
  (``t < t[0] + warmup_s``). Samples lie on a fixed grid, so a time mean is a
  sample mean.
- ``E_signed``: time mean of ``e`` (the paper's signed ``E``); ``E_abs``: time
  mean of ``|e|``.
- ``E_ma``: the same per sub-task period ``[t_start, t_end)`` (the last period
  also takes its end sample); ``E_ma_abs`` and ``E_ma_signed``, one entry per
  period, ``None`` for a period without scored samples.
- ``E_p``: the peak of ``|e|`` over the scored samples.
- ``t_p``: mean settle time of the peaks. A peak is an excursion: a maximal run
  of consecutive scored samples with ``|e| > peak_threshold_mdeg``. Its settle
  time runs from the excursion's maximum until ``|e|`` first drops below
  ``settle_fraction * maximum`` or below the threshold, whichever comes first
  (so below the larger of the two levels), the crossing placed by linear
  interpolation between the two samples around it. An excursion that has not
  settled when the scored samples end is counted (``n_peaks_unsettled``) but
  left out of the mean; ``t_p`` is ``None`` without a settled excursion.
  Default threshold 50 mdeg: the paper's flat runs (Table 1, groups 1-4, c1 and
  c2) have ``E`` near 3 mdeg and ``E_p`` of 22-25 mdeg, its build-ups peak at
  240-2326 mdeg; 50 mdeg is twice the largest flat peak and a fifth of the
  smallest build-up, so a flat run's noise is never a peak and a build-up always
  is. Default fraction 0.1: settled means back to a tenth of the peak (for peaks
  below 500 mdeg the threshold is the higher level and decides).
- ``R``: measured mean delay ratio, the mean over the console's delay
  observations of ``tau_c_mean / (tau_u + tau_d)``; observations without
  ``tau_c_mean``, with a zero loop delay or in the warm-up are left out; ``None``
  if none remain.
- Counts ``late``, ``rejected``, ``fused``, ``sent``: totals over the whole run.
- Baselines ``naive_*`` (``q_naive``: the last measured state received) and
  ``noshare_*`` (``q_noshare``: own commands only): ``E_signed``, ``E_abs`` and
  ``E_p`` by the same definitions, on the scored samples where the baseline also
  exists, so method and baselines are compared on the same time span.

Peaks are found in :mod:`mmteleop.scenarios.scoring.peaks`; writing and reading ``metrics.json`` /
``metrics.csv`` and the CLI table are in :mod:`mmteleop.scenarios.scoring.metrics_io`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, ConsoleTrace, FrozenTrace, Period
from mmteleop.scenarios.scoring.peaks import (
    DEFAULT_PEAK_THRESHOLD_MDEG,
    DEFAULT_SETTLE_FRACTION,
    check_peak_params,
    find_peaks,
)

__all__ = ["ConsoleMetrics", "RunMetrics", "compute_metrics"]

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ConsoleMetrics:
    """One console's metrics (definitions in the module docstring).

    Attributes:
        console: Console id.
        r: Measured mean delay ratio ``R`` (JSON ``R``).
        e_signed_mdeg: Time-mean signed error ``E`` [mdeg].
        e_abs_mdeg: Time-mean absolute error [mdeg].
        e_ma_abs_mdeg: Per period, time-mean absolute error [mdeg].
        e_ma_signed_mdeg: Per period, time-mean signed error [mdeg].
        e_p_mdeg: Peak absolute error ``E_p`` [mdeg].
        t_p_s: Mean settle time of the peaks ``t_p`` [s].
        late: Commands that arrived late.
        rejected: Commands rejected.
        fused: Commands fused.
        sent: Commands sent.
        naive_e_signed_mdeg: Naive baseline, signed ``E`` [mdeg].
        naive_e_abs_mdeg: Naive baseline, absolute ``E`` [mdeg].
        naive_e_p_mdeg: Naive baseline, ``E_p`` [mdeg].
        noshare_e_signed_mdeg: No-sharing baseline, signed ``E`` [mdeg].
        noshare_e_abs_mdeg: No-sharing baseline, absolute ``E`` [mdeg].
        noshare_e_p_mdeg: No-sharing baseline, ``E_p`` [mdeg].
        n_samples: Number of scored samples.
        n_peaks: Number of excursions above the threshold.
        n_peaks_unsettled: Excursions not settled when the samples end.
        settle_times_s: Settle time of each settled excursion [s].
    """

    console: str
    r: float | None
    e_signed_mdeg: float | None
    e_abs_mdeg: float | None
    e_ma_abs_mdeg: tuple[float | None, ...]
    e_ma_signed_mdeg: tuple[float | None, ...]
    e_p_mdeg: float | None
    t_p_s: float | None
    late: int
    rejected: int
    fused: int
    sent: int
    naive_e_signed_mdeg: float | None
    naive_e_abs_mdeg: float | None
    naive_e_p_mdeg: float | None
    noshare_e_signed_mdeg: float | None
    noshare_e_abs_mdeg: float | None
    noshare_e_p_mdeg: float | None
    n_samples: int
    n_peaks: int
    n_peaks_unsettled: int
    settle_times_s: tuple[float, ...]

    def to_json_dict(self) -> dict[str, Any]:
        """The ``metrics.json`` entry: the paper's names plus extras, ``None`` for missing."""
        return {key: _jsonable(getattr(self, name)) for key, name in JSON_KEYS}

    @classmethod
    def from_json_dict(cls, data: Mapping[str, Any]) -> ConsoleMetrics:
        """Inverse of :meth:`to_json_dict`.

        Raises:
            ConfigError: A key is missing.
        """
        missing = [key for key, _ in JSON_KEYS if key not in data]
        if missing:
            raise ConfigError(f"console metrics lack the keys {missing!r}")
        values = {name: data[key] for key, name in JSON_KEYS}
        for name in _TUPLE_FIELDS:
            values[name] = tuple(values[name])
        return cls(**values)


# JSON key -> field, in output order; the paper's names keep their spelling.
JSON_KEYS: tuple[tuple[str, str], ...] = (
    ("console", "console"),
    ("R", "r"),
    ("E_signed_mdeg", "e_signed_mdeg"),
    ("E_abs_mdeg", "e_abs_mdeg"),
    ("E_ma_abs_mdeg", "e_ma_abs_mdeg"),
    ("E_ma_signed_mdeg", "e_ma_signed_mdeg"),
    ("E_p_mdeg", "e_p_mdeg"),
    ("t_p_s", "t_p_s"),
    ("late", "late"),
    ("rejected", "rejected"),
    ("fused", "fused"),
    ("sent", "sent"),
    ("naive_E_signed_mdeg", "naive_e_signed_mdeg"),
    ("naive_E_abs_mdeg", "naive_e_abs_mdeg"),
    ("naive_E_p_mdeg", "naive_e_p_mdeg"),
    ("noshare_E_signed_mdeg", "noshare_e_signed_mdeg"),
    ("noshare_E_abs_mdeg", "noshare_e_abs_mdeg"),
    ("noshare_E_p_mdeg", "noshare_e_p_mdeg"),
    ("n_samples", "n_samples"),
    ("n_peaks", "n_peaks"),
    ("n_peaks_unsettled", "n_peaks_unsettled"),
    ("settle_times_s", "settle_times_s"),
)
_TUPLE_FIELDS = ("e_ma_abs_mdeg", "e_ma_signed_mdeg", "settle_times_s")


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass(frozen=True)
class RunMetrics:
    """The metrics of one run.

    Attributes:
        scenario: Scenario name.
        seed: Random seed of the run.
        duration_s: Planned run duration [s].
        consoles: Per console metrics, in the trace's console order.
        periods: The sub-task periods the ``E_ma`` entries refer to.
        peak_threshold_mdeg: Peak threshold used [mdeg].
        settle_fraction: Settle fraction used.
        warmup_s: Warm-up left out [s].
    """

    scenario: str
    seed: int
    duration_s: float
    consoles: tuple[ConsoleMetrics, ...]
    periods: tuple[Period, ...]
    peak_threshold_mdeg: float
    settle_fraction: float
    warmup_s: float

    def console(self, console_id: str) -> ConsoleMetrics:
        """The metrics of console ``console_id``.

        Raises:
            ConfigError: Unknown console id.
        """
        for cm in self.consoles:
            if cm.console == console_id:
                return cm
        names = [cm.console for cm in self.consoles]
        raise ConfigError(f"unknown console {console_id!r}; the run has {names!r}")

    def to_json_dict(self) -> dict[str, Any]:
        """The ``metrics.json`` document (the paper's names, plus periods and parameters)."""
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "consoles": [cm.to_json_dict() for cm in self.consoles],
            "periods": [
                {"t_start_s": p.t_start_s, "t_end_s": p.t_end_s, "primary": p.primary}
                for p in self.periods
            ],
            "params": {
                "peak_threshold_mdeg": self.peak_threshold_mdeg,
                "settle_fraction": self.settle_fraction,
                "warmup_s": self.warmup_s,
            },
        }

    @classmethod
    def from_json_dict(cls, data: Mapping[str, Any]) -> RunMetrics:
        """Inverse of :meth:`to_json_dict`.

        Raises:
            ConfigError: A key is missing or malformed.
        """
        try:
            params = data["params"]
            return cls(
                scenario=data["scenario"],
                seed=data["seed"],
                duration_s=data["duration_s"],
                consoles=tuple(ConsoleMetrics.from_json_dict(c) for c in data["consoles"]),
                periods=tuple(
                    Period(p["t_start_s"], p["t_end_s"], p["primary"]) for p in data["periods"]
                ),
                peak_threshold_mdeg=params["peak_threshold_mdeg"],
                settle_fraction=params["settle_fraction"],
                warmup_s=params["warmup_s"],
            )
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"not a metrics document: {exc!r}") from exc


def _mean_mdeg(values_rad: FloatArray, mask: BoolArray) -> float | None:
    return float(values_rad[mask].mean() * RAD_TO_MDEG) if mask.any() else None


def _max_mdeg(values_rad: FloatArray, mask: BoolArray) -> float | None:
    return float(values_rad[mask].max() * RAD_TO_MDEG) if mask.any() else None


def _period_masks(t_s: FloatArray, periods: Sequence[Period]) -> list[BoolArray]:
    masks = []
    for i, p in enumerate(periods):
        last = i == len(periods) - 1
        end = (t_s <= p.t_end_s) if last else (t_s < p.t_end_s)
        masks.append((t_s >= p.t_start_s) & end)
    return masks


def _delay_ratio(ct: ConsoleTrace, t_from_s: float) -> float | None:
    loop_s = ct.tau_u_s + ct.tau_d_s
    keep = (ct.delay_t_s >= t_from_s) & np.isfinite(ct.tau_c_mean_s) & (loop_s > 0.0)
    return float(np.mean(ct.tau_c_mean_s[keep] / loop_s[keep])) if keep.any() else None


def _console_metrics(
    trace: FrozenTrace,
    ct: ConsoleTrace,
    *,
    t_from_s: float,
    threshold_mdeg: float,
    settle_fraction: float,
) -> ConsoleMetrics:
    t = trace.t_s
    scored = np.isfinite(ct.err_rad) & (t >= t_from_s)
    per_period = _period_masks(t, trace.periods)
    peaks = find_peaks(
        t[scored],
        ct.err_abs_rad[scored] * RAD_TO_MDEG,
        threshold_mdeg=threshold_mdeg,
        settle_fraction=settle_fraction,
    )
    settle = tuple(p.settle_time_s for p in peaks if p.settle_time_s is not None)
    naive = scored & np.isfinite(ct.err_naive_rad)
    noshare = scored & np.isfinite(ct.err_noshare_rad)
    return ConsoleMetrics(
        console=ct.console,
        r=_delay_ratio(ct, t_from_s),
        e_signed_mdeg=_mean_mdeg(ct.err_rad, scored),
        e_abs_mdeg=_mean_mdeg(ct.err_abs_rad, scored),
        e_ma_abs_mdeg=tuple(_mean_mdeg(ct.err_abs_rad, scored & m) for m in per_period),
        e_ma_signed_mdeg=tuple(_mean_mdeg(ct.err_rad, scored & m) for m in per_period),
        e_p_mdeg=_max_mdeg(ct.err_abs_rad, scored),
        t_p_s=float(np.mean(settle)) if settle else None,
        late=ct.counts["late"],
        rejected=ct.counts["rejected"],
        fused=ct.counts["fused"],
        sent=ct.counts["sent"],
        naive_e_signed_mdeg=_mean_mdeg(ct.err_naive_rad, naive),
        naive_e_abs_mdeg=_mean_mdeg(ct.err_naive_abs_rad, naive),
        naive_e_p_mdeg=_max_mdeg(ct.err_naive_abs_rad, naive),
        noshare_e_signed_mdeg=_mean_mdeg(ct.err_noshare_rad, noshare),
        noshare_e_abs_mdeg=_mean_mdeg(ct.err_noshare_abs_rad, noshare),
        noshare_e_p_mdeg=_max_mdeg(ct.err_noshare_abs_rad, noshare),
        n_samples=int(scored.sum()),
        n_peaks=len(peaks),
        n_peaks_unsettled=len(peaks) - len(settle),
        settle_times_s=settle,
    )


def compute_metrics(
    trace: FrozenTrace,
    *,
    peak_threshold_mdeg: float = DEFAULT_PEAK_THRESHOLD_MDEG,
    settle_fraction: float = DEFAULT_SETTLE_FRACTION,
    warmup_s: float = 0.0,
) -> RunMetrics:
    """Score a recorded run (definitions in the module docstring).

    Args:
        trace: The frozen trace.
        peak_threshold_mdeg: ``|e|`` above this is a peak [mdeg], > 0 (default 50).
        settle_fraction: A peak has settled below this fraction of its maximum
            (or below the threshold, whichever is higher), in ``[0, 1)`` (default 0.1).
        warmup_s: Leave out samples and delay observations before
            ``t[0] + warmup_s`` [s], >= 0 (default 0).

    Returns:
        The run's metrics, one entry per console in the trace's order.

    Raises:
        ConfigError: Bad parameters.
    """
    threshold = float(peak_threshold_mdeg)
    fraction = float(settle_fraction)
    warmup = float(warmup_s)
    check_peak_params(threshold, fraction)
    if not (math.isfinite(warmup) and warmup >= 0.0):
        raise ConfigError(f"warmup_s must be finite and >= 0 s, got {warmup_s!r}")
    t_from_s = (float(trace.t_s[0]) if trace.n_samples else 0.0) + warmup
    consoles = tuple(
        _console_metrics(
            trace,
            trace.console(cid),
            t_from_s=t_from_s,
            threshold_mdeg=threshold,
            settle_fraction=fraction,
        )
        for cid in trace.consoles
    )
    return RunMetrics(
        scenario=trace.scenario,
        seed=trace.seed,
        duration_s=trace.duration_s,
        consoles=consoles,
        periods=trace.periods,
        peak_threshold_mdeg=threshold,
        settle_fraction=fraction,
        warmup_s=warmup,
    )

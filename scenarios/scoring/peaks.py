"""Peaks of the prediction error and when they settle (the paper's ``E_p`` and ``t_p``).

A peak is an excursion: a maximal run of consecutive samples with ``|e|`` above a
threshold; it settles when ``|e|`` first drops below ``settle_fraction`` times its
maximum or below the threshold, whichever is higher (defaults and why in
:mod:`mmteleop.scenarios.scoring.metrics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mmteleop.errors import ConfigError

DEFAULT_PEAK_THRESHOLD_MDEG = 50.0
"""Level [mdeg] above which ``|e|`` is a peak (see the module docstring for why)."""

DEFAULT_SETTLE_FRACTION = 0.1
"""A peak has settled when ``|e|`` is back below this fraction of its maximum."""


@dataclass(frozen=True)
class Peak:
    """One excursion of ``|e|`` above the threshold.

    Attributes:
        t_peak_s: Time of the excursion's maximum [s].
        e_peak_mdeg: The maximum [mdeg].
        t_settle_s: When ``|e|`` dropped below the settle level [s]; ``None`` if
            it never did before the samples end.
    """

    t_peak_s: float
    e_peak_mdeg: float
    t_settle_s: float | None

    @property
    def settle_time_s(self) -> float | None:
        """``t_settle_s - t_peak_s`` [s], ``None`` if unsettled."""
        return None if self.t_settle_s is None else self.t_settle_s - self.t_peak_s


def find_peaks(
    t_s: npt.ArrayLike,
    e_abs_mdeg: npt.ArrayLike,
    *,
    threshold_mdeg: float = DEFAULT_PEAK_THRESHOLD_MDEG,
    settle_fraction: float = DEFAULT_SETTLE_FRACTION,
) -> tuple[Peak, ...]:
    """The excursions of ``e_abs_mdeg`` above ``threshold_mdeg`` and when each settled.

    Args:
        t_s: ``(n,)`` increasing sample times [s].
        e_abs_mdeg: ``(n,)`` absolute error at those times [mdeg], finite.
        threshold_mdeg: Peak level [mdeg], > 0.
        settle_fraction: Settle level as a fraction of the peak, in ``[0, 1)``.

    Returns:
        The peaks in time order.

    Raises:
        ConfigError: Bad parameters, shapes or non-finite values.
    """
    check_peak_params(threshold_mdeg, settle_fraction)
    t = np.asarray(t_s, dtype=np.float64)
    e = np.asarray(e_abs_mdeg, dtype=np.float64)
    if t.ndim != 1 or t.shape != e.shape:
        raise ConfigError(f"t_s and e_abs_mdeg must be 1-D of one length, got {t.shape}, {e.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e))):
        raise ConfigError("t_s and e_abs_mdeg must be finite")
    above = np.concatenate(([0], (e > threshold_mdeg).astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(above))
    peaks = []
    for start, end in zip(edges[0::2], edges[1::2], strict=True):
        k = int(start + np.argmax(e[start:end]))
        level = max(settle_fraction * e[k], threshold_mdeg)
        below = np.flatnonzero(e[k + 1 :] < level)
        t_settle: float | None = None
        if below.size:
            m = k + 1 + int(below[0])
            frac = (e[m - 1] - level) / (e[m - 1] - e[m])  # e[m-1] >= level > e[m]
            t_settle = float(t[m - 1] + frac * (t[m] - t[m - 1]))
        peaks.append(Peak(float(t[k]), float(e[k]), t_settle))
    return tuple(peaks)


def check_peak_params(threshold_mdeg: float, settle_fraction: float) -> None:
    if not (math.isfinite(threshold_mdeg) and threshold_mdeg > 0.0):
        raise ConfigError(f"peak_threshold_mdeg must be finite and > 0, got {threshold_mdeg!r}")
    if not (math.isfinite(settle_fraction) and 0.0 <= settle_fraction < 1.0):
        raise ConfigError(f"settle_fraction must be in [0, 1), got {settle_fraction!r}")

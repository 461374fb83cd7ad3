"""Planning helpers of a console: the bounded setpoint tracker and message builders."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from mmteleop.checks import FloatArray
from mmteleop.messages import Command


def make_command(index: int, q: FloatArray, t_e: float, t_s: float) -> Command:
    return Command(index=index, q=q.tolist(), t_e=t_e, t_s=t_s)


SPEED_FRAC = 0.5  # planned setpoints move at most at this fraction of the velocity limits
ACCEL_MAX = 2.0  # [rad/s^2] and accelerate at most this much


@njit(cache=True)
def _track_kernel(q, v, targets, vlim, dt, accel, speed_frac, out_q, out_v):  # pragma: no cover
    for k in range(targets.shape[0]):
        for j in range(q.shape[0]):
            e = targets[k, j] - q[j]
            ae = abs(e)
            want = min(min(speed_frac * vlim[j], math.sqrt(2.0 * accel * ae)), ae / dt)
            want = want if e >= 0 else -want
            dv = min(max(want - v[j], -accel * dt), accel * dt)
            v[j] += dv
            q[j] += v[j] * dt
            out_q[k, j] = q[j]
            out_v[k, j] = v[j]


def track_many(
    q: FloatArray, v: FloatArray, targets: FloatArray, vlim: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Velocity- and acceleration-bounded approach of a stream of targets.

    Each step moves towards its target no faster than ``SPEED_FRAC`` of the velocity
    limit and never faster than the braking curve ``sqrt(2 a |e|)``, so setpoints
    arrive without overshoot and the reference slope never jumps by more than
    ``ACCEL_MAX * dt`` (the arm's controller stays far from saturation).
    Returns the setpoints ``(n, nq)`` and their rates ``(n, nq)``.
    """
    out_q = np.empty_like(targets)
    out_v = np.empty_like(targets)
    _track_kernel(
        np.array(q, dtype=np.float64),
        np.array(v, dtype=np.float64),
        np.ascontiguousarray(targets, dtype=np.float64),
        np.asarray(vlim, dtype=np.float64),
        dt,
        ACCEL_MAX,
        SPEED_FRAC,
        out_q,
        out_v,
    )
    return out_q, out_v


def track(
    q: FloatArray, v: FloatArray, target: FloatArray, vlim: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """One step of :func:`track_many`."""
    out_q, out_v = track_many(q, v, np.asarray(target, dtype=np.float64)[None, :], vlim, dt)
    return out_q[0], out_v[0]


@dataclass
class PlanState:
    """Planning state of one commanded object."""

    next_tick: int | None = None  # next own tick to plan
    last_q: FloatArray | None = None  # last planned setpoint (None: restart from prediction)
    last_v: FloatArray | None = None
    seq_no: int = 0
    seq_index: int = 0


def rejected_ticks(
    seq_tick: Mapping[tuple[str, int], int], seq_id: str, index: int | None
) -> list[int]:
    """Ticks of a refused setpoint (``index``) or of a whole refused sequence (``None``)."""
    if index is not None:
        k = seq_tick.get((seq_id, index))
        return [] if k is None else [k]
    return [k for (sid, _), k in seq_tick.items() if sid == seq_id]

"""Numba kernels of the fast predictor (see :mod:`mmteleop.robot_model.predictor`).

Each kernel works on the predictor's segment arrays in place; they are tested
through :class:`mmteleop.robot_model.predictor.FastPredictor`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def anchor_kernel(
    seg_tick,
    seg_z,
    seg_r,
    seg_s,
    seg_goal,
    seg_ramp_end,
    seg_ramping,
    i,
    k,
    dt,
    q,
    dq,
    q_ref,
    dq_ref,
    q_goal,
    w,
    ramp_end,
    table,
    span,
    dev,
):  # pragma: no cover
    """Does the measured controller state match segment ``i`` at tick ``k``?

    If so, write the deviation ``z_measured - z_base(k)`` into ``dev`` and return True.
    """
    steps = k - seg_tick[i]
    nq = q.shape[0]
    for j in range(nq):
        r = seg_r[i, j] + seg_s[i, j] * (steps * dt)
        if abs(r - q_ref[j]) > 1e-9 or abs(seg_s[i, j] - dq_ref[j]) > 1e-9:
            return False
        if abs(seg_goal[i, j] - q_goal[j]) > 1e-12:
            return False
    if not (seg_ramp_end[i] == ramp_end or (not seg_ramping[i] and ramp_end <= k)):
        return False
    pw = _power(steps, table, span)
    for j in range(nq):
        z0, z1, z2 = seg_z[i, 0, j], seg_z[i, 1, j], seg_z[i, 2, j]
        zm = (q[j] - q_ref[j], dq[j] - dq_ref[j], w[j])
        for a in range(3):
            dev[a, j] = zm[a] - (pw[a, 0] * z0 + pw[a, 1] * z1 + pw[a, 2] * z2)
    return True


@njit(cache=True)
def _power(steps, table, span):  # pragma: no cover
    size = table.shape[0]
    hi, lo = steps // size, steps % size
    pw = table[lo].copy()
    tmp = np.empty((3, 3))
    for _ in range(hi):
        for a in range(3):
            for b in range(3):
                tmp[a, b] = span[a, 0] * pw[0, b] + span[a, 1] * pw[1, b] + span[a, 2] * pw[2, b]
        pw[:, :] = tmp
    return pw


@njit(cache=True)
def eval_kernel(
    seg_tick, seg_z, seg_r, seg_s, i, k, dt, dev, dev_tick, table, span, q_out, dq_out
):  # pragma: no cover
    """Predicted q, dq at tick ``k`` in segment ``i``, plus the propagated deviation."""
    steps = k - seg_tick[i]
    pa = _power(steps, table, span)
    pd = _power(k - dev_tick, table, span)
    for j in range(q_out.shape[0]):
        z0, z1, z2 = seg_z[i, 0, j], seg_z[i, 1, j], seg_z[i, 2, j]
        d0, d1, d2 = dev[0, j], dev[1, j], dev[2, j]
        e = (
            pa[0, 0] * z0
            + pa[0, 1] * z1
            + pa[0, 2] * z2
            + pd[0, 0] * d0
            + pd[0, 1] * d1
            + pd[0, 2] * d2
        )
        ed = (
            pa[1, 0] * z0
            + pa[1, 1] * z1
            + pa[1, 2] * z2
            + pd[1, 0] * d0
            + pd[1, 1] * d1
            + pd[1, 2] * d2
        )
        q_out[j] = seg_r[i, j] + seg_s[i, j] * (steps * dt) + e
        dq_out[j] = seg_s[i, j] + ed


@njit(cache=True)
def extend_kernel(
    tick,
    z,
    r,
    s,
    goal,
    ramp_end,
    ramping,
    n,
    next_sp,
    sched_ticks,
    sched_goals,
    vmax,
    period,
    dt,
    k_target,
    table,
    span,
):  # pragma: no cover  (numba; tested through FastPredictor)
    """Append segments from event to event until the next event is after ``k_target``.

    Returns ``(n, next_sp)``; stops early when the arrays are full.
    """
    nq = r.shape[1]
    size = table.shape[0]
    m = sched_ticks.shape[0]
    cap = tick.shape[0]
    pw = np.empty((3, 3))
    tmp = np.empty((3, 3))
    while n < cap:
        i = n - 1
        has_sp = next_sp < m
        t_sp = sched_ticks[next_sp] if has_sp else 0
        ev = -1
        if has_sp:
            ev = t_sp
        if ramping[i] and (ev < 0 or ramp_end[i] < ev):
            ev = ramp_end[i]
        if ev < 0 or ev > k_target:
            break
        steps = ev - tick[i]
        hi, lo = steps // size, steps % size
        pw[:, :] = table[lo]
        for _ in range(hi):
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = (
                        span[a, 0] * pw[0, b] + span[a, 1] * pw[1, b] + span[a, 2] * pw[2, b]
                    )
            pw[:, :] = tmp
        for j in range(nq):
            z0, z1, z2 = z[i, 0, j], z[i, 1, j], z[i, 2, j]
            z[n, 0, j] = pw[0, 0] * z0 + pw[0, 1] * z1 + pw[0, 2] * z2
            z[n, 1, j] = pw[1, 0] * z0 + pw[1, 1] * z1 + pw[1, 2] * z2
            z[n, 2, j] = pw[2, 0] * z0 + pw[2, 1] * z1 + pw[2, 2] * z2
            r[n, j] = r[i, j] + s[i, j] * (steps * dt)
            s[n, j] = s[i, j]
            goal[n, j] = goal[i, j]
        tick[n] = ev
        ramp_end[n] = ramp_end[i]
        ramping[n] = ramping[i]
        if has_sp and t_sp == ev:
            while next_sp < m and sched_ticks[next_sp] == ev:
                need = 0.0
                for j in range(nq):
                    need = max(need, abs(sched_goals[next_sp, j] - r[n, j]) / vmax[j])
                n_r = max(period, math.ceil(need / dt - 1e-9))
                for j in range(nq):
                    s_new = (sched_goals[next_sp, j] - r[n, j]) / (n_r * dt)
                    z[n, 1, j] += s[n, j] - s_new
                    s[n, j] = s_new
                    goal[n, j] = sched_goals[next_sp, j]
                ramp_end[n] = ev + n_r
                ramping[n] = True
                next_sp += 1
        else:  # ramp end: the reference lands exactly on the goal
            for j in range(nq):
                z[n, 0, j] += r[n, j] - goal[n, j]
                z[n, 1, j] += s[n, j]
                r[n, j] = goal[n, j]
                s[n, j] = 0.0
            ramping[n] = False
        n += 1
    return n, next_sp

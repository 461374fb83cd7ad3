"""The arm's on-board joint controller: setpoint ramps and inverse-dynamics PD.

Theory of operation
-------------------
A setpoint applied at tick ``k_E`` starts a linear ramp of the reference ``r`` from
its current value to the setpoint's target ``g`` over ``n`` ticks, where ``n`` is the
command period (50 ms) stretched, if needed, so that no joint's ramp speed exceeds
its velocity limit. When the ramp ends, ``r = g`` and the slope ``s = 0`` (hold).

The torque law is PD (plus an optional integral term) with gravity/inertia
compensation from the *nominal* model::

    a_des = Kp (r - q) + Kd (s - dq) + Ki w,     w_{k+1} = w_k + (r_k - q_k) dt
    tau   = RNEA_nom(q, dq, a_des) + f_nom(dq)          (saturated at the effort limits)

with ``f(dq) = viscous * dq + coulomb * tanh(dq / eps)``. ``eps`` (0.05 rad/s) is
chosen so that over-compensating a smaller true Coulomb friction (the default 30 %
mismatch) cannot create negative damping larger than the controller's ``Kd`` on
the light wrist joints; with 0.01 rad/s the wrist hunted in a slow limit cycle.
The integral term removes
the steady offset that a gravity or friction mismatch would leave (a real arm reaches
its setpoints). On the nominal model the law cancels the dynamics exactly, so in
error coordinates ``z = [q - r, dq - s, w]`` each joint obeys the linear recurrence
``z_{k+1} = A z_k`` inside a ramp or hold (semi-implicit Euler), see
:func:`error_transition`. The fast predictor builds on that.

The numba kernels below are the per-tick arithmetic of the plant; Pinocchio does the
dynamics between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError

COULOMB_EPS = 0.05  # [rad/s] velocity scale of the smoothed Coulomb friction (see module doc)

# Rows of the plant's state matrix X (shape (N_X, nq)).
XQ, XV, XR, XS, XA, XTAU, XGOAL, XCMD, XW = range(9)
N_X = 9
# Rows of the plant's parameter matrix P (shape (N_P, nq)).
PKP, PKD, PFVN, PFCN, PFVT, PFCT, PLIM, PLO, PHI, PTOLQ, PTOLV, PKI = range(12)
N_P = 12


@dataclass(frozen=True)
class Gains:
    """Joint gains of the inverse-dynamics controller (same for every joint).

    With ``integral`` the closed loop has a triple pole at ``-omega_n``
    (``Kp = 3 w^2, Kd = 3 w, Ki = w^3``); without, a PD with damping ``zeta``.
    """

    omega_n: float = 30.0  # [rad/s] closed-loop natural frequency
    zeta: float = 1.0  # damping ratio (PD only)
    integral: bool = True

    def __post_init__(self) -> None:
        if not (0.0 < self.omega_n <= 200.0) or not math.isfinite(self.omega_n):
            raise ConfigError(f"gains.omega_n must be in (0, 200] rad/s, got {self.omega_n!r}")
        if not (0.0 < self.zeta <= 5.0):
            raise ConfigError(f"gains.zeta must be in (0, 5], got {self.zeta!r}")

    @property
    def kp(self) -> float:
        """[1/s^2]"""
        w = self.omega_n
        return 3.0 * w * w if self.integral else w * w

    @property
    def kd(self) -> float:
        """[1/s]"""
        return 3.0 * self.omega_n if self.integral else 2.0 * self.zeta * self.omega_n

    @property
    def ki(self) -> float:
        """[1/s^3]"""
        return self.omega_n**3 if self.integral else 0.0


def error_transition(gains: Gains, dt: float) -> FloatArray:
    """One-tick transition ``A`` (3x3) of the nominal error dynamics ``z = [e, e_dot, w]``."""
    kp, kd, ki = gains.kp, gains.kd, gains.ki
    a = np.array(
        [
            [1.0 - kp * dt * dt, dt - kd * dt * dt, ki * dt * dt],
            [-kp * dt, 1.0 - kd * dt, ki * dt],
            [-dt, 0.0, 1.0],
        ]
    )
    return readonly(a)


def ramp_ticks(
    r: FloatArray, goal: FloatArray, vmax: FloatArray, period_ticks: int, dt: float
) -> int:
    """Ticks a ramp from ``r`` to ``goal`` takes: the period, stretched to respect ``vmax``."""
    # Per joint |goal - r| / vmax, in Python floats: the same IEEE operations as numpy's,
    # without the cost of a reduction over a few joints.
    rows = zip(goal.tolist(), r.tolist(), vmax.tolist(), strict=True)
    need = max(abs(g - x) / v for g, x, v in rows) / dt
    return max(period_ticks, math.ceil(need - 1e-9))


@njit(cache=True)
def torque_kernel(tau_c: FloatArray, x: FloatArray, p: FloatArray) -> None:  # pragma: no cover
    """Add friction compensation, saturate, subtract the true friction."""
    for i in range(x.shape[1]):
        v = x[1, i]
        th = math.tanh(v / COULOMB_EPS)
        u = tau_c[i] + p[2, i] * v + p[3, i] * th
        if u > p[6, i]:
            u = p[6, i]
        elif u < -p[6, i]:
            u = -p[6, i]
        x[7, i] = u
        x[5, i] = u - p[4, i] * v - p[5, i] * th


@njit(cache=True)
def integrate_kernel(
    ddq: FloatArray, x: FloatArray, p: FloatArray, dt: float
) -> bool:  # pragma: no cover
    """Semi-implicit Euler, joint limits, reference ramp, next ``a_des``; returns 'stable'."""
    stable = True
    for i in range(x.shape[1]):
        w = x[8, i] + (x[2, i] - x[0, i]) * dt
        x[8, i] = w
        v = x[1, i] + ddq[i] * dt
        q = x[0, i] + v * dt
        if q < p[7, i]:
            q = p[7, i]
            v = max(v, 0.0)
        elif q > p[8, i]:
            q = p[8, i]
            v = min(v, 0.0)
        x[0, i] = q
        x[1, i] = v
        r = x[2, i] + x[3, i] * dt
        x[2, i] = r
        x[4, i] = p[0, i] * (r - q) + p[1, i] * (x[3, i] - v) + p[11, i] * w
        if abs(q - x[6, i]) > p[9, i] or abs(v) > p[10, i] or x[3, i] != 0.0:
            stable = False
    return stable


@njit(cache=True)
def set_reference_kernel(
    x: FloatArray, p: FloatArray, r: FloatArray, s: FloatArray
) -> None:  # pragma: no cover
    """Set reference and slope, recompute ``a_des`` for the current state."""
    for i in range(x.shape[1]):
        x[2, i] = r[i]
        x[3, i] = s[i]
        x[4, i] = p[0, i] * (r[i] - x[0, i]) + p[1, i] * (s[i] - x[1, i]) + p[11, i] * x[8, i]


@njit(cache=True)
def observe_kernel(
    q_m: FloatArray, v_m: FloatArray, x: FloatArray, p: FloatArray, dt: float
) -> bool:  # pragma: no cover
    """:func:`integrate_kernel` for an arm another engine integrates: the same controller
    update (integral, reference ramp, next ``a_des``, 'stable') from the engine's new
    joint state ``(q_m, v_m)`` instead of a semi-implicit Euler step of its own."""
    stable = True
    for i in range(x.shape[1]):
        w = x[8, i] + (x[2, i] - x[0, i]) * dt
        x[8, i] = w
        q = q_m[i]
        v = v_m[i]
        x[0, i] = q
        x[1, i] = v
        r = x[2, i] + x[3, i] * dt
        x[2, i] = r
        x[4, i] = p[0, i] * (r - q) + p[1, i] * (x[3, i] - v) + p[11, i] * w
        if abs(q - x[6, i]) > p[9, i] or abs(v) > p[10, i] or x[3, i] != 0.0:
            stable = False
    return stable

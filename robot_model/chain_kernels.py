"""Rigid-body dynamics of a serial chain of revolute joints in numba: RNEA, ABA, plant ticks.

The plant steps the arm at 1 kHz; calling Pinocchio from a Python loop costs more in
call overhead than in arithmetic. :func:`robot_model.chain.chain_arrays` copies what
the dynamics need out of a ``pinocchio.Model`` once, and the kernels here run
Featherstone's recursive algorithms on those arrays, so the whole tick loop of the
plant lives in one numba kernel (:func:`run_ticks_kernel`). Scope, conventions
(Pinocchio's) and the data layout are in :mod:`robot_model.chain`.

Algorithms
----------
RNEA: a forward pass computes each link's velocity ``v_i = X v_{i-1} + S qd_i``,
acceleration ``a_i = X a_{i-1} + S qdd_i + v_i x S qd_i`` and net force
``f_i = I_i a_i + v_i x* I_i v_i``; a backward pass accumulates the forces towards
the base and projects them, ``tau_i = S^T f_i + armature_i qdd_i``.

ABA: pass 1 as RNEA's velocities, plus the bias acceleration ``c_i = v_i x S qd_i``
and bias force ``pA_i = v_i x* I_i v_i``; pass 2 (towards the base) builds the
articulated inertias ``IA_i`` and bias forces, with ``U = IA S``,
``D = S^T U + armature``, ``u = tau - S^T pA`` and passes ``IA - U U^T / D`` and
``pA + IA^a c + U u / D`` to the parent; pass 3 (outwards) gives
``qdd_i = (u_i - U_i^T a_i) / D_i`` with ``a_i = X a_{i-1} + c_i``. The parent
transform of an articulated inertia is done blockwise: rotate the three 3x3 blocks
(``R A R^T``), then shift by ``p`` with cross products.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop.checks import FloatArray
from robot_model._chain_aba import _aba_core
from robot_model._chain_ops import N_WORK, W_CS, W_F, _cos_sin, _cross, _rot, _rot_t, _rotations
from robot_model.chain import T_ARM, T_E, T_H, T_IO, T_M, T_P
from robot_model.controller import XA, XQ, XTAU, XV, integrate_kernel, torque_kernel


@njit(cache=True)
def _rnea_core(
    tab: FloatArray, g: FloatArray, v: FloatArray, a: FloatArray, tau: FloatArray, w: FloatArray
) -> None:  # pragma: no cover
    """RNEA into ``tau``; ``w`` holds cos/sin of q (W_CS) on entry, is scratch otherwise."""
    n = tab.shape[0]
    _rotations(tab, w)
    # Running velocity (vl, vw) and acceleration (al, aw) of the parent link.
    vlx = vly = vlz = vwx = vwy = vwz = 0.0
    alx, aly, alz = -g[0], -g[1], -g[2]
    awx = awy = awz = 0.0
    for i in range(n):
        px, py, pz = tab[i, T_P], tab[i, T_P + 1], tab[i, T_P + 2]
        ex, ey, ez = tab[i, T_E], tab[i, T_E + 1], tab[i, T_E + 2]
        # v_i = liMi^-1 v_parent + S qd
        tx, ty, tz = _cross(px, py, pz, vwx, vwy, vwz)
        vlx, vly, vlz = _rot_t(w, i, vlx - tx, vly - ty, vlz - tz)
        vwx, vwy, vwz = _rot_t(w, i, vwx, vwy, vwz)
        sx, sy, sz = ex * v[i], ey * v[i], ez * v[i]
        vwx += sx
        vwy += sy
        vwz += sz
        # a_i = liMi^-1 a_parent + S qdd + v_i x S qd
        tx, ty, tz = _cross(px, py, pz, awx, awy, awz)
        alx, aly, alz = _rot_t(w, i, alx - tx, aly - ty, alz - tz)
        awx, awy, awz = _rot_t(w, i, awx, awy, awz)
        tx, ty, tz = _cross(vlx, vly, vlz, sx, sy, sz)
        alx += tx
        aly += ty
        alz += tz
        tx, ty, tz = _cross(vwx, vwy, vwz, sx, sy, sz)
        awx += tx + ex * a[i]
        awy += ty + ey * a[i]
        awz += tz + ez * a[i]
        # f_i = I a + v x* (I v), I = [[m, -[h]x], [[h]x, Io]]
        m = tab[i, T_M]
        hx, hy, hz = tab[i, T_H], tab[i, T_H + 1], tab[i, T_H + 2]
        o = T_IO
        tx, ty, tz = _cross(hx, hy, hz, vwx, vwy, vwz)
        ilx, ily, ilz = m * vlx - tx, m * vly - ty, m * vlz - tz  # (I v) linear
        tx, ty, tz = _cross(hx, hy, hz, vlx, vly, vlz)
        iax = tx + tab[i, o] * vwx + tab[i, o + 1] * vwy + tab[i, o + 2] * vwz
        iay = ty + tab[i, o + 3] * vwx + tab[i, o + 4] * vwy + tab[i, o + 5] * vwz
        iaz = tz + tab[i, o + 6] * vwx + tab[i, o + 7] * vwy + tab[i, o + 8] * vwz
        tx, ty, tz = _cross(hx, hy, hz, awx, awy, awz)
        flx, fly, flz = m * alx - tx, m * aly - ty, m * alz - tz  # (I a) linear
        tx, ty, tz = _cross(hx, hy, hz, alx, aly, alz)
        fax = tx + tab[i, o] * awx + tab[i, o + 1] * awy + tab[i, o + 2] * awz
        fay = ty + tab[i, o + 3] * awx + tab[i, o + 4] * awy + tab[i, o + 5] * awz
        faz = tz + tab[i, o + 6] * awx + tab[i, o + 7] * awy + tab[i, o + 8] * awz
        tx, ty, tz = _cross(vwx, vwy, vwz, ilx, ily, ilz)
        w[i, W_F] = flx + tx
        w[i, W_F + 1] = fly + ty
        w[i, W_F + 2] = flz + tz
        tx, ty, tz = _cross(vwx, vwy, vwz, iax, iay, iaz)
        ux, uy, uz = _cross(vlx, vly, vlz, ilx, ily, ilz)
        w[i, W_F + 3] = fax + tx + ux
        w[i, W_F + 4] = fay + ty + uy
        w[i, W_F + 5] = faz + tz + uz
    # Backward: accumulate the child's force (fl, fa), expressed in the current frame.
    flx = fly = flz = fax = fay = faz = 0.0
    for i in range(n - 1, -1, -1):
        flx += w[i, W_F]
        fly += w[i, W_F + 1]
        flz += w[i, W_F + 2]
        fax += w[i, W_F + 3]
        fay += w[i, W_F + 4]
        faz += w[i, W_F + 5]
        tau[i] = (tab[i, T_E] * fax + tab[i, T_E + 1] * fay + tab[i, T_E + 2] * faz) + tab[
            i, T_ARM
        ] * a[i]
        if i > 0:
            flx, fly, flz = _rot(w, i, flx, fly, flz)
            fax, fay, faz = _rot(w, i, fax, fay, faz)
            tx, ty, tz = _cross(tab[i, T_P], tab[i, T_P + 1], tab[i, T_P + 2], flx, fly, flz)
            fax += tx
            fay += ty
            faz += tz


@njit(cache=True)
def rnea_kernel(
    tab: FloatArray, g: FloatArray, q: FloatArray, v: FloatArray, a: FloatArray
) -> FloatArray:  # pragma: no cover
    """Inverse dynamics, as ``pin.rnea``: ``tau = (M(q) + diag(armature)) a + C(q, v) v + g(q)``.

    ``M`` is the rigid-body mass matrix; ``tab``/``g`` are ``Chain.table``/``Chain.gravity``.
    """
    w = np.empty((tab.shape[0], N_WORK))
    tau = np.empty(tab.shape[0])
    _cos_sin(q, w)
    _rnea_core(tab, g, v, a, tau, w)
    return tau


@njit(cache=True)
def rnea_many_kernel(
    tab: FloatArray, g: FloatArray, q: FloatArray, v: FloatArray, a: FloatArray
) -> FloatArray:  # pragma: no cover
    """:func:`rnea_kernel` for each row of ``q``, ``v``, ``a`` (shape ``(n, nq)``)."""
    nq = tab.shape[0]
    w = np.empty((nq, N_WORK))
    tau = np.empty((q.shape[0], nq))
    for k in range(q.shape[0]):
        _cos_sin(q[k], w)
        _rnea_core(tab, g, v[k], a[k], tau[k], w)
    return tau


@njit(cache=True)
def aba_kernel(
    tab: FloatArray, g: FloatArray, q: FloatArray, v: FloatArray, tau: FloatArray
) -> FloatArray:  # pragma: no cover
    """Forward dynamics, as ``pin.aba``: ``ddq = (M(q) + diag(armature))^-1 (tau - C v - g)``."""
    w = np.empty((tab.shape[0], N_WORK))
    ddq = np.empty(tab.shape[0])
    _cos_sin(q, w)
    _aba_core(tab, g, v, tau, ddq, w)
    return ddq


@njit(cache=True)
def run_ticks_kernel(
    tab_nom: FloatArray,
    g_nom: FloatArray,
    tab_true: FloatArray,
    g_true: FloatArray,
    x: FloatArray,
    p: FloatArray,
    dt: float,
    n: int,
    stop_when_stable: bool,
) -> tuple[int, bool]:  # pragma: no cover
    """Up to ``n`` plant ticks; returns ``(ticks done, stopped because stable)``.

    Per tick, exactly the plant's Pinocchio loop: ``torque_kernel`` on the nominal
    RNEA of ``(q, v, a_des)``, then ``integrate_kernel`` on the true ABA of
    ``(q, v, tau)``; with ``stop_when_stable`` it stops after the first stable tick.
    ``x`` and ``p`` are the controller's state and parameter matrices.
    """
    nq = x.shape[1]
    w_nom = np.empty((nq, N_WORK))
    w_true = np.empty((nq, N_WORK))
    tau_c = np.empty(nq)
    ddq = np.empty(nq)
    q, v, a, tau = x[XQ], x[XV], x[XA], x[XTAU]
    for k in range(n):
        _cos_sin(q, w_nom)
        for i in range(nq):
            w_true[i, W_CS] = w_nom[i, W_CS]
            w_true[i, W_CS + 1] = w_nom[i, W_CS + 1]
        _rnea_core(tab_nom, g_nom, v, a, tau_c, w_nom)
        torque_kernel(tau_c, x, p)
        _aba_core(tab_true, g_true, v, tau, ddq, w_true)
        if integrate_kernel(ddq, x, p, dt) and stop_when_stable:
            return k + 1, True
    return n, False

"""Rigid-body dynamics of a serial chain of revolute joints in numba: RNEA, ABA, plant ticks.

The plant steps the arm at 1 kHz; calling Pinocchio from a Python loop costs more in
call overhead than in arithmetic. :func:`mmteleop.robot_model.chain.chain_arrays` copies what
the dynamics need out of a ``pinocchio.Model`` once, and the kernels here run
Featherstone's recursive algorithms on those arrays, so the whole tick loop of the
plant lives in one numba kernel (:func:`run_ticks_kernel`). Scope, conventions
(Pinocchio's) and the data layout are in :mod:`mmteleop.robot_model.chain`.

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
(``R A R^T``), then shift by ``p`` with cross products; only the upper triangle of the
symmetric 6x6 articulated inertia is kept.

This module is longer than the others on purpose: numba compiles each kernel with
the helpers it calls, and keeping the kernels, their scratch layout and their
spatial-algebra helpers in one module keeps those helpers private to it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mmteleop.checks import FloatArray
from mmteleop.robot_model.chain import T_ARM, T_E, T_H, T_IO, T_K0, T_K1, T_K2, T_M, T_P
from mmteleop.robot_model.controller import XA, XQ, XTAU, XV, integrate_kernel, torque_kernel

# -- scratch layout and spatial-algebra helpers ------------------------------------------

# Columns of a kernel's scratch array (shape (nq, N_WORK)).
W_R = 0  # (9) child-to-parent rotation R(q)
W_V = 9  # (6) link velocity
W_C = 15  # (6) ABA: bias acceleration v x S qd
W_F = 21  # (6) RNEA: link force; ABA: articulated bias force
W_IA = 27  # (36) ABA: articulated inertia, row-major 6x6, upper triangle only
W_U = 63  # (6) ABA: U = IA S
W_DINV = 69  # (1) ABA: 1 / D
W_UU = 70  # (1) ABA: u = tau - S^T pA
W_CS = 71  # (2) cos q, sin q
N_WORK = 73


@njit(cache=True)
def _cross(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float]:  # pragma: no cover
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True)
def _rot(
    w: FloatArray, i: int, x: float, y: float, z: float
) -> tuple[float, float, float]:  # pragma: no cover
    """``R_i (x, y, z)``, R_i in ``w[i, W_R:]``."""
    return (
        w[i, 0] * x + w[i, 1] * y + w[i, 2] * z,
        w[i, 3] * x + w[i, 4] * y + w[i, 5] * z,
        w[i, 6] * x + w[i, 7] * y + w[i, 8] * z,
    )


@njit(cache=True)
def _rot_t(
    w: FloatArray, i: int, x: float, y: float, z: float
) -> tuple[float, float, float]:  # pragma: no cover
    """``R_i^T (x, y, z)``."""
    return (
        w[i, 0] * x + w[i, 3] * y + w[i, 6] * z,
        w[i, 1] * x + w[i, 4] * y + w[i, 7] * z,
        w[i, 2] * x + w[i, 5] * y + w[i, 8] * z,
    )


@njit(cache=True)
def _cos_sin(q: FloatArray, w: FloatArray) -> None:  # pragma: no cover
    for i in range(q.shape[0]):
        w[i, W_CS] = math.cos(q[i])
        w[i, W_CS + 1] = math.sin(q[i])


@njit(cache=True)
def _rotations(tab: FloatArray, w: FloatArray) -> None:  # pragma: no cover
    """``R_i = K0 + cos q K1 + sin q K2`` from the cos/sin already in ``w``."""
    for i in range(tab.shape[0]):
        c = w[i, W_CS]
        s = w[i, W_CS + 1]
        for k in range(9):
            w[i, W_R + k] = tab[i, T_K0 + k] + c * tab[i, T_K1 + k] + s * tab[i, T_K2 + k]


# -- the articulated-body algorithm ---------------------------------------------------------


@njit(cache=True)
def _rot_sym(
    r: tuple[float, ...], a: tuple[float, float, float, float, float, float]
) -> tuple[float, float, float, float, float, float]:  # pragma: no cover
    """``R A R^T`` for symmetric ``A``; both as upper triangles ``(00, 01, 02, 11, 12, 22)``."""
    a00, a01, a02, a11, a12, a22 = a
    # T = R A
    t00 = r[0] * a00 + r[1] * a01 + r[2] * a02
    t01 = r[0] * a01 + r[1] * a11 + r[2] * a12
    t02 = r[0] * a02 + r[1] * a12 + r[2] * a22
    t10 = r[3] * a00 + r[4] * a01 + r[5] * a02
    t11 = r[3] * a01 + r[4] * a11 + r[5] * a12
    t12 = r[3] * a02 + r[4] * a12 + r[5] * a22
    t20 = r[6] * a00 + r[7] * a01 + r[8] * a02
    t21 = r[6] * a01 + r[7] * a11 + r[8] * a12
    t22 = r[6] * a02 + r[7] * a12 + r[8] * a22
    return (
        t00 * r[0] + t01 * r[1] + t02 * r[2],
        t00 * r[3] + t01 * r[4] + t02 * r[5],
        t00 * r[6] + t01 * r[7] + t02 * r[8],
        t10 * r[3] + t11 * r[4] + t12 * r[5],
        t10 * r[6] + t11 * r[7] + t12 * r[8],
        t20 * r[6] + t21 * r[7] + t22 * r[8],
    )


@njit(cache=True)
def _rot_gen(r: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:  # pragma: no cover
    """``R B R^T`` for a general 3x3 ``B``, row-major 9-tuples."""
    t00 = r[0] * b[0] + r[1] * b[3] + r[2] * b[6]
    t01 = r[0] * b[1] + r[1] * b[4] + r[2] * b[7]
    t02 = r[0] * b[2] + r[1] * b[5] + r[2] * b[8]
    t10 = r[3] * b[0] + r[4] * b[3] + r[5] * b[6]
    t11 = r[3] * b[1] + r[4] * b[4] + r[5] * b[7]
    t12 = r[3] * b[2] + r[4] * b[5] + r[5] * b[8]
    t20 = r[6] * b[0] + r[7] * b[3] + r[8] * b[6]
    t21 = r[6] * b[1] + r[7] * b[4] + r[8] * b[7]
    t22 = r[6] * b[2] + r[7] * b[5] + r[8] * b[8]
    return (
        t00 * r[0] + t01 * r[1] + t02 * r[2],
        t00 * r[3] + t01 * r[4] + t02 * r[5],
        t00 * r[6] + t01 * r[7] + t02 * r[8],
        t10 * r[0] + t11 * r[1] + t12 * r[2],
        t10 * r[3] + t11 * r[4] + t12 * r[5],
        t10 * r[6] + t11 * r[7] + t12 * r[8],
        t20 * r[0] + t21 * r[1] + t22 * r[2],
        t20 * r[3] + t21 * r[4] + t22 * r[5],
        t20 * r[6] + t21 * r[7] + t22 * r[8],
    )


@njit(cache=True)
def _aba_core(
    tab: FloatArray, g: FloatArray, v: FloatArray, tau: FloatArray, ddq: FloatArray, w: FloatArray
) -> None:  # pragma: no cover
    """ABA into ``ddq``; ``w`` holds cos/sin of q (W_CS) on entry, is scratch otherwise.

    The articulated inertias are symmetric; only the upper triangle of each 6x6
    (``w[i, W_IA + 6 r + c]``, ``c >= r``) is kept.
    """
    n = tab.shape[0]
    _rotations(tab, w)
    b = W_IA
    # Pass 1 (outwards): velocities, bias accelerations and forces, link inertias.
    vlx = vly = vlz = vwx = vwy = vwz = 0.0
    for i in range(n):
        px, py, pz = tab[i, T_P], tab[i, T_P + 1], tab[i, T_P + 2]
        tx, ty, tz = _cross(px, py, pz, vwx, vwy, vwz)
        vlx, vly, vlz = _rot_t(w, i, vlx - tx, vly - ty, vlz - tz)
        vwx, vwy, vwz = _rot_t(w, i, vwx, vwy, vwz)
        sx, sy, sz = tab[i, T_E] * v[i], tab[i, T_E + 1] * v[i], tab[i, T_E + 2] * v[i]
        vwx += sx
        vwy += sy
        vwz += sz
        w[i, W_V] = vlx
        w[i, W_V + 1] = vly
        w[i, W_V + 2] = vlz
        w[i, W_V + 3] = vwx
        w[i, W_V + 4] = vwy
        w[i, W_V + 5] = vwz
        tx, ty, tz = _cross(vlx, vly, vlz, sx, sy, sz)
        w[i, W_C] = tx
        w[i, W_C + 1] = ty
        w[i, W_C + 2] = tz
        tx, ty, tz = _cross(vwx, vwy, vwz, sx, sy, sz)
        w[i, W_C + 3] = tx
        w[i, W_C + 4] = ty
        w[i, W_C + 5] = tz
        m = tab[i, T_M]
        hx, hy, hz = tab[i, T_H], tab[i, T_H + 1], tab[i, T_H + 2]
        o = T_IO
        tx, ty, tz = _cross(hx, hy, hz, vwx, vwy, vwz)
        ilx, ily, ilz = m * vlx - tx, m * vly - ty, m * vlz - tz
        tx, ty, tz = _cross(hx, hy, hz, vlx, vly, vlz)
        iax = tx + tab[i, o] * vwx + tab[i, o + 1] * vwy + tab[i, o + 2] * vwz
        iay = ty + tab[i, o + 3] * vwx + tab[i, o + 4] * vwy + tab[i, o + 5] * vwz
        iaz = tz + tab[i, o + 6] * vwx + tab[i, o + 7] * vwy + tab[i, o + 8] * vwz
        tx, ty, tz = _cross(vwx, vwy, vwz, ilx, ily, ilz)
        w[i, W_F] = tx
        w[i, W_F + 1] = ty
        w[i, W_F + 2] = tz
        tx, ty, tz = _cross(vwx, vwy, vwz, iax, iay, iaz)
        ux, uy, uz = _cross(vlx, vly, vlz, ilx, ily, ilz)
        w[i, W_F + 3] = tx + ux
        w[i, W_F + 4] = ty + uy
        w[i, W_F + 5] = tz + uz
        # IA_i = I_i = [[m 1, -[h]x], [[h]x, Io]] (upper triangle)
        w[i, b] = m
        w[i, b + 1] = 0.0
        w[i, b + 2] = 0.0
        w[i, b + 7] = m
        w[i, b + 8] = 0.0
        w[i, b + 14] = m
        w[i, b + 3] = 0.0
        w[i, b + 4] = hz
        w[i, b + 5] = -hy
        w[i, b + 9] = -hz
        w[i, b + 10] = 0.0
        w[i, b + 11] = hx
        w[i, b + 15] = hy
        w[i, b + 16] = -hx
        w[i, b + 17] = 0.0
        w[i, b + 21] = tab[i, o]
        w[i, b + 22] = tab[i, o + 1]
        w[i, b + 23] = tab[i, o + 2]
        w[i, b + 28] = tab[i, o + 4]
        w[i, b + 29] = tab[i, o + 5]
        w[i, b + 35] = tab[i, o + 8]
    # Pass 2 (inwards): articulated inertias IA = [[A, B], [B^T, C]] and bias forces.
    for i in range(n - 1, -1, -1):
        ex, ey, ez = tab[i, T_E], tab[i, T_E + 1], tab[i, T_E + 2]
        a00, a01, a02 = w[i, b], w[i, b + 1], w[i, b + 2]
        a11, a12, a22 = w[i, b + 7], w[i, b + 8], w[i, b + 14]
        b00, b01, b02 = w[i, b + 3], w[i, b + 4], w[i, b + 5]
        b10, b11, b12 = w[i, b + 9], w[i, b + 10], w[i, b + 11]
        b20, b21, b22 = w[i, b + 15], w[i, b + 16], w[i, b + 17]
        c00, c01, c02 = w[i, b + 21], w[i, b + 22], w[i, b + 23]
        c11, c12, c22 = w[i, b + 28], w[i, b + 29], w[i, b + 35]
        # U = IA S = [B e; C e], D = S^T U + armature, u = tau - S^T pA
        u0 = b00 * ex + b01 * ey + b02 * ez
        u1 = b10 * ex + b11 * ey + b12 * ez
        u2 = b20 * ex + b21 * ey + b22 * ez
        u3 = c00 * ex + c01 * ey + c02 * ez
        u4 = c01 * ex + c11 * ey + c12 * ez
        u5 = c02 * ex + c12 * ey + c22 * ez
        f0, f1, f2 = w[i, W_F], w[i, W_F + 1], w[i, W_F + 2]
        f3, f4, f5 = w[i, W_F + 3], w[i, W_F + 4], w[i, W_F + 5]
        dinv = 1.0 / (ex * u3 + ey * u4 + ez * u5 + tab[i, T_ARM])
        uu = tau[i] - (ex * f3 + ey * f4 + ez * f5)
        w[i, W_U] = u0
        w[i, W_U + 1] = u1
        w[i, W_U + 2] = u2
        w[i, W_U + 3] = u3
        w[i, W_U + 4] = u4
        w[i, W_U + 5] = u5
        w[i, W_DINV] = dinv
        w[i, W_UU] = uu
        if i == 0:
            break
        # IA^a = IA - U U^T / D
        d0, d1, d2, d3, d4, d5 = u0 * dinv, u1 * dinv, u2 * dinv, u3 * dinv, u4 * dinv, u5 * dinv
        a00 -= d0 * u0
        a01 -= d0 * u1
        a02 -= d0 * u2
        a11 -= d1 * u1
        a12 -= d1 * u2
        a22 -= d2 * u2
        b00 -= d0 * u3
        b01 -= d0 * u4
        b02 -= d0 * u5
        b10 -= d1 * u3
        b11 -= d1 * u4
        b12 -= d1 * u5
        b20 -= d2 * u3
        b21 -= d2 * u4
        b22 -= d2 * u5
        c00 -= d3 * u3
        c01 -= d3 * u4
        c02 -= d3 * u5
        c11 -= d4 * u4
        c12 -= d4 * u5
        c22 -= d5 * u5
        # pa = pA + IA^a c + U u / D
        s0, s1, s2 = w[i, W_C], w[i, W_C + 1], w[i, W_C + 2]
        s3, s4, s5 = w[i, W_C + 3], w[i, W_C + 4], w[i, W_C + 5]
        k = dinv * uu
        h0 = f0 + a00 * s0 + a01 * s1 + a02 * s2 + b00 * s3 + b01 * s4 + b02 * s5 + u0 * k
        h1 = f1 + a01 * s0 + a11 * s1 + a12 * s2 + b10 * s3 + b11 * s4 + b12 * s5 + u1 * k
        h2 = f2 + a02 * s0 + a12 * s1 + a22 * s2 + b20 * s3 + b21 * s4 + b22 * s5 + u2 * k
        h3 = f3 + b00 * s0 + b10 * s1 + b20 * s2 + c00 * s3 + c01 * s4 + c02 * s5 + u3 * k
        h4 = f4 + b01 * s0 + b11 * s1 + b21 * s2 + c01 * s3 + c11 * s4 + c12 * s5 + u4 * k
        h5 = f5 + b02 * s0 + b12 * s1 + b22 * s2 + c02 * s3 + c12 * s4 + c22 * s5 + u5 * k
        # To the parent (liMi.act): forces f' = R f, n' = R n + p x f'; inertia
        # rotated blockwise, A1 = R A R^T etc., then shifted by P = [p]x:
        # A' = A1, B' = B1 - A1 P, C' = C1 + P B' + (P B1)^T.
        j = i - 1
        px, py, pz = tab[i, T_P], tab[i, T_P + 1], tab[i, T_P + 2]
        flx, fly, flz = _rot(w, i, h0, h1, h2)
        fax, fay, faz = _rot(w, i, h3, h4, h5)
        tx, ty, tz = _cross(px, py, pz, flx, fly, flz)
        w[j, W_F] += flx
        w[j, W_F + 1] += fly
        w[j, W_F + 2] += flz
        w[j, W_F + 3] += fax + tx
        w[j, W_F + 4] += fay + ty
        w[j, W_F + 5] += faz + tz
        r = (
            w[i, W_R],
            w[i, W_R + 1],
            w[i, W_R + 2],
            w[i, W_R + 3],
            w[i, W_R + 4],
            w[i, W_R + 5],
            w[i, W_R + 6],
            w[i, W_R + 7],
            w[i, W_R + 8],
        )
        a00, a01, a02, a11, a12, a22 = _rot_sym(r, (a00, a01, a02, a11, a12, a22))
        c00, c01, c02, c11, c12, c22 = _rot_sym(r, (c00, c01, c02, c11, c12, c22))
        b00, b01, b02, b10, b11, b12, b20, b21, b22 = _rot_gen(
            r, (b00, b01, b02, b10, b11, b12, b20, b21, b22)
        )
        # Columns of P B1 (before B1 is shifted).
        q00, q10, q20 = _cross(px, py, pz, b00, b10, b20)
        _, q11, q21 = _cross(px, py, pz, b01, b11, b21)
        _, _, q22 = _cross(px, py, pz, b02, b12, b22)
        # B' rows: B1[k, :] - A1[k, :] x p
        tx, ty, tz = _cross(a00, a01, a02, px, py, pz)
        b00, b01, b02 = b00 - tx, b01 - ty, b02 - tz
        tx, ty, tz = _cross(a01, a11, a12, px, py, pz)
        b10, b11, b12 = b10 - tx, b11 - ty, b12 - tz
        tx, ty, tz = _cross(a02, a12, a22, px, py, pz)
        b20, b21, b22 = b20 - tx, b21 - ty, b22 - tz
        # C'[k, l] = C1[k, l] + (P B')[k, l] + (P B1)[l, k]
        e00, _, _ = _cross(px, py, pz, b00, b10, b20)
        e01, e11, _ = _cross(px, py, pz, b01, b11, b21)
        e02, e12, e22 = _cross(px, py, pz, b02, b12, b22)
        w[j, b] += a00
        w[j, b + 1] += a01
        w[j, b + 2] += a02
        w[j, b + 7] += a11
        w[j, b + 8] += a12
        w[j, b + 14] += a22
        w[j, b + 3] += b00
        w[j, b + 4] += b01
        w[j, b + 5] += b02
        w[j, b + 9] += b10
        w[j, b + 10] += b11
        w[j, b + 11] += b12
        w[j, b + 15] += b20
        w[j, b + 16] += b21
        w[j, b + 17] += b22
        w[j, b + 21] += c00 + e00 + q00
        w[j, b + 22] += c01 + e01 + q10
        w[j, b + 23] += c02 + e02 + q20
        w[j, b + 28] += c11 + e11 + q11
        w[j, b + 29] += c12 + e12 + q21
        w[j, b + 35] += c22 + e22 + q22
    # Pass 3 (outwards): accelerations.
    alx, aly, alz = -g[0], -g[1], -g[2]
    awx = awy = awz = 0.0
    for i in range(n):
        tx, ty, tz = _cross(tab[i, T_P], tab[i, T_P + 1], tab[i, T_P + 2], awx, awy, awz)
        alx, aly, alz = _rot_t(w, i, alx - tx, aly - ty, alz - tz)
        awx, awy, awz = _rot_t(w, i, awx, awy, awz)
        alx += w[i, W_C]
        aly += w[i, W_C + 1]
        alz += w[i, W_C + 2]
        awx += w[i, W_C + 3]
        awy += w[i, W_C + 4]
        awz += w[i, W_C + 5]
        ua = (
            w[i, W_U] * alx
            + w[i, W_U + 1] * aly
            + w[i, W_U + 2] * alz
            + w[i, W_U + 3] * awx
            + w[i, W_U + 4] * awy
            + w[i, W_U + 5] * awz
        )
        qdd = w[i, W_DINV] * (w[i, W_UU] - ua)
        ddq[i] = qdd
        awx += tab[i, T_E] * qdd
        awy += tab[i, T_E + 1] * qdd
        awz += tab[i, T_E + 2] * qdd


# -- RNEA, the public kernels, the plant tick loop ------------------------------------------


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
def rnea_into_kernel(
    tab: FloatArray,
    g: FloatArray,
    q: FloatArray,
    v: FloatArray,
    a: FloatArray,
    tau: FloatArray,
    w: FloatArray,
) -> None:  # pragma: no cover
    """:func:`rnea_kernel` into ``tau``, with caller-owned scratch ``w`` (shape ``(nq, N_WORK)``):
    nothing allocated, for a tick loop that calls it once per tick."""
    _cos_sin(q, w)
    _rnea_core(tab, g, v, a, tau, w)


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

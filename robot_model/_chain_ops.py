"""Scratch layout and small spatial-algebra helpers shared by the chain kernels.

See :mod:`robot_model.chain` for the conventions and :mod:`robot_model.chain_kernels`
for the algorithms.
"""

from __future__ import annotations

import math

from numba import njit

from mmteleop.checks import FloatArray
from robot_model.chain import T_K0, T_K1, T_K2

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

"""A serial chain of revolute joints as plain arrays, for the numba dynamics kernels.

The plant steps the arm at 1 kHz; calling Pinocchio from a Python loop costs more in
call overhead than in arithmetic. This module copies what the dynamics need out of a
``pinocchio.Model`` once (:func:`chain_arrays`) and runs Featherstone's recursive
algorithms on plain arrays, so the whole tick loop of the plant can live in one numba
kernel (:func:`run_ticks_kernel`).

Scope: a serial chain of 1-DOF revolute joints (``JointModelRX/RY/RZ`` and
``JointModelRevoluteUnaligned``), joint ``i``'s parent being joint ``i - 1`` and
joint 1's parent the universe (0). :func:`chain_arrays` checks this and raises
``ValueError`` naming what is unsupported, so a caller can fall back to Pinocchio.

Conventions (Pinocchio's)
-------------------------
* Spatial motion ``[linear; angular]``, spatial force ``[force; moment]``, each in the
  local frame of its joint.
* ``liMi = jointPlacement * joint(q)``: the child-to-parent transform, rotation
  ``R = R_p Rot(axis, q)`` and translation ``p`` (the joint adds no translation).
  A motion goes to the child frame with ``liMi.actInv``
  (``w' = R^T w``, ``v' = R^T (v - p x w)``), a force to the parent frame with
  ``liMi.act`` (``f' = R f``, ``n' = R n + p x f'``).
* Motion subspace ``S = [0; axis]`` (a unit vector), so ``S^T f`` is a dot product
  and ``I S`` three columns of ``I``; nothing multiplies a generic 6x6 by ``S``.
* The base "accelerates" at ``a_0 = -gravity`` (gravity folded into the
  accelerations, as Pinocchio's ``rnea``/``aba`` do).
* Armature (reflected rotor inertia, ``model.armature``) is treated as Pinocchio 4
  does, verified numerically: ``rnea`` adds ``armature * a`` to ``tau``, ``aba``
  uses ``D = S^T U + armature`` (the same as adding it to the diagonal of the mass
  matrix, as ``crba`` does). ``model.damping``, ``model.friction`` and the rotor
  fields are ignored by both, and here too.

Data layout
-----------
The kernels take a chain *table* (``Chain.table``, one row per joint, columns
``T_*`` below) and a gravity 3-vector. The joint rotation is stored as three 3x3
matrices with ``R(q) = K0 + cos(q) K1 + sin(q) K2`` (Rodrigues' formula folded into the
placement rotation), and the link inertia as mass, first moment ``h = m c`` and the
rotational inertia about the joint frame's origin. Scratch space is one
``(nq, N_WORK)`` array per chain (columns ``W_*`` of :mod:`mmteleop.robot_model.chain_kernels`),
allocated once per kernel call, never per tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmteleop.checks import FloatArray, readonly

# Columns of a chain table (shape (nq, N_T)); 3x3 matrices are row-major.
T_K0 = 0  # (9) (R_p e) e^T
T_K1 = 9  # (9) R_p - (R_p e) e^T
T_K2 = 18  # (9) R_p [e]x
T_P = 27  # (3) joint placement translation
T_E = 30  # (3) unit joint axis e, in the joint frame
T_M = 33  # (1) link mass
T_H = 34  # (3) first moment of mass, m * lever
T_IO = 37  # (9) rotational inertia about the joint frame's origin
T_ARM = 46  # (1) armature
N_T = 47

_AXES = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
}
_UNALIGNED = "JointModelRevoluteUnaligned"


def _skew(x: FloatArray) -> FloatArray:
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


@dataclass(frozen=True, eq=False)
class Chain:
    """The dynamic parameters of a serial revolute chain as plain (read-only) arrays.

    Per joint ``i`` (0-based, i.e. Pinocchio joint ``i + 1``): the joint placement in
    its parent's frame, the joint axis in its own frame and the link inertia. A
    snapshot: later changes to the Pinocchio model are not seen.
    """

    placement_rotation: FloatArray  # (nq, 3, 3) jointPlacements[i + 1].rotation
    placement_translation: FloatArray  # (nq, 3) jointPlacements[i + 1].translation
    axis: FloatArray  # (nq, 3) unit rotation axis in the joint frame
    mass: FloatArray  # (nq,) [kg]
    lever: FloatArray  # (nq, 3) [m] centre of mass in the joint frame
    inertia_com: FloatArray  # (nq, 3, 3) [kg m^2] rotational inertia about the CoM
    spatial_inertia: FloatArray  # (nq, 6, 6) Pinocchio's Inertia.matrix()
    armature: FloatArray  # (nq,) [kg m^2]
    gravity: FloatArray  # (3,) [m/s^2] model.gravity.linear
    table: FloatArray  # (nq, N_T) the packed form the kernels take (columns T_*)

    @property
    def nq(self) -> int:
        return int(self.mass.shape[0])


def chain_arrays(model: pin.Model) -> Chain:
    """Extract a :class:`Chain` from ``model``; ``ValueError`` if it is not a revolute chain."""
    n = int(model.njoints) - 1
    if n < 1:
        raise ValueError("model has no joints besides the universe")
    axes = np.empty((n, 3))
    for i in range(1, n + 1):
        joint, name = model.joints[i], model.names[i]
        kind = joint.shortname()
        if kind in _AXES:
            axes[i - 1] = _AXES[kind]
        elif kind == _UNALIGNED:
            axes[i - 1] = joint.extract().axis
            if abs(float(np.linalg.norm(axes[i - 1])) - 1.0) > 1e-12:
                raise ValueError(f"joint {i} ({name!r}): axis {axes[i - 1]} is not a unit vector")
        else:
            raise ValueError(
                f"joint {i} ({name!r}) is a {kind}; only revolute joints "
                f"({', '.join(sorted(_AXES))}, {_UNALIGNED}) are supported"
            )
        if joint.nq != 1 or joint.nv != 1 or joint.idx_q != i - 1 or joint.idx_v != i - 1:
            raise ValueError(
                f"joint {i} ({name!r}): nq={joint.nq}, nv={joint.nv}, idx_q={joint.idx_q}, "
                f"idx_v={joint.idx_v}; expected 1, 1, {i - 1}, {i - 1}"
            )
        parent = int(model.parents[i])
        if parent != i - 1:
            raise ValueError(
                f"joint {i} ({name!r}) has parent joint {parent}, expected {i - 1}: "
                "only serial chains starting at the universe (0) are supported"
            )
    if model.nq != n or model.nv != n:
        raise ValueError(f"model has nq={model.nq}, nv={model.nv} for {n} 1-DOF joints")
    if np.any(model.gravity.angular != 0.0):
        raise ValueError(f"gravity has an angular part {model.gravity.angular}; unsupported")

    rot = np.array([model.jointPlacements[i].rotation for i in range(1, n + 1)])
    trans = np.array([model.jointPlacements[i].translation for i in range(1, n + 1)])
    inertias = [model.inertias[i] for i in range(1, n + 1)]
    mass = np.array([y.mass for y in inertias], dtype=np.float64)
    lever = np.array([y.lever for y in inertias])
    inertia_c = np.array([y.inertia for y in inertias])
    spatial = np.array([y.matrix() for y in inertias])
    armature = np.array(model.armature, dtype=np.float64)

    table = np.zeros((n, N_T))
    for k in range(n):
        e = axes[k]
        k0 = np.outer(rot[k] @ e, e)
        table[k, T_K0 : T_K0 + 9] = k0.ravel()
        table[k, T_K1 : T_K1 + 9] = (rot[k] - k0).ravel()
        table[k, T_K2 : T_K2 + 9] = (rot[k] @ _skew(e)).ravel()
        table[k, T_P : T_P + 3] = trans[k]
        table[k, T_E : T_E + 3] = e
        c = lever[k]
        table[k, T_M] = mass[k]
        table[k, T_H : T_H + 3] = mass[k] * c
        i_o = inertia_c[k] + mass[k] * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        table[k, T_IO : T_IO + 9] = i_o.ravel()
        table[k, T_ARM] = armature[k]
    return Chain(
        readonly(rot),
        readonly(trans),
        readonly(axes),
        readonly(mass),
        readonly(lever),
        readonly(inertia_c),
        readonly(spatial),
        readonly(armature),
        readonly(model.gravity.linear),
        readonly(table),
    )

"""End-effector pose -> joint target: damped least squares on the Pinocchio model.

``solve_ik(arm, q0, target, ...)`` iterates ``dq = J^T (J J^T + lambda^2 I)^-1 e``
on the 6-D pose error in the local frame (``log6``), clipped to the joint limits
after each step. It returns the best configuration found and its residual, never
raises on an unreachable pose (the GUI shows the residual instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmteleop.checks import FloatArray
from mmteleop.robot_model.model import ArmModel


@dataclass(frozen=True)
class IKResult:
    """The solver's answer."""

    q: FloatArray  # [rad] joint configuration
    position_error_m: float  # [m] remaining translation error
    rotation_error_rad: float  # [rad] remaining rotation error
    iterations: int

    @property
    def converged(self) -> bool:
        return self.position_error_m < 1e-3 and self.rotation_error_rad < 1e-2


def solve_ik(
    arm: ArmModel,
    q0: FloatArray,
    target: pin.SE3,
    *,
    damping: float = 1e-2,
    step: float = 1.0,
    max_iter: int = 100,
    tol: float = 1e-4,
    rotation_weight: float = 0.5,
) -> IKResult:
    """Joint angles that put the end-effector frame at ``target`` (world frame)."""
    model = arm.model
    data = model.createData()
    fid = model.getFrameId(arm.spec.ee_frame)
    q = np.clip(np.array(q0, dtype=np.float64), arm.limits.lower, arm.limits.upper)
    w = np.array([1.0, 1.0, 1.0, rotation_weight, rotation_weight, rotation_weight])
    best_q, best_err = q.copy(), np.inf
    err = np.zeros(6)
    i = 0
    for i in range(1, max_iter + 1):  # noqa: B007 - i is reported
        pin.framesForwardKinematics(model, data, q)
        current = data.oMf[fid]
        err = pin.log6(current.actInv(target)).vector
        n = float(np.linalg.norm(w * err))
        if n < best_err:
            best_q, best_err = q.copy(), n
        if n < tol:
            break
        jac = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        jw = w[:, None] * jac
        dq = jw.T @ np.linalg.solve(jw @ jw.T + damping**2 * np.eye(6), w * err)
        q = np.clip(pin.integrate(model, q, step * dq), arm.limits.lower, arm.limits.upper)
    pin.framesForwardKinematics(model, data, best_q)
    final = pin.log6(data.oMf[fid].actInv(target)).vector
    return IKResult(
        q=best_q,
        position_error_m=float(np.linalg.norm(final[:3])),
        rotation_error_rad=float(np.linalg.norm(final[3:])),
        iterations=i,
    )

"""The model check: the arm's joints, as the device has them, against the console's model.

A console predicts with its own model of the arm (:func:`mmteleop.robot_model.model.load_arm`)
and the executor refuses setpoints outside that model's limits. Whatever integrates
or drives the arm at the remote site -- the Pinocchio plant, MuJoCo, a real arm's
driver (docs/real_arm.md) -- has its own list of joints. Commands are joint vectors
by position, so the two must name the same joints in the same order with the same
position limits (and, where the device reports them, the same effort limits);
:func:`check_joints` refuses any disagreement and names the joints at fault.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError
from mmteleop.robot_model.model import ArmModel

LIMIT_TOL_RAD = 1e-6
"""Position limits agree within this [rad]: both sides parse the same decimal URDF
values, so only a different arm (or an edited file) differs by more."""
EFFORT_TOL = 1e-6
"""Relative tolerance of the effort limits."""


class ModelMismatchError(ConfigError):
    """The device's joints disagree with the console's model of the arm."""


@dataclass(frozen=True)
class JointTable:
    """A device's joints in command order: names and limits."""

    names: tuple[str, ...]
    lower: FloatArray  # [rad]
    upper: FloatArray  # [rad]
    effort: FloatArray | None = None  # [N m], if the device reports it

    @classmethod
    def of_arm(cls, arm: ArmModel) -> JointTable:
        """The console's model's own table."""
        lim = arm.limits
        return cls(arm.joint_names, lim.lower, lim.upper, lim.effort)

    @classmethod
    def build(
        cls,
        names: list[str] | tuple[str, ...],
        lower: object,
        upper: object,
        effort: object | None = None,
    ) -> JointTable:
        """A table from plain lists (a driver's report, a decoded message)."""
        eff = None if effort is None else readonly(np.asarray(effort, dtype=np.float64))
        return cls(
            tuple(names),
            readonly(np.asarray(lower, dtype=np.float64)),
            readonly(np.asarray(upper, dtype=np.float64)),
            eff,
        )


def joint_disagreements(model: JointTable, device: JointTable) -> list[str]:
    """Every disagreement between the console's ``model`` and the ``device``, one per line."""
    if model.names != device.names:
        missing = [n for n in model.names if n not in device.names]
        extra = [n for n in device.names if n not in model.names]
        out = []
        if missing:
            out.append(f"joints of the model missing on the device: {', '.join(missing)}")
        if extra:
            out.append(f"joints of the device not in the model: {', '.join(extra)}")
        if not missing and not extra:
            moved = [
                f"{n} (model #{i}, device #{device.names.index(n)})"
                for i, n in enumerate(model.names)
                if device.names[i] != n
            ]
            out.append(f"joint order differs: {', '.join(moved)}")
        return out
    out = []
    for i, name in enumerate(model.names):
        for what, a, b in (
            ("lower", model.lower, device.lower),
            ("upper", model.upper, device.upper),
        ):
            if not abs(float(a[i]) - float(b[i])) <= LIMIT_TOL_RAD:
                out.append(
                    f"{name}: {what} limit {float(a[i]):.6f} rad in the model, "
                    f"{float(b[i]):.6f} rad on the device"
                )
        if model.effort is not None and device.effort is not None:
            e_m, e_d = float(model.effort[i]), float(device.effort[i])
            if not abs(e_m - e_d) <= EFFORT_TOL * max(abs(e_m), abs(e_d), 1.0):
                out.append(
                    f"{name}: effort limit {e_m:g} N m in the model, {e_d:g} N m on the device"
                )
    return out


def check_joints(arm: ArmModel, device: JointTable, *, where: str = "the device") -> None:
    """Refuse ``device`` unless its joints are the console's model's (names, order, limits).

    Raises:
        ModelMismatchError: naming every joint that disagrees.
    """
    bad = joint_disagreements(JointTable.of_arm(arm), device)
    if bad:
        raise ModelMismatchError(
            f"{where} does not match the console's model of {arm.name!r}: " + "; ".join(bad)
        )

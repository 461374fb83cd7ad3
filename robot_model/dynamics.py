"""Nominal vs "true" dynamics: the seeded model mismatch between a console's model and the arm.

The consoles predict with the arm's *nominal* model (URDF inertias, the registry's
armature and friction). The simulated remote arm runs a *true* model that differs by
a seeded perturbation, so prediction error is real (docs/method.md, "Shared
prediction and the ghost").

Default mismatch (``Mismatch()``) and why it is plausible:

* link mass +-5 %, centre of mass shifted up to +-5 mm per axis, rotational inertia
  +-10 % -- the usual spread between CAD-derived and identified inertial parameters;
* armature (reflected rotor inertia) +-10 % -- datasheet rotor inertias and gear
  ratios are nominal values;
* viscous and Coulomb friction +-30 % -- joint friction varies strongly with
  temperature, load and lubricant age.

Each factor is drawn uniformly in ``[1 - x, 1 + x]`` from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError
from mmteleop.robot_model.model import ArmModel


@dataclass(frozen=True)
class Mismatch:
    """Relative spread of the true parameters around the nominal ones (0 = identical)."""

    mass: float = 0.05  # relative
    com_m: float = 0.005  # [m] absolute, per axis
    inertia: float = 0.10  # relative
    armature: float = 0.10  # relative
    friction: float = 0.30  # relative, viscous and Coulomb

    def __post_init__(self) -> None:
        for name in ("mass", "inertia", "armature", "friction"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0) or not np.isfinite(v):
                raise ConfigError(f"mismatch.{name} must be in [0, 1), got {v!r}")
        if not (0.0 <= self.com_m < 0.1):
            raise ConfigError(f"mismatch.com_m must be in [0, 0.1) m, got {self.com_m!r}")

    @classmethod
    def none(cls) -> Mismatch:
        """No mismatch: the plant runs the nominal model."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Dynamics:
    """One set of dynamic parameters: a Pinocchio model plus joint friction."""

    model: pin.Model
    viscous: FloatArray  # [N m s/rad]
    coulomb: FloatArray  # [N m]


def nominal_dynamics(arm: ArmModel, *, gravity: bool = True) -> Dynamics:
    """The console's model of the arm: URDF inertias, registry armature and friction."""
    model = arm.copy_model()
    if not gravity:
        model.gravity = pin.Motion.Zero()
    return Dynamics(model, arm.viscous, arm.coulomb)


def true_dynamics(
    arm: ArmModel, mismatch: Mismatch, seed: int, *, gravity: bool = True
) -> Dynamics:
    """The simulated arm's parameters: nominal ones perturbed by ``mismatch`` (seeded)."""
    rng = np.random.default_rng(seed)
    model = arm.copy_model()
    if not gravity:
        model.gravity = pin.Motion.Zero()

    def factor(spread: float, n: int | None = None) -> FloatArray:
        return np.asarray(rng.uniform(1.0 - spread, 1.0 + spread, size=n))

    for i in range(1, model.njoints):
        old = model.inertias[i]
        mass = float(old.mass * factor(mismatch.mass))
        com = old.lever + rng.uniform(-mismatch.com_m, mismatch.com_m, size=3)
        inertia_c = old.inertia * float(factor(mismatch.inertia))
        model.inertias[i] = pin.Inertia(mass, com, inertia_c)
    model.armature[:] = model.armature * factor(mismatch.armature, model.nv)
    viscous = arm.viscous * factor(mismatch.friction, model.nv)
    coulomb = arm.coulomb * factor(mismatch.friction, model.nv)
    return Dynamics(model, readonly(viscous), readonly(coulomb))

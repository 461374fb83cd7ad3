"""A loaded arm: Pinocchio model with the fingers locked, armature, limits, FK, geometry.

``load_arm(name)`` is cached: the URDF is parsed once per process and the returned
:class:`ArmModel` is shared read-only. Anything that must change the dynamics (the
plant's perturbed "true" model) works on a copy from :meth:`ArmModel.copy_model`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from functools import cache
from typing import Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError
from mmteleop.robot_model.arms import ArmSpec, get_spec, package_dir, robots_dir

GeometryKind = Literal["visual", "collision"]


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits from the URDF (read-only arrays)."""

    lower: FloatArray  # [rad]
    upper: FloatArray  # [rad]
    velocity: FloatArray  # [rad/s]
    effort: FloatArray  # [N m]


@dataclass(frozen=True)
class LinkPose:
    """World pose of one link frame, for drawing."""

    name: str
    position: FloatArray  # [m] (3,)
    wxyz: FloatArray  # unit quaternion (4,), scalar first


@dataclass(frozen=True, eq=False)
class ArmModel:
    """One arm's nominal kinematics and dynamics (7 or 6 actuated joints)."""

    spec: ArmSpec
    model: pin.Model = field(repr=False)
    limits: JointLimits
    joint_names: tuple[str, ...]
    link_frames: tuple[str, ...]  # body frames, in kinematic order

    @property
    def name(self) -> str:
        return self.spec.name

    @functools.cached_property
    def nq(self) -> int:
        """Number of actuated joints (read once from the model: asked on hot paths)."""
        return int(self.model.nq)

    @property
    def home(self) -> FloatArray:
        return readonly(self.spec.home)

    @property
    def viscous(self) -> FloatArray:
        return readonly(self.spec.viscous)

    @property
    def coulomb(self) -> FloatArray:
        return readonly(self.spec.coulomb)

    def copy_model(self) -> pin.Model:
        """A private, mutable copy of the Pinocchio model."""
        return pin.Model(self.model)

    def check_q(self, q: npt.ArrayLike, what: str = "q") -> FloatArray:
        """Validate a joint vector's length and finiteness; returns it as float64."""
        arr = np.asarray(q, dtype=np.float64)
        if arr.shape != (self.nq,):
            raise ConfigError(f"{what} must have {self.nq} joint values, got shape {arr.shape}")
        if not all(map(math.isfinite, arr.tolist())):  # (cheaper than numpy's reduction
            raise ConfigError(f"{what} has non-finite values: {arr.tolist()}")  # for a few)
        return arr

    def fk(self, q: npt.ArrayLike) -> list[LinkPose]:
        """World pose of every link frame at configuration ``q``."""
        qa = self.check_q(q)
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, qa)
        out = []
        for name in self.link_frames:
            m = data.oMf[self.model.getFrameId(name)]
            quat = pin.Quaternion(m.rotation)  # x, y, z, w storage
            out.append(
                LinkPose(name, readonly(m.translation), readonly([quat.w, quat.x, quat.y, quat.z]))
            )
        return out

    def ee_pose(self, q: npt.ArrayLike) -> pin.SE3:
        """End-effector frame pose at ``q``."""
        qa = self.check_q(q)
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, qa)
        return pin.SE3(data.oMf[self.model.getFrameId(self.spec.ee_frame)])

    def geometry(self, kind: GeometryKind = "visual") -> pin.GeometryModel:
        """Geometry for drawing: full visual meshes, or low-poly collision meshes."""
        return _geometry(self.spec.name, kind)


def _build(
    spec: ArmSpec, geometry: GeometryKind | None
) -> tuple[pin.Model, pin.GeometryModel | None]:
    urdf = robots_dir() / spec.urdf
    if not urdf.is_file():
        raise ConfigError(
            f"URDF for arm {spec.name!r} not found in example-robot-data: {urdf.name}"
        )
    if geometry is None:
        full = pin.buildModelFromUrdf(str(urdf))
        geom = None
    else:
        gtype = pin.GeometryType.VISUAL if geometry == "visual" else pin.GeometryType.COLLISION
        full = pin.buildModelFromUrdf(str(urdf))
        geom = pin.buildGeomFromUrdf(full, str(urdf), gtype, package_dirs=[str(package_dir())])
    lock_ids = []
    for jname in spec.locked_joints:
        if not full.existJointName(jname):
            raise ConfigError(f"arm {spec.name!r}: joint to lock {jname!r} is not in the URDF")
        lock_ids.append(full.getJointId(jname))
    q_lock = pin.neutral(full)
    if geom is None:
        model = pin.buildReducedModel(full, lock_ids, q_lock) if lock_ids else full
    elif lock_ids:
        model, geom = pin.buildReducedModel(full, geom, lock_ids, q_lock)
    else:
        model = full
    return model, geom


@cache
def load_arm(name: str = "panda") -> ArmModel:
    """Load an arm by name (cached); unknown names list the available arms."""
    spec = get_spec(name)
    model, _ = _build(spec, None)
    if model.nq != len(spec.home) or model.nv != model.nq:
        raise ConfigError(
            f"arm {name!r}: expected {len(spec.home)} revolute joints, got {model.nq}"
        )
    model.armature[:] = np.asarray(spec.armature)
    limits = JointLimits(
        lower=readonly(model.lowerPositionLimit),
        upper=readonly(model.upperPositionLimit),
        velocity=readonly(model.velocityLimit),
        effort=readonly(model.effortLimit),
    )
    joint_names = tuple(model.names[i] for i in range(1, model.njoints))
    link_frames = tuple(f.name for f in model.frames if f.type == pin.FrameType.BODY)
    return ArmModel(spec, model, limits, joint_names, link_frames)


@cache
def _geometry(name: str, kind: GeometryKind) -> pin.GeometryModel:
    if kind not in ("visual", "collision"):
        raise ConfigError(f"geometry kind must be 'visual' or 'collision', got {kind!r}")
    _, geom = _build(get_spec(name), kind)
    assert geom is not None  # _build returns geometry whenever a kind is given
    return geom

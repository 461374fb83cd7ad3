"""Arm registry: which URDF, which joints to lock, and the drive parameters.

The URDFs and meshes come from the installed ``example-robot-data`` package (6.x
ships data only, under ``cmeel.prefix/share/example-robot-data/robots``). The share
folder is found from the package's installed file list, never from a fixed path.

Drive parameters the URDFs leave out are given here per arm:

* ``armature`` -- reflected rotor inertia ``J_rotor * gear_ratio**2`` [kg m^2],
  added to each joint's inertia by Pinocchio's ABA/CRBA. A geared arm's motors
  with ~1e-5 kg m^2 rotors behind ~100:1 gears give ~0.1 kg m^2 at the big joints.
* ``viscous`` [N m s/rad] and ``coulomb`` [N m] -- nominal joint friction, of the
  order identified for the Panda in the literature (Gaz et al., RA-L 2019).
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from mmteleop.errors import ConfigError, UnknownArmError

_ROBOTS_SUFFIX = ("share", "example-robot-data", "robots")


@dataclass(frozen=True)
class ArmSpec:
    """Static description of one selectable arm."""

    name: str
    urdf: str  # relative to the example-robot-data robots folder
    collision_urdf: str | None  # URDF whose collision meshes are low-poly, if separate
    locked_joints: tuple[str, ...]  # e.g. the gripper fingers
    home: tuple[float, ...]  # [rad] a comfortable start configuration
    armature: tuple[float, ...]  # [kg m^2] reflected rotor inertia per joint
    viscous: tuple[float, ...]  # [N m s/rad] nominal viscous friction per joint
    coulomb: tuple[float, ...]  # [N m] nominal Coulomb friction per joint
    ee_frame: str  # frame used as the end effector (display, IK)


ARMS: dict[str, ArmSpec] = {
    "panda": ArmSpec(
        name="panda",
        urdf="panda_description/urdf/panda.urdf",
        collision_urdf=None,
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        home=(0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        armature=(0.12, 0.12, 0.10, 0.10, 0.04, 0.04, 0.04),
        viscous=(0.30, 0.30, 0.30, 0.30, 0.10, 0.10, 0.10),
        coulomb=(0.50, 0.50, 0.50, 0.50, 0.20, 0.20, 0.20),
        ee_frame="panda_hand_tcp",
    ),
    "xarm7": ArmSpec(
        name="xarm7",
        urdf="xarm_description/urdf/xarm7.urdf",
        collision_urdf=None,
        locked_joints=(),
        home=(0.0, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0),
        armature=(0.08, 0.08, 0.06, 0.06, 0.03, 0.03, 0.03),
        viscous=(0.25, 0.25, 0.20, 0.20, 0.10, 0.10, 0.10),
        coulomb=(0.40, 0.40, 0.30, 0.30, 0.15, 0.15, 0.15),
        ee_frame="link_eef",
    ),
    "ur5": ArmSpec(
        name="ur5",
        urdf="ur_description/urdf/ur5_robot.urdf",
        collision_urdf=None,
        locked_joints=(),
        home=(0.0, -1.571, 1.571, -1.571, -1.571, 0.0),
        armature=(0.20, 0.20, 0.15, 0.05, 0.05, 0.05),
        viscous=(0.40, 0.40, 0.30, 0.10, 0.10, 0.10),
        coulomb=(0.80, 0.80, 0.60, 0.20, 0.20, 0.20),
        ee_frame="tool0",
    ),
}


def available_arms() -> list[str]:
    """Names accepted by :func:`get_spec` and ``load_arm``."""
    return sorted(ARMS)


def get_spec(name: str) -> ArmSpec:
    """Look up an arm by name; an unknown name lists the available ones."""
    try:
        return ARMS[name]
    except KeyError:
        raise UnknownArmError(
            f"unknown arm {name!r}; available arms: {', '.join(available_arms())}"
        ) from None


@cache
def robots_dir() -> Path:
    """The installed example-robot-data ``robots`` folder (found, not assumed)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError(
            "the example-robot-data package is not installed (pip install example-robot-data)"
        ) from None
    for f in dist.files or ():
        parts = f.parts
        for i in range(len(parts) - len(_ROBOTS_SUFFIX) + 1):
            if tuple(parts[i : i + len(_ROBOTS_SUFFIX)]) == _ROBOTS_SUFFIX:
                root = Path(str(dist.locate_file(Path(*parts[: i + len(_ROBOTS_SUFFIX)]))))
                if root.is_dir():
                    return root
    raise ConfigError("example-robot-data is installed but ships no robots folder")


def package_dir() -> Path:
    """Folder that resolves ``package://example-robot-data/...`` mesh URIs."""
    return robots_dir().parent.parent

"""Arm registry and loaded models."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.errors import ConfigError, UnknownArmError
from mmteleop.robot_model.arms import available_arms, robots_dir
from mmteleop.robot_model.model import ArmModel, load_arm


def test_robots_dir_is_found_in_the_installed_package() -> None:
    """The example-robot-data share folder is located from the installed package."""
    assert (robots_dir() / "panda_description" / "urdf" / "panda.urdf").is_file()


def test_panda_has_seven_joints_after_locking_fingers(panda: ArmModel) -> None:
    """The two finger joints are locked, leaving the 7 arm joints."""
    assert panda.nq == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))


def test_panda_limits_come_from_the_urdf(panda: ArmModel) -> None:
    """Position, velocity and effort limits are the URDF's, read-only."""
    assert panda.limits.effort.tolist() == [87.0] * 4 + [12.0] * 3
    assert panda.limits.velocity[0] == pytest.approx(2.175)
    assert panda.limits.lower[3] == pytest.approx(-3.0718)
    with pytest.raises(ValueError):
        panda.limits.effort[0] = 1.0


def test_armature_is_set(panda: ArmModel) -> None:
    """Reflected rotor inertia is part of the model used by ABA."""
    assert np.all(panda.model.armature > 0)
    assert panda.model.armature.tolist() == list(panda.spec.armature)


def test_fk_matches_pinocchio_frames(panda: ArmModel) -> None:
    """Link poses equal Pinocchio's frame placements at random configurations."""
    rng = np.random.default_rng(3)
    data = panda.model.createData()
    for _ in range(5):
        q = rng.uniform(panda.limits.lower, panda.limits.upper)
        pin.framesForwardKinematics(panda.model, data, q)
        for pose in panda.fk(q):
            ref = data.oMf[panda.model.getFrameId(pose.name)]
            np.testing.assert_allclose(pose.position, ref.translation, atol=1e-12)
            quat = pin.Quaternion(ref.rotation)
            rot = pin.Quaternion(pose.wxyz[0], *pose.wxyz[1:]).toRotationMatrix()
            np.testing.assert_allclose(rot, quat.toRotationMatrix(), atol=1e-12)


def test_fk_rejects_wrong_length(panda: ArmModel) -> None:
    """A joint vector of the wrong length is refused with its shape."""
    with pytest.raises(ConfigError, match=r"7 joint values, got shape \(6,\)"):
        panda.fk(np.zeros(6))


def test_unknown_arm_lists_available_ones() -> None:
    """An unknown arm name raises an error naming the available arms."""
    with pytest.raises(UnknownArmError, match="available arms: panda, ur5, xarm7"):
        load_arm("kuka")


@pytest.mark.parametrize("name", ["xarm7", "ur5"])
def test_other_arms_load_through_the_same_interface(name: str) -> None:
    """xArm7 and UR5 load with limits, FK and an end-effector frame."""
    arm = load_arm(name)
    assert arm.nq == len(arm.spec.home)
    assert len(arm.fk(arm.home)) == len(arm.link_frames)
    assert np.isfinite(arm.ee_pose(arm.home).translation).all()
    assert name in available_arms()


def test_geometry_visual_and_low_poly_collision(panda: ArmModel) -> None:
    """Visual meshes are the .dae files; collision meshes are the lighter .stl ones."""
    visual = panda.geometry("visual")
    collision = panda.geometry("collision")
    assert any(o.meshPath.endswith(".dae") for o in visual.geometryObjects)
    assert all(not o.meshPath.endswith(".dae") for o in collision.geometryObjects)
    assert len(collision.geometryObjects) > 0


def test_geometry_kind_is_validated(panda: ArmModel) -> None:
    """An unknown geometry kind is refused with the valid choices."""
    with pytest.raises(ConfigError, match="'visual' or 'collision'"):
        panda.geometry("shiny")  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_check_q_refuses_non_finite_values(panda: ArmModel, bad: float) -> None:
    """Any non-finite joint value is refused, naming the vector."""
    q = np.array(panda.home, dtype=np.float64)
    q[-1] = bad
    with pytest.raises(ConfigError, match="setpoint has non-finite values"):
        panda.check_q(q, "setpoint")
    assert panda.check_q(panda.home).shape == (panda.nq,)

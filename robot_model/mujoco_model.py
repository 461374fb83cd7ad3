"""The remote arm compiled into MuJoCo from the installed URDF (the ``mujoco`` plant engine).

Theory of operation
-------------------
MuJoCo is an independent simulator: its own integrator (semi-implicit Euler with the
joint damping implicit), its own treatment of armature, joint damping and dry
friction (``frictionloss``, a friction constraint rather than our smoothed Coulomb
law), actuators with their own force limits, soft joint-limit constraints and
contacts. :func:`compile_arm` builds the model with MuJoCo's own tools:

1. **From the URDF** of the arm registry (``example-robot-data``, found as
   :func:`mmteleop.robot_model.arms.robots_dir` finds it). MuJoCo reads no ``.dae``, so the
   ``<visual>`` elements are dropped (nothing here draws) and every mesh path points
   at the installed collision ``.stl``; the joints the registry locks (the Panda's
   fingers) become fixed joints, so the fingers are welded to the hand and MuJoCo's
   ``fusestatic`` merges the hand into link 7 as Pinocchio's reduced model does
   (7 dof). The ``<mujoco><compiler>`` block of the URDF sets these options.
2. **Physics from the arm spec**, perturbed like the Pinocchio plant's: link masses,
   centres of mass and inertias, armature (``dof_armature``), viscous friction
   (``dof_damping``) and Coulomb friction (``dof_frictionloss``) are the plant's *true*
   parameters (:func:`mmteleop.robot_model.dynamics.true_dynamics`: the arm spec's values, times
   the scenario's seeded mismatch). With ``mismatch = "none"`` they are the spec's and
   the console's nominal ones, and only the engines differ.
3. **Actuators**: one motor per joint (gear 1), its control range the joint's effort
   limit as MuJoCo read it from the URDF; the on-board controller's torque is the
   control (:mod:`mmteleop.robot_model.mujoco_plant`).
4. **Timestep** = the plant step (1 ms).
5. **Contacts only where the arm can collide.** Bodies at most two joints apart in
   the chain are never checked: their convex hulls overlap at the joint between them
   (the Panda's link 5 and hand touch in every configuration), and the joint limits
   keep the real parts apart. For the other pairs, :func:`collidable_pairs` samples
   configurations uniformly inside the joint limits (seeded) and keeps the geom pairs
   that come within :data:`CONTACT_MARGIN_M` of each other in any sample; the rest
   cannot collide within the limits (to the resolution of the sample) and are not
   checked. The kept pairs are explicit ``<pair>`` contacts and every geom's
   ``contype``/``conaffinity`` is 0, so MuJoCo skips its broad phase altogether.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from mmteleop.errors import ConfigError
from mmteleop.robot_model.arms import ArmSpec, get_spec, package_dir, robots_dir
from mmteleop.robot_model.dynamics import Dynamics
from mmteleop.robot_model.joint_check import JointTable
from mmteleop.robot_model.model import ArmModel

CONTACT_MARGIN_M = 0.03
"""[m] a geom pair that comes this close in a sampled configuration is kept."""
CONTACT_SAMPLES = 1500
"""Configurations sampled per arm for :func:`collidable_pairs`."""
CHAIN_NEIGHBOURS = 2
"""Bodies at most this many joints apart are never checked for contact."""


def mujoco_urdf(spec: ArmSpec) -> str:
    """The registry arm's URDF as MuJoCo reads it (see the module doc, step 1)."""
    path = robots_dir() / spec.urdf
    if not path.is_file():
        raise ConfigError(
            f"URDF for arm {spec.name!r} not found in example-robot-data: {path.name}"
        )
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    for mesh in root.iter("mesh"):
        uri = mesh.get("filename", "")
        if uri.startswith("package://"):
            mesh.set("filename", str(package_dir() / uri.removeprefix("package://")))
    locked = set(spec.locked_joints)
    for joint in root.findall("joint"):
        if joint.get("name") in locked:
            joint.set("type", "fixed")
            locked.discard(joint.get("name", ""))
    if locked:
        raise ConfigError(f"arm {spec.name!r}: joints to lock not in the URDF: {sorted(locked)}")
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(
        ext,
        "compiler",
        strippath="false",
        fusestatic="true",
        discardvisual="true",
        autolimits="true",
    )
    return ET.tostring(root, encoding="unicode")


def _base_spec(name: str) -> mujoco.MjSpec:
    """The arm's URDF in an :class:`mujoco.MjSpec`, every geom named ``<body>/<k>``."""
    spec = mujoco.MjSpec.from_string(mujoco_urdf(get_spec(name)))
    counts: dict[str, int] = {}
    for geom in spec.geoms:
        body = geom.parent.name
        k = counts.get(body, 0)
        counts[body] = k + 1
        geom.name = f"{body}/{k}"
    return spec


def _chain_distance(model: mujoco.MjModel, a: int, b: int) -> int:
    """Joints between bodies ``a`` and ``b`` of the compiled tree."""

    def path(body: int) -> list[int]:
        out = [body]
        while body:
            body = int(model.body_parentid[body])
            out.append(body)
        return out

    pa, pb = path(a), path(b)
    common = next(x for x in pa if x in pb)
    return pa.index(common) + pb.index(common)


@functools.cache
def collidable_pairs(
    name: str, samples: int = CONTACT_SAMPLES, margin_m: float = CONTACT_MARGIN_M, seed: int = 0
) -> tuple[tuple[str, str], ...]:
    """Geom pairs of arm ``name`` that can touch inside the joint limits (module doc, step 5).

    Sorted, by geom name; computed once per process and arm.
    """
    model = _base_spec(name).compile()
    model.geom_margin[:] = margin_m
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    found: set[tuple[str, str]] = set()
    for _ in range(samples):
        data.qpos[:] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        for c in data.contact[: data.ncon]:
            b1, b2 = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
            if _chain_distance(model, b1, b2) > CHAIN_NEIGHBOURS:
                g1, g2 = model.geom(c.geom1).name, model.geom(c.geom2).name
                found.add((min(g1, g2), max(g1, g2)))
    return tuple(sorted(found))


def _principal(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments and the orientation quaternion (w, x, y, z) of a 3x3 inertia."""
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(axes).ravel())
    return moments, quat


def compile_arm(arm: ArmModel, true: Dynamics, *, gravity: bool, dt: float) -> mujoco.MjModel:
    """The MuJoCo model of ``arm`` with the plant's true parameters (module doc)."""
    spec = _base_spec(arm.name)
    spec.option.timestep = dt
    if not gravity:
        spec.option.gravity = [0.0, 0.0, 0.0]
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
    for g1, g2 in collidable_pairs(arm.name):
        spec.add_pair(geomname1=g1, geomname2=g2)
    for joint in spec.joints:
        if joint.type != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        act = spec.add_actuator(name=joint.name, target=joint.name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = joint.actfrcrange
    model = spec.compile()
    tm = true.model
    for i, name in enumerate(arm.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            continue  # the model check names it
        body, dof = int(model.jnt_bodyid[jid]), int(model.jnt_dofadr[jid])
        inertia = tm.inertias[tm.getJointId(name)]
        moments, quat = _principal(np.array(inertia.inertia))
        model.body_mass[body] = inertia.mass
        model.body_ipos[body] = inertia.lever
        model.body_inertia[body] = moments
        model.body_iquat[body] = quat
        model.dof_armature[dof] = tm.armature[i]
        model.dof_damping[dof] = true.viscous[i]
        model.dof_frictionloss[dof] = true.coulomb[i]
    mujoco.mj_setConst(model, mujoco.MjData(model))
    return model


def joint_table(model: mujoco.MjModel) -> JointTable:
    """The MuJoCo model's joints in qpos order: names, position and effort limits."""
    names, lower, upper, effort = [], [], [], []
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ConfigError(
                f"MuJoCo model joint {model.joint(j).name!r} is not a hinge: only revolute "
                "arms are supported"
            )
        names.append(model.joint(j).name)
        lower.append(model.jnt_range[j, 0])
        upper.append(model.jnt_range[j, 1])
        effort.append(model.jnt_actfrcrange[j, 1] if model.jnt_actfrclimited[j] else np.inf)
    return JointTable.build(names, lower, upper, effort)

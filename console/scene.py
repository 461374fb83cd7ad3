"""The console's 3-D scene in viser: arms as measured, predicted, planned, shared.

Each drawn arm is an :class:`ArmDrawing`: one viser mesh per geometry object of
the Pinocchio :class:`~pinocchio.GeometryModel` under a parent frame at the arm's
base, posed by forward kinematics (nested joint frames, the meshes fixed in
them). Meshes are converted once per (arm, kind) and shared by every drawing. A
drawing skips the update when the configuration did not move (viser sends every
property change over the socket).

Low-poly mode uses the collision meshes (about 2,300 triangles for the Panda
instead of 135,000), no shadows, flat shading, and a hemisphere light instead of
the environment map's image-based lighting: headless browsers (software WebGL) and
slow machines render it at full rate.

Colours (RGB) are fixed here so every console looks the same:
measured = light grey (solid), predicted now = blue (translucent),
target / plan = orange (translucent), shared intent = green (translucent),
other groups' arms (monitoring) = dark grey.

The predicted-now ghost says what it rests on (:data:`GHOST_STYLE`): blue while
every command from the measurement to now is known, amber and fainter while it
follows the console's own plan as a stand-in for shared commands it has not
received, grey and faintest while no command is known and the arm is assumed to
hold.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import trimesh
import viser

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
from robot_model.model import GeometryKind, load_arm

MEASURED = (200, 200, 205)
PREDICTED = (40, 120, 255)
TARGET = (255, 140, 0)
SHARED = (20, 170, 80)
MONITOR = (110, 110, 115)
UNSURE = (245, 170, 20)  # the ghost follows the console's own plan as a stand-in
HOLDING = (150, 150, 175)  # the ghost assumes the arm holds (no command known)
GHOST_STYLE: dict[str, tuple[tuple[int, int, int], float]] = {
    "known": (PREDICTED, 0.35),
    "own_plan": (UNSURE, 0.28),
    "hold": (HOLDING, 0.2),
    "none": (HOLDING, 0.2),
}
"""Colour and opacity of the ghost per :class:`~console.book.GhostBasis` value."""
ARM_SPACING_M = 1.2  # [m] objects are drawn side by side along y
MOVE_TOL_RAD = 1e-5  # [rad] a drawing is re-posed only when some joint moved more


@dataclass(frozen=True)
class MeshPart:
    """One geometry object as a triangle mesh in its own frame."""

    name: str
    vertices: npt.NDArray[np.float32]
    faces: npt.NDArray[np.uint32]


@cache
def mesh_parts(arm_name: str, kind: GeometryKind) -> tuple[MeshPart, ...]:
    """The arm's geometry objects as meshes (cached per arm and kind)."""
    geom = load_arm(arm_name).geometry(kind)
    parts = []
    for obj in geom.geometryObjects:
        g = obj.geometry
        path = obj.meshPath
        if path and path.lower().endswith((".stl", ".dae", ".obj", ".ply")):
            m: trimesh.Trimesh = trimesh.load(path, force="mesh")  # type: ignore[assignment]
            m.apply_scale(np.asarray(obj.meshScale))
        elif hasattr(g, "halfSide"):
            m = trimesh.creation.box(extents=2.0 * np.asarray(g.halfSide))
        elif hasattr(g, "radius") and hasattr(g, "halfLength"):
            m = trimesh.creation.cylinder(radius=g.radius, height=2.0 * g.halfLength)
        elif hasattr(g, "radius"):
            m = trimesh.creation.icosphere(radius=g.radius, subdivisions=1)
        else:
            raise ConfigError(f"arm {arm_name}: cannot draw geometry {obj.name} ({type(g)})")
        parts.append(
            MeshPart(obj.name, np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32))
        )
    return tuple(parts)


def _wxyz(rotation: FloatArray) -> FloatArray:
    x, y, z, w = pin.Quaternion(rotation).coeffs()
    return np.array([w, x, y, z])


class ArmDrawing:
    """One arm drawn in the scene, posed by joint angles."""

    def __init__(
        self,
        server: viser.ViserServer,
        name: str,
        arm_name: str,
        *,
        base: tuple[float, float, float] = (0.0, 0.0, 0.0),
        color: tuple[int, int, int] = MEASURED,
        opacity: float | None = None,
        low_poly: bool = False,
    ) -> None:
        self.arm = load_arm(arm_name)
        kind: GeometryKind = "collision" if low_poly else "visual"
        self.geom = self.arm.geometry(kind)
        self._data = self.arm.model.createData()
        self.root = server.scene.add_frame(f"/{name}", show_axes=False, position=base)
        self.base = np.asarray(base, dtype=np.float64)
        # One frame per joint, nested like the kinematic tree and posed by the joint's
        # relative placement: a revolute joint only changes its frame's rotation, so a
        # re-posing sends one message per joint.
        model = self.arm.model
        self._paths = {0: f"/{name}"}
        for j in range(1, model.njoints):
            self._paths[j] = f"{self._paths[int(model.parents[j])]}/{model.names[j]}"
        self.frames = {
            j: server.scene.add_frame(self._paths[j], show_axes=False)
            for j in range(1, model.njoints)
        }
        self._pos = {j: np.zeros(3) for j in self.frames}
        self.meshes = []
        for obj, p in zip(self.geom.geometryObjects, mesh_parts(arm_name, kind), strict=True):
            j = int(obj.parentJoint)
            parent = self._paths[j]
            pl = obj.placement
            self.meshes.append(
                server.scene.add_mesh_simple(
                    f"{parent}/{p.name}",
                    p.vertices,
                    p.faces,
                    color=color,
                    opacity=opacity,
                    flat_shading=low_poly,
                    cast_shadow=not low_poly and opacity is None,
                    receive_shadow=not low_poly,
                    position=np.array(pl.translation),
                    wxyz=_wxyz(pl.rotation),
                )
            )
        self._fid = self.arm.model.getFrameId(self.arm.spec.ee_frame)
        self._q: FloatArray | None = None
        self.updates = 0  # re-posings sent (diagnostics)
        self.style = (color, opacity)

    def set_style(self, color: tuple[int, int, int], opacity: float | None) -> None:
        """Recolour every mesh (sent only when the style changes)."""
        if (color, opacity) == self.style:
            return
        self.style = (color, opacity)
        for m in self.meshes:
            m.color = color
            m.opacity = opacity

    @property
    def visible(self) -> bool:
        return bool(self.root.visible)

    @visible.setter
    def visible(self, value: bool) -> None:
        if bool(self.root.visible) != value:
            self.root.visible = value

    def set_q(self, q: FloatArray) -> bool:
        """Pose the arm at ``q`` [rad]; returns whether anything was sent."""
        qa = np.asarray(q, dtype=np.float64)
        if self._q is not None and np.abs(qa - self._q).max() < MOVE_TOL_RAD:
            return False
        self._q = qa.copy()
        model = self.arm.model
        pin.forwardKinematics(model, self._data, qa)
        for j, h in self.frames.items():
            m = self._data.liMi[j]
            t = np.array(m.translation)
            if not np.array_equal(t, self._pos[j]):
                self._pos[j] = t
                h.position = t
            h.wxyz = _wxyz(m.rotation)
        self.updates += 1
        return True

    @property
    def q(self) -> FloatArray | None:
        """The joint angles the drawing was last posed at [rad] (None: never posed)."""
        return None if self._q is None else self._q.copy()

    def scene_ee(self) -> FloatArray:
        """End-effector position in the world [m] as the scene shows it: composed from
        the poses the drawing's frames hold in viser (what the browser draws)."""
        model = self.arm.model
        frame = model.frames[self._fid]
        m = pin.SE3(frame.placement)
        j = int(frame.parentJoint)
        while j > 0:
            h = self.frames[j]
            w, x, y, z = (float(v) for v in h.wxyz)
            rot = pin.Quaternion(w, x, y, z).toRotationMatrix()
            m = pin.SE3(rot, np.asarray(h.position, dtype=np.float64)) * m
            j = int(model.parents[j])
        return np.asarray(m.translation) + np.asarray(self.root.position, dtype=np.float64)

    def ee_world(self, q: FloatArray) -> pin.SE3:
        """End-effector pose in the world (base offset included) at ``q``."""
        pin.framesForwardKinematics(self.arm.model, self._data, np.asarray(q, dtype=np.float64))
        m = pin.SE3(self._data.oMf[self._fid])
        m.translation = m.translation + self.base
        return m

    def ee_path(self, qs: FloatArray) -> FloatArray:
        """World end-effector positions ``(n, 3)`` along joint trajectory ``qs (n, nq)``."""
        model, data = self.arm.model, self._data
        out = np.empty((len(qs), 3))
        for i, q in enumerate(qs):
            pin.framesForwardKinematics(model, data, np.asarray(q, dtype=np.float64))
            out[i] = data.oMf[self._fid].translation
        return out + self.base


class Trail:
    """A polyline (end-effector path) drawn as line segments."""

    def __init__(self, server: viser.ViserServer, name: str, color: tuple[int, int, int]) -> None:
        self.server = server
        self.name = name
        self.color = color
        self.handle: viser.LineSegmentsHandle | None = None

    def set(self, points: FloatArray | None) -> None:
        """Draw through ``points (n, 3)`` [m]; fewer than two points hide the trail."""
        if points is None or len(points) < 2:
            if self.handle is not None:
                self.handle.visible = False
            return
        segs = np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)
        if self.handle is None:
            self.handle = self.server.scene.add_line_segments(
                self.name, segs, self.color, thickness=3.0, thickness_units="screen"
            )
        else:
            self.handle.points = segs
            self.handle.visible = True


def base_of(index: int) -> tuple[float, float, float]:
    """Where object number ``index`` stands [m]."""
    return (0.0, ARM_SPACING_M * index, 0.0)


def setup_stage(server: viser.ViserServer, n_objects: int, *, low_poly: bool) -> None:
    """Ground grid, lights and a camera that frames every arm."""
    server.scene.set_up_direction("+z")
    width = max(3.0, ARM_SPACING_M * n_objects + 2.0)
    server.scene.add_grid(
        "/grid",
        width=width,
        height=3.0,
        cell_size=0.1,
        section_size=0.5,
        position=(0.0, ARM_SPACING_M * (n_objects - 1) / 2, 0.0),
        shadow_opacity=0.0 if low_poly else 0.125,
    )
    server.scene.configure_default_lights(enabled=True, cast_shadow=not low_poly)
    if low_poly:
        # No image-based lighting: sampling the environment map per pixel is most of a
        # frame in software WebGL. A hemisphere light stands in for its fill.
        server.scene.configure_environment_map(None)
        server.scene.add_light_hemisphere(
            "/fill", sky_color=(255, 255, 255), ground_color=(90, 90, 100), intensity=1.6
        )
    centre = np.array([0.3, ARM_SPACING_M * (n_objects - 1) / 2, 0.4])
    server.initial_camera.look_at = tuple(centre)
    server.initial_camera.position = tuple(centre + np.array([1.1, 0.8 + 0.4 * n_objects, 0.45]))

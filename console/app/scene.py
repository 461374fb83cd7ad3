"""The console's 3-D scene in viser: arms as measured, predicted, planned, shared.

Each drawn arm is an :class:`ArmDrawing`: one viser mesh per geometry object of
the Pinocchio :class:`~pinocchio.GeometryModel` under a parent frame at the arm's
base, posed by forward kinematics (nested joint frames, the meshes fixed in
them). Meshes are converted once per (arm, kind) and shared by every drawing. A
drawing skips the update when the configuration did not move (viser sends every
property change over the socket).

Low-poly mode is for headless browsers (software WebGL) and slow machines, where a
frame's cost is per triangle and per pixel: the collision meshes, coarsened (about 800
triangles for the Panda instead of 135,000; :data:`LOW_POLY_CELL_M`), no shadows,
viser's toon material (cheaper per pixel than its physically based one), one
directional and a hemisphere light instead of the environment map's image-based
lighting, a ground grid of 0.5 m lines instead of viser's grid plane, and the page
drawn at half resolution (:data:`LOW_POLY_DPR`).

Colours (RGB) are fixed here so every console looks the same:
measured = light grey (solid), predicted now = blue (translucent),
target / plan = orange (translucent), shared intent = green (translucent),
other groups' arms (monitoring) = dark grey.

The predicted-now ghost says what it rests on (:data:`GHOST_STYLE`): blue while
every command from the measurement to now is known, amber and fainter while it
follows the console's own plan as a stand-in for shared commands it has not
received, grey and faintest while no command is known and the arm is assumed to
hold; greyish blue and faint while its commands are known but its next measurement
is overdue (:func:`ghost_style`; :mod:`mmteleop.console.agent.information`).
"""

from __future__ import annotations

import html
import json
import weakref
from dataclasses import dataclass
from functools import cache
from typing import ClassVar

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import trimesh
import viser

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
from mmteleop.robot_model.model import GeometryKind, load_arm

MEASURED = (200, 200, 205)
PREDICTED = (40, 120, 255)
TARGET = (255, 140, 0)
SHARED = (20, 170, 80)
MONITOR = (110, 110, 115)
UNSURE = (245, 170, 20)  # the ghost follows the console's own plan as a stand-in
HOLDING = (150, 150, 175)  # the ghost assumes the arm holds (no command known)
OVERDUE = (120, 150, 200)  # commands known, but the next measurement is overdue
GHOST_STYLE: dict[str, tuple[tuple[int, int, int], float]] = {
    "known": (PREDICTED, 0.35),
    "own_plan": (UNSURE, 0.28),
    "hold": (HOLDING, 0.2),
    "none": (HOLDING, 0.2),
    "overdue": (OVERDUE, 0.2),
}
"""Colour and opacity of the ghost per :class:`~mmteleop.console.agent.book.GhostBasis` value, and
``overdue``: every command known, but the next measurement is overdue."""


def ghost_style(kind: str, complete: bool = True) -> tuple[tuple[int, int, int], float]:
    """The ghost's colour and opacity: by what it rests on (``kind``, a
    :class:`~mmteleop.console.agent.book.GhostBasis` value), drawn as uncertain while its
    information is not ``complete`` (:mod:`mmteleop.console.agent.information`): a ghost on known
    commands whose next measurement is overdue is greyish blue and faint; one that is unsure of its
    commands is amber or grey (it is uncertain already)."""
    if kind == "known" and not complete:
        return GHOST_STYLE["overdue"]
    return GHOST_STYLE[kind]


LOW_POLY_DPR = 0.5
"""Pixel ratio of the low-poly page (viser's ``fixedDpr`` page parameter): a quarter of
the pixels of a 1:1 canvas, and the frame's cost is per pixel in software WebGL."""
ARM_SPACING_M = 1.2  # [m] objects are drawn side by side along y
LOW_POLY_CELL_M = 0.03
"""[m] Grid the low-poly meshes are coarsened on (:func:`coarsen`): the Panda's collision
meshes from 2,396 to 798 triangles, their outline unchanged to the eye at the console's
distance. SwiftShader pays per triangle (about 7 us each with multisampling, 12,000
small triangles alone hold a page at 20 frames/s), so with five arms drawn this is the
largest share of a low-poly frame (``benchmarks/bench_ceiling.py``, ``bench_frames.py``)."""
COARSEN_MIN_FACES = 50  # parts with fewer faces are not coarsened (:func:`joint_meshes`)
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


def coarsen(part: MeshPart, cell_m: float) -> MeshPart:
    """``part`` with its vertices clustered on a grid of ``cell_m`` (vertex clustering):
    the vertices of a cell become their mean, faces that collapse are dropped. Fewer
    triangles for software WebGL, whose cost per frame grows with the triangles drawn."""
    v = part.vertices.astype(np.float64)
    key = np.floor((v - v.min(axis=0)) / cell_m).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    n = int(inv.max()) + 1
    verts = np.zeros((n, 3))
    np.add.at(verts, inv, v)
    verts /= np.bincount(inv, minlength=n)[:, None]
    faces = inv[part.faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[keep]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]
    return MeshPart(part.name, verts.astype(np.float32), faces.astype(np.uint32))


@cache
def joint_meshes(
    arm_name: str, kind: GeometryKind, cell_m: float | None = None
) -> tuple[tuple[int, MeshPart], ...]:
    """The arm's geometry merged per parent joint, in the joint's frame (cached);
    ``cell_m``: coarsened on that grid (:func:`coarsen`).

    A joint's geometry objects move together (the Panda's link 7, hand and eight
    finger boxes all hang on joint 7), so they are one mesh: one draw call per joint
    instead of one per geometry object (17 -> 8 for the Panda).
    """
    geom = load_arm(arm_name).geometry(kind)
    by_joint: dict[int, list[tuple[MeshPart, pin.SE3]]] = {}
    for obj, part in zip(geom.geometryObjects, mesh_parts(arm_name, kind), strict=True):
        if cell_m is not None and len(part.faces) > COARSEN_MIN_FACES:
            part = coarsen(part, cell_m)  # (small parts, the fingers' boxes, stay whole)
        by_joint.setdefault(int(obj.parentJoint), []).append((part, obj.placement))
    out = []
    for j, items in sorted(by_joint.items()):
        verts, faces, n = [], [], 0
        for part, pl in items:
            rot = np.asarray(pl.rotation, dtype=np.float64)
            verts.append(part.vertices.astype(np.float64) @ rot.T + np.asarray(pl.translation))
            faces.append(part.faces + n)
            n += len(part.vertices)
        merged = MeshPart(
            items[0][0].name,
            np.concatenate(verts).astype(np.float32),
            np.concatenate(faces).astype(np.uint32),
        )
        out.append((j, merged))
    return tuple(out)


def wxyz_of(rotation: FloatArray) -> FloatArray:
    """A rotation matrix as the (w, x, y, z) quaternion viser takes."""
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
        self.paths = {0: f"/{name}"}
        for j in range(1, model.njoints):
            self.paths[j] = f"{self.paths[int(model.parents[j])]}/{model.names[j]}"
        self.frames = {
            j: server.scene.add_frame(self.paths[j], show_axes=False)
            for j in range(1, model.njoints)
        }
        self._pos = {j: np.zeros(3) for j in self.frames}
        self.meshes = [
            server.scene.add_mesh_simple(
                f"{self.paths[j]}/{p.name}",
                p.vertices,
                p.faces,
                color=color,
                opacity=opacity,
                material="toon3" if low_poly else "standard",
                flat_shading=low_poly,
                cast_shadow=not low_poly and opacity is None,
                receive_shadow=not low_poly,
            )
            for j, p in joint_meshes(arm_name, kind, LOW_POLY_CELL_M if low_poly else None)
        ]
        # A revolute joint's frame turns with its own angle only: it is re-sent when
        # that angle moved (index into q per frame, None: not one angle).
        self._qidx = {
            j: int(model.joints[j].idx_q) if model.joints[j].nq == 1 else None for j in self.frames
        }
        self._sent: FloatArray | None = None  # q at which each frame was last sent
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
        sent = self._sent
        for j, h in self.frames.items():
            i = self._qidx[j]
            if sent is not None and i is not None and abs(qa[i] - sent[i]) < MOVE_TOL_RAD:
                continue  # this joint did not move: its frame's pose stands
            m = self._data.liMi[j]
            t = np.array(m.translation)
            if not np.array_equal(t, self._pos[j]):
                self._pos[j] = t
                h.position = t
            h.wxyz = wxyz_of(m.rotation)
            if sent is not None and i is not None:
                sent[i] = qa[i]
        if sent is None:
            self._sent = qa.copy()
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


def add_line_grid(
    server: viser.ViserServer,
    name: str,
    *,
    width: float,
    height: float,
    position: tuple[float, float, float],
    cell_size: float = 0.1,
    section_size: float = 0.5,
) -> viser.LineSegmentsHandle:
    """A ground grid as one line-segments node (the cells faint, the sections darker).

    viser's grid is a plane whose fragment shader draws the lines: every pixel it
    covers is shaded, a large share of a software-rendered frame; lines cover a few.
    """
    x0, y0 = position[0] - width / 2, position[1] - height / 2
    segs, cols = [], []
    for axis, (n, length) in enumerate(((width, height), (height, width))):
        for k in range(round(n / cell_size) + 1):
            c = k * cell_size
            section = abs(c / section_size - round(c / section_size)) < 1e-6
            a = (x0 + c, y0) if axis == 0 else (x0, y0 + c)
            b = (x0 + c, y0 + length) if axis == 0 else (x0 + length, y0 + c)
            segs.append([[a[0], a[1], position[2]], [b[0], b[1], position[2]]])
            cols.append((140, 140, 140) if section else (205, 205, 205))
    pts = np.asarray(segs, dtype=np.float32)
    colors = np.repeat(np.asarray(cols, dtype=np.uint8)[:, None, :], 2, axis=1)
    return server.scene.add_line_segments(
        name, pts, colors, thickness=1.0, thickness_units="screen"
    )


AXIS_COLORS = ((204, 0, 0), (0, 204, 0), (0, 0, 204))  # x, y, z as viser draws a frame's axes


def add_marker(
    server: viser.ViserServer, name: str, *, length: float, low_poly: bool
) -> viser.FrameHandle | viser.LineSegmentsHandle:
    """A point marked by the world's x, y, z axes (red, green, blue), ``length`` [m] each.

    viser's frame draws its axes as cylinders around a sphere of 960 triangles, which
    software WebGL pays for as much as a coarsened arm; in low-poly mode the axes are three
    line segments (one draw call, a few triangles): 31.1 vs 30.0 frames/s for the same
    scene, interleaved (``benchmarks/bench_frames.py``, variant ``now_frame_axes``).
    """
    if not low_poly:
        return server.scene.add_frame(name, axes_length=length, axes_radius=0.004)
    pts = np.zeros((3, 2, 3), dtype=np.float32)
    for i in range(3):
        pts[i, 1, i] = length
    colors = np.repeat(np.asarray(AXIS_COLORS, dtype=np.uint8)[:, None, :], 2, axis=1)
    return server.scene.add_line_segments(
        name, pts, colors, thickness=3.0, thickness_units="screen"
    )


def base_of(index: int) -> tuple[float, float, float]:
    """Where object number ``index`` stands [m]."""
    return (0.0, ARM_SPACING_M * index, 0.0)


HIDE_IDLE_BACKGROUND_JS = """(() => {
  if (window.__mmteleopIdleBackground) return;
  window.__mmteleopIdleBackground = true;
  const tick = () => {
    const scene = window.__viserMutable ? window.__viserMutable.scene : null;
    if (!scene) return;
    for (const o of scene.children) {
      const u = o.material ? o.material.uniforms : null;
      if (u && u.depthMap !== undefined && u.enabled !== undefined) o.visible = !!u.enabled.value;
    }
  };
  tick();
  setInterval(tick, 1000);
})()"""
"""Page script: hides viser's background-image quad while no background image is set.

viser draws a full-screen quad in every frame whose fragment shader discards every
pixel when no image is set (and writes depth, so no early depth test skips it): no
pixel changes, but software WebGL runs the shader over the whole canvas. The script
finds that mesh (a direct child of the scene with the ``enabled`` and ``depthMap``
uniforms) through the scene viser exposes on ``window.__viserMutable`` and shows it
exactly when its image is enabled; checked once a second, and it does nothing if a
later viser no longer exposes the scene."""


SOFTWARE_NOTICE_JS = """(() => {
  if (window.__mmteleopSoftwareNotice) return;
  window.__mmteleopSoftwareNotice = true;
  let renderer = "";
  try {
    const gl = document.createElement("canvas").getContext("webgl2");
    const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    renderer = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
  } catch (e) {}
  const soft = /swiftshader|llvmpipe|softpipe|software/i.test(renderer);
  window.__mmteleopSoftwareWebGL = soft;
  if (!soft) return;
  const note = document.createElement("div");
  note.dataset.testid = "software-webgl";
  note.textContent = "WebGL in software (no GPU): each frame costs the CPU";
  note.title = renderer;
  note.style.cssText = "position:fixed;left:8px;bottom:6px;z-index:5;font:11px sans-serif;" +
    "color:#495057;background:rgba(255,255,255,0.7);padding:1px 6px;border-radius:3px;" +
    "pointer-events:none";
  document.body.appendChild(note);
  const hide = () => {
    for (const el of document.querySelectorAll("[class*='Notification-root']")) {
      if ((el.textContent || "").includes("Software WebGL rendering detected")) {
        el.style.display = "none";
        window.__mmteleopNoticeHidden = true;
      }
    }
  };
  hide();
  new MutationObserver(hide).observe(document.body, { childList: true, subtree: true });
})()"""
"""Page script: in a browser that renders WebGL in software (the renderer string names
SwiftShader, llvmpipe, softpipe or "software", as viser's own check), hides viser's
"Software WebGL rendering detected" notification, which covers the scene and cannot be
closed, and puts a one-line note in the scene's bottom-left corner instead."""


LEGEND = (
    (MEASURED, "measured: the arm as last measured (as old as the delay back)"),
    (PREDICTED, "predicted now: the ghost (amber, grey or pale: unsure, see Status)"),
    (TARGET, "your target and plan (what Send sends)"),
    (SHARED, "shared: the group's fused command"),
    (MONITOR, "another group's arm (you only watch it)"),
)
"""The scene's legend: colour and meaning of every drawn arm."""


def legend_js() -> str:
    """Page script: the legend (:data:`LEGEND`) in the scene's top-left corner."""
    rows = "".join(
        f'<div><span style="display:inline-block;width:10px;height:10px;margin-right:5px;'
        f'background:rgb{c};border:1px solid #555"></span>{html.escape(t)}</div>'
        for c, t in LEGEND
    )
    box = (
        f'<div data-testid="scene-legend" style="position:fixed;left:8px;top:8px;z-index:5;'
        f"font:12px sans-serif;color:#212529;background:rgba(255,255,255,0.8);"
        f'padding:4px 8px;border-radius:4px;pointer-events:none">{rows}</div>'
    )
    return (
        "(() => { if (window.__mmteleopLegend) return; window.__mmteleopLegend = true;"
        f" const t = document.createElement('template'); t.innerHTML = {json.dumps(box)};"
        " document.body.appendChild(t.content.firstChild); })()"
    )


LABEL_OVERLAY_JS = """(() => {
  if (window.__mmteleopLabels) return;
  window.__mmteleopLabels = true;
  const boxes = new Map();
  const step = () => {
    const m = window.__viserMutable;
    for (const src of document.querySelectorAll("[data-mmteleop-label]")) {
      const name = src.dataset.mmteleopLabel;
      let box = boxes.get(name);
      if (!box) {
        box = document.createElement("div");
        box.dataset.testid = "scene-label";
        box.dataset.node = name;
        box.style.cssText = "position:fixed;left:0;top:0;z-index:4;pointer-events:none;" +
          "font:12px sans-serif;color:#212529;background:rgba(255,255,255,0.75);" +
          "padding:1px 5px;border-radius:3px;max-width:22em;display:none";
        document.body.appendChild(box);
        boxes.set(name, box);
      }
      const text = src.textContent || "";
      if (box.textContent !== text) box.textContent = text;
      const node = m && m.nodeRefFromName ? m.nodeRefFromName[name] : undefined;
      let css = "none";
      if (node && m.camera && m.canvas) {
        const v = node.getWorldPosition(m.camera.position.clone()).project(m.camera);
        const r = m.canvas.getBoundingClientRect();
        const x = r.left + ((v.x + 1) / 2) * r.width;
        const y = r.top + ((1 - v.y) / 2) * r.height;
        if (Math.abs(v.z) < 1 && x >= r.left && x < r.right && y > r.top && y <= r.bottom) {
          css = `translate(${Math.round(x)}px, ${Math.round(y)}px) translateY(-100%)`;
        }
      }
      if (css === "none") {
        if (box.style.display !== "none") box.style.display = "none";
      } else if (box.style.transform !== css || box.style.display === "none") {
        box.style.transform = css;
        box.style.display = "";
      }
    }
    requestAnimationFrame(step);
  };
  requestAnimationFrame(step);
})()"""
"""Page script: every :class:`SceneLabel` as page text over the scene. Each frame it
projects the label's scene node (viser's ``nodeRefFromName``, with its camera and
canvas from ``window.__viserMutable``) to the page and moves a text box there (its
bottom-left corner at the point), with the text of the label's hidden GUI element;
the box hides while the point is off the canvas."""


class SceneLabel:
    """An arm's label in the scene, drawn as page text (HTML) at the page's resolution.

    viser's ``scene.add_label`` draws its text into the WebGL canvas, so a low-poly page
    (``fixedDpr`` :data:`LOW_POLY_DPR`) showed it at half resolution, blurred. Here the
    scene holds only an invisible node at ``position`` (an axes-less frame named
    ``name``), the text lives in a hidden GUI element, and :data:`LABEL_OVERLAY_JS`
    draws it as a page element over the node, crisp whatever the canvas's pixel ratio.
    ``text`` reads and sets it, as on viser's label handle.
    """

    _scripted: ClassVar[weakref.WeakSet[viser.ViserServer]] = weakref.WeakSet()

    def __init__(
        self,
        server: viser.ViserServer,
        name: str,
        text: str,
        *,
        position: tuple[float, float, float] | FloatArray,
    ) -> None:
        if server not in SceneLabel._scripted:
            SceneLabel._scripted.add(server)
            js = html.escape(LABEL_OVERLAY_JS, quote=True)
            server.gui.add_html(
                f'<img src="data:," alt="" style="display:none" onerror="{js}">', order=1e9
            )
        self.name = name if name.startswith("/") else f"/{name}"
        self._text = text
        self.anchor = server.scene.add_frame(
            self.name, show_axes=False, position=np.asarray(position, dtype=np.float64)
        )
        self.html = server.gui.add_html(self._html(text), order=1e9)

    def _html(self, text: str) -> str:
        name = html.escape(self.name, quote=True)
        return f'<div data-mmteleop-label="{name}" style="display:none">{html.escape(text)}</div>'

    @property
    def text(self) -> str:
        return self._text

    @text.setter
    def text(self, value: str) -> None:
        if value != self._text:
            self._text = value
            self.html.content = self._html(value)


def scene_legend(server: viser.ViserServer) -> viser.GuiHtmlHandle:
    """Run :func:`legend_js` in every page (as :func:`hide_idle_background`)."""
    js = html.escape(legend_js(), quote=True)
    return server.gui.add_html(
        f'<img src="data:," alt="" style="display:none" onerror="{js}">', order=1e9
    )


def software_notice(server: viser.ViserServer) -> viser.GuiHtmlHandle:
    """Run :data:`SOFTWARE_NOTICE_JS` in every page (as :func:`hide_idle_background`)."""
    js = html.escape(SOFTWARE_NOTICE_JS, quote=True)
    return server.gui.add_html(
        f'<img src="data:," alt="" style="display:none" onerror="{js}">', order=1e9
    )


def hide_idle_background(server: viser.ViserServer) -> viser.GuiHtmlHandle:
    """Run :data:`HIDE_IDLE_BACKGROUND_JS` in every page (viser runs no page scripts of
    its own: an HTML element's image that fails to load runs it from ``onerror``)."""
    js = html.escape(HIDE_IDLE_BACKGROUND_JS, quote=True)
    return server.gui.add_html(
        f'<img src="data:," alt="" style="display:none" onerror="{js}">', order=1e9
    )


def setup_stage(server: viser.ViserServer, n_objects: int, *, low_poly: bool) -> None:
    """Ground grid, lights and a camera that frames every arm."""
    server.scene.set_up_direction("+z")
    software_notice(server)
    scene_legend(server)
    width = max(3.0, ARM_SPACING_M * n_objects + 2.0)
    middle = (0.0, ARM_SPACING_M * (n_objects - 1) / 2, 0.0)
    if low_poly:
        # Software WebGL pays per pixel: viser's grid plane shades every pixel it
        # covers (a quarter of a frame), and every long line costs (the 0.1 m cells
        # as lines cost as much as the plane): the 0.5 m sections only, as lines.
        add_line_grid(server, "/grid", width=width, height=3.0, position=middle, cell_size=0.5)
        # No image-based lighting (sampling the environment map per pixel was most of
        # a frame), one directional light instead of viser's two, a hemisphere fill.
        server.scene.configure_default_lights(enabled=False, cast_shadow=False)
        server.scene.configure_environment_map(None)
        server.scene.add_light_directional(
            "/sun", color=(255, 255, 255), intensity=2.0, position=(1.0, 0.5, 2.0)
        )
        server.scene.add_light_hemisphere(
            "/fill", sky_color=(255, 255, 255), ground_color=(90, 90, 100), intensity=1.6
        )
        hide_idle_background(server)  # a full-screen pass that draws nothing
    else:
        server.scene.add_grid(
            "/grid",
            width=width,
            height=3.0,
            cell_size=0.1,
            section_size=0.5,
            position=middle,
            shadow_opacity=0.125,
        )
        server.scene.configure_default_lights(enabled=True, cast_shadow=True)
    centre = np.array([0.3, ARM_SPACING_M * (n_objects - 1) / 2, 0.4])
    server.initial_camera.look_at = tuple(centre)
    server.initial_camera.position = tuple(centre + np.array([1.1, 0.8 + 0.4 * n_objects, 0.45]))
    # viser's default field of view (75 deg) left one arm a fifth of the view's height
    # (1280x800 screenshot); 40 deg frames it; wider for a longer row of arms.
    server.initial_camera.fov = float(np.radians(40.0 if n_objects <= 3 else 60.0))

"""Where the browser's frames go: the console's low-poly scene, one factor at a time.

A viser server holds the scene the console draws for two Pandas (c1's own arm and a
monitored one: each measured arm and its predicted-now ghost move, c1's target ghost
stands still, a trail, labels, the end-effector axes, the grid, the lights), re-posed
at the console's 32 Hz by a thread. Headless Debian chromium (SwiftShader's software
WebGL) shows it; for each variant, which changes one factor from the reference,
the page counts over ``--seconds``:

* frames drawn per second (``requestAnimationFrame`` callbacks in which WebGL drew:
  viser renders on demand, see ``benchmarks/bench_console.py``);
* draw calls per drawn frame;
* CPU seconds per second of chromium's renderer (the page's JavaScript: viser's
  message handling, three.js) and of its GPU process (SwiftShader rasterising), and
  of this Python process (the scene updates).

Variants (``--variants a,b,...``; ``ref`` is the console's low-poly scene of the
previous commit, one mesh per geometry object; ``now`` what ``console/app/scene.py`` draws
now; the ``no_msaa`` and ``no_preserve`` ones override the page's WebGL context
attributes, ``*_no_msaa`` adds a chromium flag: diagnoses, viser does not offer them):
see :data:`VARIANTS`. Each variant runs ``--repeats`` times, interleaved, so a
change in the machine's load falls on all of them alike.

Run: ``.venv/bin/python -m benchmarks.bench_frames [--seconds 5] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import pinocchio as pin
import viser

from benchmarks.bench_console import (
    CHROMIUM,
    CHROMIUM_ARGS,
    COUNT_DRAWS_JS,
    RAF_JS,
    chromium_cpu,
)
from mmteleop.checks import FloatArray
from mmteleop.console.app import scene
from mmteleop.console.app.scene import ArmDrawing, Trail, base_of

CONTEXT_JS = """(attrs) => {
  const get = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, a) {
    if (type === "webgl2" || type === "webgl") a = Object.assign({}, a, attrs);
    return get.call(this, type, a);
  };
}"""
"""Page init script: WebGL context attributes overridden (a diagnosis only: viser's page
asks for an antialiased context that preserves its drawing buffer)."""


@dataclass(frozen=True)
class Variant:
    """One scene configuration (the reference: the console's low-poly scene before)."""

    per_object: bool = True  # one mesh per geometry object (17 per Panda), else per joint
    ghost_opacity: float | None = 0.35  # None: opaque ghosts
    grid: str = "shader"  # viser's grid plane, "lines" (line segments), "none"
    labels: bool = True
    axes: bool = True  # the end-effector frame's axes
    axes_lines: bool = False  # ... as line segments (scene.add_marker), else viser's frame
    trail: bool = True
    default_lights: bool = True  # viser's two directional lights
    hemisphere: bool = True
    own_light: bool = False  # one directional light of our own
    env_map: bool = False
    dpr: float | None = None  # the page's fixedDpr (None: viser's adaptive DPR)
    msaa: bool = True
    preserve: bool = True  # preserveDrawingBuffer (viser's page asks for it)
    arms: bool = True  # no arms at all: the frame's fixed cost
    moving: bool = True  # the arms move at 32 Hz (else one small change per tick)
    material: str = "standard"
    viewport: tuple[int, int] = (1280, 800)
    ghosts: bool = True  # the predicted and target ghosts are drawn at all
    browser_args: tuple[str, ...] = ()  # chromium flags beside the tests' ones
    cell_m: float | None = None  # meshes coarsened on this grid (scene.coarsen)
    bg_pass: bool = True  # viser's idle background quad drawn (scene.hide_idle_background)
    skinned: bool = False  # each arm one skinned mesh (one draw call), its joints as bones
    gizmo: bool = False  # the target's transform gizmo (the console shows it while in control)


REF = Variant()
NOW = replace(
    REF,
    per_object=False,
    grid="sections",
    default_lights=False,
    own_light=True,
    material="toon3",
    dpr=scene.LOW_POLY_DPR,
    cell_m=scene.LOW_POLY_CELL_M,
    bg_pass=False,
    axes_lines=True,
    gizmo=True,
)
"""What ``console/app/scene.py`` draws in low-poly mode now (the page at ``fixedDpr``)."""
EMPTY = replace(REF, arms=False, grid="none", labels=False, axes=False, trail=False)
NO_MSAA = ("--webgl-antialiasing-mode=none",)
"""A chromium flag (not the tests'): WebGL without multisampling."""
VARIANTS: dict[str, Variant] = {
    "ref": REF,
    # one factor off the reference
    "per_joint": replace(REF, per_object=False),
    "opaque_ghosts": replace(REF, ghost_opacity=None),
    "no_ghosts": replace(REF, ghosts=False),
    "no_grid": replace(REF, grid="none"),
    "line_grid": replace(REF, grid="lines"),
    "section_grid": replace(REF, grid="sections"),
    "no_labels": replace(REF, labels=False),
    "no_axes": replace(REF, axes=False),
    "no_trail": replace(REF, trail=False),
    "hemi_only": replace(REF, default_lights=False),
    "one_sun": replace(REF, default_lights=False, own_light=True),
    "toon": replace(REF, material="toon3"),
    "env_map": replace(REF, env_map=True, hemisphere=False),
    "static": replace(REF, moving=False),
    "dpr_0.5": replace(REF, dpr=0.5),
    "dpr_0.75": replace(REF, dpr=0.75),
    "dpr_1": replace(REF, dpr=1.0),
    "small_view": replace(REF, viewport=(800, 500)),
    "no_msaa": replace(REF, msaa=False),
    "no_preserve": replace(REF, preserve=False),
    # the frame's fixed cost: a page drawing one dot
    "empty": EMPTY,
    "empty_dpr_0.5": replace(EMPTY, dpr=0.5),
    "empty_dpr_0.5_no_msaa": replace(EMPTY, dpr=0.5, browser_args=NO_MSAA),
    # the console now, and what each of its choices gives back
    "now": NOW,
    "now_dpr_adaptive": replace(NOW, dpr=None),
    "now_standard": replace(NOW, material="standard"),
    "now_viser_lights": replace(NOW, default_lights=True, own_light=False),
    "now_no_msaa": replace(NOW, browser_args=NO_MSAA),
    "now_no_grid": replace(NOW, grid="none"),
    "now_grid_plane": replace(NOW, grid="shader"),
    "now_full_mesh": replace(NOW, cell_m=None),  # the collision meshes as they are
    "now_bg_pass": replace(NOW, bg_pass=True),  # viser's full-screen background quad
    "now_cell_0.02": replace(NOW, cell_m=0.02),
    "now_cell_0.04": replace(NOW, cell_m=0.04),
    "now_no_ghosts": replace(NOW, ghosts=False),
    "now_frame_axes": replace(NOW, axes_lines=False),  # viser's frame: cylinders, a sphere
    "now_no_axes": replace(NOW, axes=False),
    "now_no_decorations": replace(NOW, grid="none", labels=False, axes=False, trail=False),
    "now_no_gizmo": replace(NOW, gizmo=False),
    "now_no_labels": replace(NOW, labels=False),
    "now_no_trail": replace(NOW, trail=False),
    "now_opaque_ghosts": replace(NOW, ghost_opacity=None),
    "now_cell_0.05": replace(NOW, cell_m=0.05),
    "now_dpr_0.4": replace(NOW, dpr=0.4),
    "now_skinned": replace(NOW, skinned=True),  # 11 draw calls a frame instead of 46
}


class SkinnedArm(ArmDrawing):
    """An arm drawn as one skinned mesh: each joint's mesh is bound to a bone, posed at
    the joint's placement in the arm's base frame (viser's bones are flat children of
    the mesh's parent), so the whole arm is one draw call."""

    def __init__(self, srv: viser.ViserServer, v: Variant, name: str, **kw: object) -> None:
        super().__init__(srv, name, "panda", low_poly=True, **kw)  # type: ignore[arg-type]
        for m in self.meshes:
            m.remove()
        model = self.arm.model
        pin.forwardKinematics(model, self._data, np.asarray(self.arm.home, dtype=np.float64))
        parts = scene.joint_meshes("panda", "collision", v.cell_m)
        self._joints = [j for j, _ in parts]
        verts, faces, weights, n = [], [], [], 0
        for b, (j, p) in enumerate(parts):
            pose = self._data.oMi[j]
            verts.append(p.vertices @ np.asarray(pose.rotation).T + np.asarray(pose.translation))
            faces.append(p.faces + n)
            w = np.zeros((len(p.vertices), len(parts)), dtype=np.float32)
            w[:, b] = 1.0
            weights.append(w)
            n += len(p.vertices)
        color, opacity = self.style
        self.skin = srv.scene.add_mesh_skinned(
            f"/{name}/skin",
            np.concatenate(verts).astype(np.float32),
            np.concatenate(faces).astype(np.uint32),
            bone_wxyzs=np.array([scene.wxyz_of(self._data.oMi[j].rotation) for j in self._joints]),
            bone_positions=np.array([self._data.oMi[j].translation for j in self._joints]),
            skin_weights=np.concatenate(weights),
            color=color,
            opacity=opacity,
            material="toon3",
            flat_shading=True,
            cast_shadow=False,
            receive_shadow=False,
        )
        self.meshes = []

    def set_q(self, q: FloatArray) -> bool:
        qa = np.asarray(q, dtype=np.float64)
        pin.forwardKinematics(self.arm.model, self._data, qa)
        self._q = qa.copy()
        for bone, j in zip(self.skin.bones, self._joints, strict=True):
            pose = self._data.oMi[j]
            bone.wxyz = scene.wxyz_of(pose.rotation)
            bone.position = np.array(pose.translation)
        self.updates += 1
        return True


def drawing(
    srv: viser.ViserServer,
    v: Variant,
    name: str,
    base: tuple[float, float, float],
    color: tuple[int, int, int],
    opacity: float | None = None,
) -> ArmDrawing:
    """An arm drawn as variant ``v`` says: the console's frames and posing, the meshes
    one per geometry object (the previous commit) or one per joint, in ``v.material``
    (or one skinned mesh, :class:`SkinnedArm`)."""
    if v.skinned:
        return SkinnedArm(srv, v, name, base=base, color=color, opacity=opacity)
    d = ArmDrawing(srv, name, "panda", base=base, color=color, opacity=opacity, low_poly=True)
    for m in d.meshes:
        m.remove()
    material: Literal["standard", "toon3"] = "toon3" if v.material == "toon3" else "standard"
    kw = {"color": color, "opacity": opacity, "material": material, "flat_shading": True}
    if v.per_object:
        parts = scene.mesh_parts("panda", "collision")
        d.meshes = [
            srv.scene.add_mesh_simple(
                f"{d.paths[int(obj.parentJoint)]}/{p.name}_part",
                p.vertices,
                p.faces,
                cast_shadow=False,
                receive_shadow=False,
                position=np.array(obj.placement.translation),
                wxyz=scene.wxyz_of(obj.placement.rotation),
                **kw,  # type: ignore[arg-type]
            )
            for obj, p in zip(d.geom.geometryObjects, parts, strict=True)
        ]
    else:
        d.meshes = [
            srv.scene.add_mesh_simple(
                f"{d.paths[j]}/{p.name}_joint",
                p.vertices,
                p.faces,
                cast_shadow=False,
                receive_shadow=False,
                **kw,  # type: ignore[arg-type]
            )
            for j, p in scene.joint_meshes("panda", "collision", v.cell_m)
        ]
    return d


def build(srv: viser.ViserServer, v: Variant) -> tuple[list[ArmDrawing], threading.Event]:
    """The scene of variant ``v`` and a thread re-posing its moving drawings."""
    srv.scene.set_up_direction("+z")
    # one GUI element in every variant (the same page layout): the console's page
    # script that hides viser's idle background quad, or an empty one
    if v.bg_pass:
        srv.gui.add_html('<img src="data:," alt="" style="display:none">', order=1e9)
    else:
        scene.hide_idle_background(srv)
    if v.grid in ("lines", "sections"):
        cell = 0.1 if v.grid == "lines" else 0.5
        scene.add_line_grid(
            srv, "/grid", width=4.4, height=3.0, position=(0.0, 0.6, 0.0), cell_size=cell
        )
    elif v.grid == "shader":
        srv.scene.add_grid(
            "/grid", width=4.4, height=3.0, cell_size=0.1, section_size=0.5,
            position=(0.0, 0.6, 0.0), shadow_opacity=0.0,
        )  # fmt: skip
    srv.scene.configure_default_lights(enabled=v.default_lights, cast_shadow=False)
    if v.env_map:
        srv.scene.configure_environment_map("warehouse")
    else:
        srv.scene.configure_environment_map(None)
    if v.own_light:
        srv.scene.add_light_directional("/sun", intensity=2.0, position=(1.0, 0.5, 2.0))
    if v.hemisphere:
        srv.scene.add_light_hemisphere(
            "/fill", sky_color=(255, 255, 255), ground_color=(90, 90, 100), intensity=1.6
        )
    centre = np.array([0.3, 0.6, 0.4])
    srv.initial_camera.look_at = tuple(centre)
    srv.initial_camera.position = tuple(centre + np.array([1.1, 1.6, 0.45]))
    moving: list[ArmDrawing] = []
    home = np.array(scene.load_arm("panda").home)
    for i in range(2 if v.arms else 0):
        base = base_of(i)
        moving.append(drawing(srv, v, f"g{i}/measured", base, scene.MEASURED))
        if v.ghosts:
            moving.append(
                drawing(srv, v, f"g{i}/predicted", base, scene.PREDICTED, v.ghost_opacity)
            )
        if v.labels:
            srv.scene.add_label(f"/g{i}_label", f"g{i}: measured 0.0 s ago", position=base)
    if v.ghosts and v.arms:
        opacity = None if v.ghost_opacity is None else 0.3
        target = drawing(srv, v, "g0/target", base_of(0), scene.TARGET, opacity)
        target.set_q(home + 0.3)
    if v.trail and v.arms:
        Trail(srv, "/g0_trail", scene.PREDICTED).set(
            moving[0].ee_path(home + np.linspace(0, 0.5, 30)[:, None])
        )
    ee = (
        scene.add_marker(srv, "/ee", length=0.1, low_poly=v.axes_lines)
        if v.axes
        else srv.scene.add_frame("/ee", show_axes=False)
    )
    if v.gizmo:  # as the console's panel adds it (console/app/controls.py)
        srv.scene.add_transform_controls(
            "/target_gizmo", scale=0.2, depth_test=False, disable_sliders=True,
            position=(0.4, 0.0, 0.5),
        )  # fmt: skip
    dot = srv.scene.add_icosphere("/dot", radius=0.005, color=(0, 0, 0), position=(0, 0, 0))
    stop = threading.Event()

    def run() -> None:
        k = 0
        while not stop.wait(1 / 32):
            k += 1
            t = k / 32
            if v.moving and moving:
                for n, d in enumerate(moving):
                    d.set_q(home + 0.4 * np.sin(0.7 * t + 0.3 * n))
                ee.position = moving[0].ee_world(moving[0].q).translation  # type: ignore[arg-type]
            else:
                dot.position = (0.0, 0.0, 1e-3 * (k % 2))  # keeps the page drawing

    threading.Thread(target=run, daemon=True).start()
    return moving, stop


def _own_cpu() -> float:
    t = os.times()
    return t.user + t.system


def measure(browser: object, name: str, v: Variant, seconds: float) -> dict[str, float]:
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    _, stop = build(srv, v)
    page = browser.new_page(viewport={"width": v.viewport[0], "height": v.viewport[1]})  # type: ignore[attr-defined]
    try:
        page.add_init_script(COUNT_DRAWS_JS)
        attrs = {
            k: False
            for k, on in (("antialias", v.msaa), ("preserveDrawingBuffer", v.preserve))
            if not on
        }
        if attrs:
            page.add_init_script(f"({CONTEXT_JS})({json.dumps(attrs)})")
        url = f"http://127.0.0.1:{srv.get_port()}/"
        if v.dpr is not None:
            url += f"?fixedDpr={v.dpr}"
        page.goto(url)
        page.wait_for_function("window.__draws > 20", timeout=60_000)
        time.sleep(4.0)  # warm-up: shaders compiled, adaptive DPR settled
        c0, p0, t0 = chromium_cpu(), _own_cpu(), time.perf_counter()
        _, drawn, draws, ms = page.evaluate(RAF_JS, seconds * 1e3)
        c1, p1, dt = chromium_cpu(), _own_cpu(), time.perf_counter() - t0
    finally:
        page.close()
        stop.set()
        srv.stop()
    cpu = {k: c1[k] - c0.get(k, c1[k]) for k in c1}
    return {
        "fps": drawn / (ms / 1e3),
        "draws": draws / max(drawn, 1),
        "renderer": sum(x for k, x in cpu.items() if k.startswith("renderer")) / dt,
        "gpu": sum(x for k, x in cpu.items() if k.startswith("gpu")) / dt,
        "python": (p1 - p0) / dt,
        "gpu_ms": sum(x for k, x in cpu.items() if k.startswith("gpu")) / max(drawn, 1) * 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args()
    names = [n for n in args.variants.split(",") if n]
    results: dict[str, list[dict[str, float]]] = {n: [] for n in names}
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browsers = {
            extra: pw.chromium.launch(
                executable_path=str(CHROMIUM), args=CHROMIUM_ARGS + list(extra)
            )
            for extra in {VARIANTS[n].browser_args for n in names}
        }
        for r in range(args.repeats):
            for n in names:
                b = browsers[VARIANTS[n].browser_args]
                res = measure(b, n, VARIANTS[n], args.seconds)
                results[n].append(res)
                print(
                    f"  [{r + 1}/{args.repeats}] {n:20s} {res['fps']:5.1f} frames/s "
                    f"{res['draws']:5.1f} draws  gpu {res['gpu_ms']:5.1f} ms/frame  "
                    f"renderer {res['renderer']:.2f} "
                    f"gpu {res['gpu']:.2f} python {res['python']:.2f} CPU s/s",
                    flush=True,
                )
        for b in browsers.values():
            b.close()
    print(
        f"\nframes drawn by chromium (SwiftShader), median of {args.repeats}, {args.seconds} s each"
    )
    print(
        f"  {'variant':20s} {'frames/s':>8s} {'draws':>6s} {'GPU ms/frame':>12s} "
        f"{'CPU s/s: renderer':>17s} {'gpu':>5s} {'python':>6s}"
    )
    for n in names:
        med = {k: float(np.median([x[k] for x in results[n]])) for k in results[n][0]}
        print(
            f"  {n:20s} {med['fps']:8.1f} {med['draws']:6.1f} {med['gpu_ms']:12.1f} "
            f"{med['renderer']:17.2f} "
            f"{med['gpu']:5.2f} {med['python']:6.2f}"
        )


if __name__ == "__main__":
    main()

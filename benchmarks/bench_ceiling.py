"""The browser's own frame-rate ceiling: trivial WebGL pages under the console's flags.

``benchmarks/bench_console.py`` counts the frames headless chromium draws of the
console. This measures what the same browser configuration draws of pages that do
almost nothing, at the same 1280x800 viewport, so the console's figure can be read
against the ceiling set by the browser (SwiftShader's software WebGL, the compositor):

* ``raf``: no canvas, a ``requestAnimationFrame`` loop only (the compositor's pace);
* ``gl_full``: one full-page WebGL2 canvas at device pixels, cleared and one triangle
  drawn in every callback, with the context attributes viser's canvas asks for
  (antialiased, ``preserveDrawingBuffer``);
* ``gl_half``: the same canvas at half resolution, CSS-scaled to the page (what the
  low-poly console's ``?fixedDpr=0.5`` gives);
* ``gl_half_noaa``, ``gl_half_nopreserve``: one of those attributes off (diagnoses;
  viser's page asks for both);
* ``gl_half_panel``: ``gl_half`` beside a 320 px side panel whose text changes in
  every frame (what a busy GUI panel adds in a software-rastered page).

Each flag set (``--flags``, see :data:`FLAG_SETS`) gets its own chromium, one at a
time; every page runs ``--repeats`` times, interleaved over the flag sets, and the
median is printed with CPU seconds per second of chromium's processes.

Run: ``.venv/bin/python -m benchmarks.bench_ceiling [--seconds 5] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.bench_console import CHROMIUM, CHROMIUM_ARGS, chromium_cpu

BASE = [a for a in CHROMIUM_ARGS if a != "--disable-gpu"]
FLAG_SETS: dict[str, list[str]] = {
    "disable_gpu": [*BASE, "--disable-gpu"],
    "gpu_process": BASE,
    "gpu_process_angle": [*BASE, "--use-gl=angle"],
    "sw_compositing": [*BASE, "--disable-gpu-compositing"],
}
"""Chromium flags: the browser tests' ones with ``--disable-gpu``, without it (SwiftShader
then composites the page too, in the GPU process), and without it but with software
compositing (``--disable-gpu-compositing``)."""

PAGE = """<!doctype html><html><head><style>
html, body { margin: 0; height: 100%; overflow: hidden; background: #fff; }
#wrap { display: flex; width: 100%; height: 100%; }
#c { flex: 1; min-width: 0; height: 100%; display: block; }
#panel { width: 320px; font: 14px sans-serif; padding: 8px; display: none; }
</style></head><body><div id="wrap"><canvas id="c"></canvas><div id="panel">
<div id="t1"></div><div id="t2"></div><div id="t3"></div></div></div>
<script>
const cfg = window.__cfg;
const c = document.getElementById("c");
window.__frames = 0;
if (cfg.panel) document.getElementById("panel").style.display = "block";
if (cfg.gl) {
  const scale = cfg.half ? 0.5 : (window.devicePixelRatio || 1);
  const r = c.getBoundingClientRect();
  c.width = Math.round(r.width * scale); c.height = Math.round(r.height * scale);
  const gl = c.getContext("webgl2", {antialias: cfg.aa, preserveDrawingBuffer: cfg.preserve});
  const sh = (type, src) => { const s = gl.createShader(type); gl.shaderSource(s, src);
    gl.compileShader(s); return s; };
  const p = gl.createProgram();
  gl.attachShader(p, sh(gl.VERTEX_SHADER, `#version 300 es
    in vec2 a; uniform float t;
    void main() { gl_Position = vec4(a.x * cos(t) - a.y * sin(t),
                                     a.x * sin(t) + a.y * cos(t), 0.0, 1.0); }`));
  gl.attachShader(p, sh(gl.FRAGMENT_SHADER, `#version 300 es
    precision mediump float; out vec4 o; void main() { o = vec4(0.2, 0.4, 0.8, 1.0); }`));
  gl.linkProgram(p); gl.useProgram(p);
  const b = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, b);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([0, 0.6, -0.5, -0.4, 0.5, -0.4]),
                gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0); gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
  const ut = gl.getUniformLocation(p, "t");
  const nd = cfg.draws || 0, nt = cfg.tris || 0;
  const bufs = [];
  for (let d = 0; d < nd; d++) {  // nd draws of nt small triangles (~6 px at half res)
    const v = new Float32Array(nt * 6);
    for (let i = 0; i < nt; i++) {
      const x = Math.random() * 1.6 - 0.8, y = Math.random() * 1.6 - 0.8, s = 0.02;
      v.set([x, y + s, x - s, y - s, x + s, y - s], i * 6);
    }
    const bb = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, bb);
    gl.bufferData(gl.ARRAY_BUFFER, v, gl.STATIC_DRAW); bufs.push(bb);
  }
  window.__draw = (k) => {
    gl.viewport(0, 0, c.width, c.height);
    gl.clearColor(1, 1, 1, 1); gl.clear(gl.COLOR_BUFFER_BIT);
    gl.bindBuffer(gl.ARRAY_BUFFER, b); gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    gl.uniform1f(ut, k * 0.05); gl.drawArrays(gl.TRIANGLES, 0, 3);
    for (const bb of bufs) {
      gl.bindBuffer(gl.ARRAY_BUFFER, bb); gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
      gl.uniform1f(ut, k * 0.001); gl.drawArrays(gl.TRIANGLES, 0, nt * 3);
    }
  };
} else {
  window.__draw = () => {};
}
const t = [1, 2, 3].map((i) => document.getElementById("t" + i));
const loop = () => {
  window.__frames += 1;
  window.__draw(window.__frames);
  if (cfg.panel) {
    t[0].textContent = "status: frame " + window.__frames;
    t[1].textContent = "g1: measured " + (window.__frames / 30).toFixed(1) + " s ago";
    t[2].textContent = "delay " + (1 + Math.sin(window.__frames)).toFixed(3) + " s";
  }
  requestAnimationFrame(loop);
};
requestAnimationFrame(loop);
</script></body></html>"""


def _page(**kw: bool | int) -> dict[str, bool | int]:
    """A page's configuration: a half-resolution, antialiased, preserved canvas unless
    ``kw`` says otherwise."""
    return {"gl": True, "half": True, "aa": True, "preserve": True, "panel": False} | kw


PAGES: dict[str, dict[str, bool | int]] = {
    "raf": _page(gl=False),
    "gl_full": _page(half=False),
    "gl_half": _page(),
    "gl_half_noaa": _page(aa=False),
    "gl_half_nopreserve": _page(preserve=False),
    "gl_half_panel": _page(panel=True),
    # the console's triangle load before the meshes were coarsened (5 arms of 2,400
    # triangles in 8 draws each) as small triangles: what triangles and draws cost
    "tris_40x300": _page(draws=40, tris=300),
    "tris_40x30": _page(draws=40, tris=30),
    "tris_4x3000": _page(draws=4, tris=3000),
    "tris_40x300_noaa": _page(draws=40, tris=300, aa=False),
}


def measure(browser: object, cfg: dict[str, bool | int], seconds: float) -> dict[str, float]:
    page = browser.new_page(viewport={"width": 1280, "height": 800})  # type: ignore[attr-defined]
    try:
        import json

        page.set_content(PAGE.replace("window.__cfg", json.dumps(cfg)))
        page.wait_for_function("window.__frames > 10", timeout=30_000)
        time.sleep(1.5)
        c0 = chromium_cpu()
        f0, t0 = page.evaluate("[window.__frames, performance.now()]")
        time.sleep(seconds)
        f1, t1 = page.evaluate("[window.__frames, performance.now()]")
        c1 = chromium_cpu()
    finally:
        page.close()
    dt = (t1 - t0) / 1e3
    cpu = {k: c1[k] - c0.get(k, c1[k]) for k in c1}

    def kind(k: str) -> float:
        return sum(x for n, x in cpu.items() if n.startswith(k)) / dt

    return {
        "fps": (f1 - f0) / dt,
        "renderer": kind("renderer"),
        "gpu": kind("gpu"),
        "browser": kind("browser"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--flags", default=",".join(FLAG_SETS))
    ap.add_argument("--pages", default=",".join(PAGES))
    args = ap.parse_args()
    flags = [f for f in args.flags.split(",") if f]
    pages = [p for p in args.pages.split(",") if p]
    res: dict[tuple[str, str], list[dict[str, float]]] = {}
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        for r in range(args.repeats):
            for f in flags:
                b = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAG_SETS[f])
                try:
                    for p in pages:
                        m = measure(b, PAGES[p], args.seconds)
                        res.setdefault((f, p), []).append(m)
                        print(
                            f"  [{r + 1}/{args.repeats}] {f:18s} {p:20s} {m['fps']:5.1f} "
                            f"frames/s  CPU s/s renderer {m['renderer']:.2f} "
                            f"gpu {m['gpu']:.2f} browser {m['browser']:.2f}",
                            flush=True,
                        )
                finally:
                    b.close()
    print(f"\nbrowser ceiling at 1280x800, median of {args.repeats}, {args.seconds:g} s each")
    print(f"  {'flags':18s} {'page':20s} {'frames/s':>8s} {'renderer':>9s} {'gpu':>5s} "
          f"{'browser':>7s}")  # fmt: skip
    for f in flags:
        for p in pages:
            med = {k: float(np.median([x[k] for x in res[f, p]])) for k in res[f, p][0]}
            print(
                f"  {f:18s} {p:20s} {med['fps']:8.1f} {med['renderer']:9.2f} "
                f"{med['gpu']:5.2f} {med['browser']:7.2f}"
            )


if __name__ == "__main__":
    main()

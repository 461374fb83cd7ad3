"""Console update loop rate with two arms and a browser connected; cost of one update.

Starts ``mmteleop server`` on ``benchmarks/two_arms.toml`` (two Pandas), a scripted
operator moving g2 (so the monitored arm moves too), and the viser console of c1
(low-poly), which takes control of g1 and sends a new target every 2 s. A headless
Debian chromium shows the console. Prints, measured in this run:

* the console's update loop rate [Hz] with the browser connected (target >= 30 Hz);
* the frames the browser draws per second while the arms move: the page's
  ``requestAnimationFrame`` callbacks over ``--raf-seconds``, and among them the
  frames in which WebGL drew (viser renders on demand, so an idle page ticks without
  drawing), with the draw calls per drawn frame (target >= 30 frames/s in headless
  chromium with SwiftShader's software WebGL and the low-poly arms);
* the Python time of one scene update (``ConsoleApp.update``) [ms], mean and p95,
  and of one arm re-posing (``ArmDrawing.set_q``) as the baseline it is made of.

It also prints the interpreter and the pure-Python probe of ``scripts/pyspeed.py``
(the host's speed at the time, as in ``bench_runtime``).

Run: ``.venv/bin/python benchmarks/bench_console.py [--seconds 20]``
"""

from __future__ import annotations

import argparse
import asyncio
import os
import runpy
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from mmteleop.console.app.client import ScriptedClient
from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.server.live.process import ServerProcess

HERE = Path(__file__).resolve().parent
COUNT_DRAWS_JS = """(() => {
  window.__draws = 0;
  for (const proto of [WebGL2RenderingContext.prototype, WebGLRenderingContext.prototype]) {
    for (const name of ["drawArrays", "drawElements", "drawArraysInstanced",
                        "drawElementsInstanced", "drawRangeElements"]) {
      const f = proto[name];
      if (!f) continue;
      proto[name] = function (...args) { window.__draws += 1; return f.apply(this, args); };
    }
  }
})();"""
"""Page init script: counts WebGL draw calls (``window.__draws``)."""
RAF_JS = """(ms) => new Promise((done) => {
  let ticks = 0, drawn = 0, last = window.__draws;
  const t0 = performance.now();
  const tick = () => {
    ticks += 1;
    if (window.__draws > last) drawn += 1;
    const dt = performance.now() - t0;
    if (dt < ms) requestAnimationFrame(tick);
    else done([ticks, drawn, window.__draws - start, dt]);
    last = window.__draws;
  };
  const start = window.__draws;
  requestAnimationFrame(tick);
})"""
"""Over ``ms`` milliseconds: [requestAnimationFrame callbacks, of them frames in which
WebGL drew (viser renders on demand), draw calls, elapsed ms]."""
CHROMIUM = Path("/usr/bin/chromium")
"""Debian chromium, as the browser tests use it (tests/e2e/conftest.py)."""
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    # Software compositing, as chromium does on a machine without a usable GPU (it does
    # not composite with SwiftShader); without this flag SwiftShader composites the
    # whole page in the GPU process: the console drew 5.8 vs 13.4 frames/s, a trivial
    # WebGL page 20-26 vs 60 (benchmarks/bench_ceiling.py).
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",  # WebGL in software: no GPU here
    "--enable-unsafe-swiftshader",
]


def _ppid(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return 0


def _ours(pid: int) -> bool:
    """Whether ``pid`` descends from this process (our chromium, not another's)."""
    me = os.getpid()
    while pid > 1:
        pid = _ppid(pid)
        if pid == me:
            return True
    return False


def chromium_cpu() -> dict[str, float]:
    """CPU seconds so far of this process's chromium processes, keyed ``kind:pid``
    (kind: ``browser``, ``renderer`` or ``gpu-process``; chromium rewrites its title,
    so its command line is one string with spaces, not NUL-separated)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or not _ours(int(pid)):
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").split()
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if not cmd or not cmd[0].endswith(b"/chromium"):
            continue
        kind = next((a[7:].decode() for a in cmd if a.startswith(b"--type=")), "browser")
        if kind in ("gpu-process", "renderer", "browser"):
            out[f"{kind}:{pid}"] = (int(stat[11]) + int(stat[12])) / tick
    return out


async def drive(
    app: ConsoleApp, seconds: float, timings: list[float], done: threading.Event
) -> None:
    await app.started.wait()
    client = app.client
    while not client.connected:
        await asyncio.sleep(0.1)
    client.act(lambda a, now: a.request_control(now))
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end and not done.is_set():
        await asyncio.sleep(2.0)
        k += 1
        agent = client.human
        if agent is not None and agent.may_send and app.panel is not None:
            q = app.panel.target
            q[0] = 0.4 * np.sin(k)
            app.panel.set_target(q)
            client.act(lambda a, now, q=q: a.send_target(q, now))
        # time the update itself (the loop also calls it, this adds samples)
        t0 = time.perf_counter()
        app.update()
        timings.append(time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--raf-seconds", type=float, default=5.0, help="browser frame count window")
    ap.add_argument(
        "--no-msaa",
        action="store_true",
        help="chromium without WebGL multisampling (--webgl-antialiasing-mode=none; "
        "not the browser tests' flags: viser's page asks for an antialiased canvas)",
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    server = ServerProcess(HERE / "two_arms.toml", tmp / "bench.sqlite")
    app = ConsoleApp(server.url, "c1", server.tokens["c1"], port=0, low_poly=True)
    scripted = ScriptedClient(server.url, "c2", server.tokens["c2"], duration_s=1e9)
    timings: list[float] = []
    loop_box: dict[str, asyncio.AbstractEventLoop] = {}
    done = threading.Event()  # the browser measurements are over

    async def run_all() -> None:
        loop_box["loop"] = asyncio.get_running_loop()
        tasks = [asyncio.create_task(app.run()), asyncio.create_task(scripted.run())]
        await drive(app, args.seconds + args.raf_seconds + 60.0, timings, done)
        app.stop()
        scripted.stop()
        await asyncio.gather(*tasks, return_exceptions=True)

    th = threading.Thread(target=lambda: asyncio.run(run_all()), daemon=True)
    th.start()
    try:
        while not app.started.is_set():
            time.sleep(0.2)
        from playwright.sync_api import sync_playwright

        with sync_playwright() as pw:
            flags = CHROMIUM_ARGS + (["--webgl-antialiasing-mode=none"] if args.no_msaa else [])
            b = pw.chromium.launch(executable_path=str(CHROMIUM), args=flags)
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(COUNT_DRAWS_JS)
            page.goto(app.url)
            page.get_by_role("button", name="Send").wait_for(timeout=60_000)
            time.sleep(5.0)  # warm-up: grant, first chunks
            f0, s0 = app.stats.frames, app.stats.scene_s
            t0 = time.perf_counter()
            time.sleep(args.seconds)
            dt = time.perf_counter() - t0
            frames, scene = app.stats.frames - f0, app.stats.scene_s - s0
            # Frames drawn by the browser, while the arms move (after the loop figures,
            # so the count does not slow the loop it is compared with).
            ticks, drawn, draws, raf_ms = page.evaluate(RAF_JS, args.raf_seconds * 1e3)
            moved = sum(v.measured.updates + v.predicted.updates for v in app._views.values())
            b.close()
        done.set()
        th.join(30)
    finally:
        server.stop()
    # baseline: one re-posing of one arm (the unit the update is made of)
    v = next(iter(app._views.values()))
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    from mmteleop.console.app.scene import ArmDrawing

    d = ArmDrawing(srv, "bench", "panda", low_poly=True)
    home = np.array(d.arm.home)
    t1 = time.perf_counter()
    n = 300
    for i in range(n):
        d.set_q(home + 1e-3 * (i % 50))
    set_q_ms = (time.perf_counter() - t1) / n * 1e3
    srv.stop()
    del v
    ut = np.array(timings) * 1e3
    msaa = ", WebGL without multisampling" if args.no_msaa else ""
    print(f"\nconsole benchmark (two arms, low-poly, chromium connected{msaa})")
    probe = runpy.run_path(str(HERE.parent / "scripts" / "pyspeed.py"))["probe"]()
    print(f"  python {sys.version.split()[0]}, pure-Python probe {probe:.3f} s (pyspeed.py)")
    print(
        f"  update loop rate        {frames / dt:6.1f} Hz   (target >= 30 Hz, set {app.rate_hz:g})"
    )
    raf_s = raf_ms / 1e3
    print(
        f"  browser frames drawn    {drawn / raf_s:6.1f} /s  (target >= 30; WebGL drew in "
        f"{drawn} of {ticks} requestAnimationFrame callbacks over {raf_s:.1f} s)"
    )
    print(f"  draw calls per frame    {draws / max(drawn, 1):6.1f}")
    print(f"  scene posing per frame  {scene / max(frames, 1) * 1e3:6.2f} ms  (mean, in the loop)")
    if ut.size:
        print(
            f"  one full update()       {ut.mean():6.2f} ms mean, "
            f"{np.percentile(ut, 95):.2f} ms p95"
        )
    print(f"  one arm re-posing       {set_q_ms:6.2f} ms  (baseline: ArmDrawing.set_q)")
    print(f"  drawings re-posed       {moved} in the run")


if __name__ == "__main__":
    main()

"""Click-acknowledge latency of a console page in headless chromium (software WebGL).

Runs the demo as ``scripts/up`` does (``mmteleop server default``; c2 and c3 operated
by their scripted behaviours, c1 waiting for a person), all three consoles in this
process, and opens c1's page in headless Debian chromium with the browser tests'
flags (SwiftShader WebGL, no GPU). While the arm moves, it clicks "Target = measured"
``--clicks`` times with the real mouse (Playwright's ``page.mouse.click`` on the
button) and measures, per click, the wall time until the page shows the console's
acknowledgment ("pressed Target = measured (#k)"), polled on the page's animation
frames: the click travels to the console's Python side and the answer is painted.
Target: every click acknowledged within 1 s.

Prints the per-click latencies [s] (median, max), the scene ("low-poly" or "full
meshes", ``--full-meshes``), the pages open (``--pages c1`` or ``c1,c2,c3``), and
whether viser's "Software WebGL rendering detected" notice is hidden.

Run: ``.venv/bin/python benchmarks/bench_click.py [--clicks 10] [--full-meshes]``
"""

from __future__ import annotations

import argparse
import runpy
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the browser tests' chromium flags and live fixture
from tests.e2e.conftest import CHROMIUM, CHROMIUM_ARGS, running_consoles  # noqa: E402

ACK_JS = "(n) => document.body.innerText.includes('(#' + n + ')')"


def click_latencies(page: Any, clicks: int, gap_s: float) -> list[float]:
    """Click "Target = measured" ``clicks`` times; seconds until each is acknowledged."""
    button = page.get_by_role("button", name="Target = measured")
    out = []
    for k in range(1, clicks + 1):
        box = button.bounding_box()
        assert box is not None
        t0 = time.perf_counter()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.wait_for_function(ACK_JS, arg=k, polling="raf", timeout=120_000)
        out.append(time.perf_counter() - t0)
        time.sleep(gap_s)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clicks", type=int, default=10)
    ap.add_argument("--gap", type=float, default=1.0, help="seconds between clicks")
    ap.add_argument("--warmup", type=float, default=10.0, help="seconds before the first click")
    ap.add_argument("--full-meshes", action="store_true", help="the full visual meshes")
    ap.add_argument("--pages", default="c1", help="pages to open, e.g. c1,c2,c3")
    args = ap.parse_args()
    low_poly = not args.full_meshes
    tmp = Path(tempfile.mkdtemp())
    server = ServerProcess(resolve_scenario("default"), tmp / "bench.sqlite")
    apps = [
        ConsoleApp(
            server.url, c, server.tokens[c], port=0, low_poly=low_poly, scripted=c != "c1"
        )
        for c in ("c1", "c2", "c3")
    ]
    try:
        with running_consoles(server, apps) as live:
            from playwright.sync_api import sync_playwright

            with sync_playwright() as pw:
                b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
                pages = {}
                t_load = time.perf_counter()
                for c in args.pages.split(","):
                    page = b.new_page(viewport={"width": 1280, "height": 800})
                    page.goto(live.url(c))
                    page.get_by_role("button", name="Target = measured").wait_for(timeout=120_000)
                    pages[c] = page
                load_s = time.perf_counter() - t_load
                time.sleep(args.warmup)  # the arm moves (c2 leads the first sub-task)
                page = pages["c1"]
                lat = click_latencies(page, args.clicks, args.gap)
                soft = page.evaluate("() => window.__mmteleopSoftwareWebGL === true")
                hidden = page.evaluate(
                    "() => ![...document.querySelectorAll(\"[class*='Notification-root']\")]"
                    ".some((e) => e.offsetParent !== null && "
                    "(e.textContent || '').includes('Software WebGL rendering detected'))"
                )
                b.close()
    finally:
        server.stop()
    a = np.array(lat)
    scene = "full meshes" if args.full_meshes else "low-poly"
    print(f"\nclick-acknowledge benchmark (default scenario, c2 and c3 scripted, {scene})")
    probe = runpy.run_path(str(HERE.parent / "scripts" / "pyspeed.py"))["probe"]()
    print(f"  python {sys.version.split()[0]}, pure-Python probe {probe:.3f} s (pyspeed.py)")
    print(f"  pages open: {args.pages}; loaded in {load_s:.1f} s")
    print(f"  software WebGL detected by the page: {soft}; viser's notice hidden: {hidden}")
    print(f"  {len(a)} clicks: median {np.median(a):.3f} s, max {a.max():.3f} s "
          f"(target <= 1 s): " + " ".join(f"{x:.2f}" for x in a))  # fmt: skip


if __name__ == "__main__":
    main()

"""Soak: ``mmteleop up default --scripted c2,c3`` for a set time; memory, log and lag.

Starts ``up`` (the server, the simulated arm and the three consoles; c2 and c3
play the scenario's behaviours, c1 waits for a person) on a free loopback port
with a fresh log in a temporary folder and, every ``--every`` seconds, prints

* the server's and the consoles' resident memory (``up`` runs the consoles in its
  own process, the server in a child) [MB],
* the session log's size (database and WAL) [MB],
* the scheduler's lag from ``/health`` (p99 and max of its last 10 s) [ms].

At the end, from the samples after ``--settle`` seconds (default 5 min): the RSS
growth of each process per hour (least-squares slope), the log's growth per hour
(and per 24 h), and the lag p99's trend (slope per hour) and its median. The
default demo's targets (issue 25): log <= 1 GB / 24 h, RSS growth <= 5 MB/h,
lag p99 bounded with no upward trend.

The default scenario ends at 600 s of session time (then the server keeps serving,
``/health`` ``ended``, and refuses commands); ``--session-s`` runs a copy of it whose
last sub-task (primary c1, who waits) and duration last that long instead, so the
scripted consoles keep sending probes and plans and the arm keeps sampling.

Run: ``.venv/bin/python benchmarks/bench_soak.py [--minutes 60] [--every 30]``
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import free_port


def rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` [MB] (from /proc), NaN once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


def log_mb(log: Path) -> float:
    return sum(p.stat().st_size for p in (log, Path(f"{log}-wal")) if p.exists()) / 1e6


def slope_per_h(t_s: list[float], y: list[float]) -> float:
    """Least-squares slope of ``y`` against ``t_s`` [unit per hour] (NaN if too few)."""
    t, v = np.asarray(t_s), np.asarray(y)
    ok = np.isfinite(v)
    if ok.sum() < 3:
        return float("nan")
    return float(np.polyfit(t[ok], v[ok], 1)[0] * 3600.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="how long to run")
    ap.add_argument("--every", type=float, default=30.0, help="sample period [s]")
    ap.add_argument("--settle", type=float, default=300.0,
                    help="samples before this [s] are left out of the trends")  # fmt: skip
    ap.add_argument("--session-s", type=float, default=None,
                    help="the default scenario's duration, stretched [s]")  # fmt: skip
    ap.add_argument("--scripted", default="c2,c3")
    ap.add_argument("--loop", action="store_true",
                    help="pass --loop to up (the demo as scripts/up runs it: no end)")  # fmt: skip
    args = ap.parse_args()

    folder = Path(tempfile.mkdtemp(prefix="mmteleop-soak-"))
    scenario = "default"
    if args.session_s is not None:
        text = resolve_scenario("default").read_text()
        for old in ("duration_s = 600.0", "t_end = 600.0"):
            if old not in text:
                raise SystemExit(f"the default scenario has no {old!r} to stretch")
            text = text.replace(old, old.split("=")[0] + f"= {args.session_s:.1f}")
        path = folder / "default_soak.toml"
        path.write_text(text)
        scenario = str(path)
    log = folder / "soak.sqlite"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "mmteleop.cli", "up", scenario, "--scripted",
           args.scripted, "--port", str(port), "--log", str(log),
           *(["--loop"] if args.loop else [])]  # fmt: skip
    err = (folder / "up.stderr").open("w")
    up = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    print(f"# {' '.join(cmd[2:])}; log in {folder}", flush=True)
    t0 = time.monotonic()
    server_pid = None
    while time.monotonic() - t0 < 120 and server_pid is None:
        if up.poll() is not None:
            print((folder / "up.stderr").read_text(), file=sys.stderr)
            return 1
        try:
            if httpx.get(url + "/health", timeout=2).status_code == 200:
                kids = children(up.pid)
                server_pid = kids[0] if kids else None
        except httpx.HTTPError:
            pass
        time.sleep(1.0)
    if server_pid is None:
        print("# the server did not come up within 120 s", file=sys.stderr)
        up.terminate()
        return 1
    t0 = time.monotonic()
    rows: list[tuple[float, float, float, float, float, float]] = []
    print(f"{'t [s]':>7} {'server MB':>10} {'consoles MB':>12} {'log MB':>8} "
          f"{'lag p99 ms':>11} {'lag max ms':>11}  status", flush=True)  # fmt: skip
    try:
        end = t0 + args.minutes * 60.0
        while time.monotonic() < end and up.poll() is None:
            time.sleep(max(0.0, t0 + (len(rows) + 1) * args.every - time.monotonic()))
            try:
                h = httpx.get(url + "/health", timeout=10).json()
                p99, mx, status = h["lag"]["p99_s"] * 1e3, h["lag"]["max_s"] * 1e3, h["status"]
            except (httpx.HTTPError, KeyError, ValueError) as e:
                p99, mx, status = float("nan"), float("nan"), f"no answer ({e})"
            row = (time.monotonic() - t0, rss_mb(server_pid), rss_mb(up.pid), log_mb(log),
                   p99, mx)  # fmt: skip
            rows.append(row)
            print(f"{row[0]:7.0f} {row[1]:10.1f} {row[2]:12.1f} {row[3]:8.2f} {row[4]:11.1f} "
                  f"{row[5]:11.1f}  {status}", flush=True)  # fmt: skip
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
        err.close()
    late = [r for r in rows if r[0] >= args.settle]
    if len(late) < 3:
        print(f"# too short for trends: {len(late)} samples after {args.settle:g} s")
        return 0
    t = [r[0] for r in late]
    col = list(zip(*late, strict=True))
    log_h = slope_per_h(t, list(col[3]))
    print(f"# after {args.settle:g} s ({len(late)} samples, {t[-1] - t[0]:.0f} s):")
    print(f"#   RSS growth: server {slope_per_h(t, list(col[1])):+.1f} MB/h, "
          f"consoles {slope_per_h(t, list(col[2])):+.1f} MB/h")
    print(f"#   log: {log_h:.1f} MB/h = {log_h * 24 / 1e3:.2f} GB per 24 h "
          f"(whole run {rows[-1][3]:.1f} MB in {rows[-1][0]:.0f} s)")
    p99 = np.asarray(col[4])
    print(f"#   lag p99: median {np.nanmedian(p99):.1f} ms, max {np.nanmax(p99):.1f} ms, "
          f"trend {slope_per_h(t, list(col[4])):+.1f} ms/h")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

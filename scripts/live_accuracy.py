"""The ghost's accuracy live against the same scenario in virtual time.

Starts a real ``mmteleop server`` on a loopback port with the scenario, runs one
``mmteleop scripted`` operator per console (the scenario's behaviours) for the
session's ``--duration``, stops the server, scores the session log
(:mod:`mmteleop.scenarios.scoring.live_score`: each console's ghost replayed from what it received,
against the arm's *measured* samples), and runs the scenario in virtual time for the
same duration and seed. Prints one row per console, live beside virtual:

    .venv/bin/python scripts/live_accuracy.py [SCENARIO] [--duration 300] [--out DIR]

The live score includes the sensor noise of the measured samples (its "truth"); the
virtual one is scored against the true state. Live, the consoles start when their
process is up (a second or two after the server) and their links carry the
scheduler's real lag, so the two runs are the same method, not the same messages.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from mmteleop.scenarios.report.simulate import simulate
from mmteleop.scenarios.schema.config import Scenario, load_scenario
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.scenarios.scoring.metrics import ConsoleMetrics
from mmteleop.server.live.process import ServerProcess

ROOT = Path(__file__).resolve().parents[1]


def run_live(sc_path: Path, sc: Scenario, duration_s: float, out: Path) -> Path:
    """A live session of ``duration_s`` with every console scripted; returns its log."""
    log = out / "live.sqlite"
    srv = ServerProcess(sc_path, log)
    procs = []
    try:
        for c in sc.console_ids:
            cmd = [sys.executable, "-m", "mmteleop.cli", "scripted", "--server", srv.url,
                   "--operator", c, "--token", srv.tokens[c],
                   "--duration", str(duration_s)]  # fmt: skip
            err = (out / f"{c}.stderr").open("w")
            procs.append(
                subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=os.environ)
            )
        while True:
            t = float(httpx.get(srv.url + "/health", timeout=5).json()["t"])
            if t >= duration_s + 1.0 or all(p.poll() is not None for p in procs):
                break
            print(f"\rlive session t = {t:6.1f} s of {duration_s:g}", end="", file=sys.stderr)
            time.sleep(2.0)
        print(file=sys.stderr)
        for p in procs:
            p.wait(timeout=60)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        srv.stop()
    return log


def _f(v: float | int | None, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "scenarios" / "default.toml"))
    ap.add_argument("--duration", type=float, default=300.0, help="session time [s]")
    ap.add_argument("--out", type=Path, default=None, help="keep the log here")
    args = ap.parse_args()
    sc_path = Path(args.scenario)
    sc = load_scenario(sc_path)
    out = args.out or Path(tempfile.mkdtemp(prefix="live_accuracy_"))
    out.mkdir(parents=True, exist_ok=True)
    log = run_live(sc_path, sc, args.duration, out)
    live = {c.console: c for c in replay_log(log, sc).metrics.consoles}
    virtual = {c.console: c for c in simulate(sc, duration_s=args.duration).metrics.consoles}
    print(f"{sc.name}, {args.duration:g} s, seed {sc.seed} (log: {log.name} in {out})")
    head = ("console", "R", "|E| live", "|E| virt", "E_p live", "E_p virt", "late live",
            "late virt", "sent live")  # fmt: skip
    print(" ".join(f"{h:>9}" for h in head))
    for c in sc.console_ids:
        lv: ConsoleMetrics = live[c]
        vt: ConsoleMetrics = virtual[c]
        row = (c, _f(lv.r, ".2f"), _f(lv.e_abs_mdeg), _f(vt.e_abs_mdeg), _f(lv.e_p_mdeg),
               _f(vt.e_p_mdeg), _f(lv.late, "d"), _f(vt.late, "d"), _f(lv.sent, "d"))  # fmt: skip
        print(" ".join(f"{x:>9}" for x in row))
    print("|E|: time-mean absolute ghost error [mdeg]; E_p: its peak [mdeg]; live errors")
    print("include the measured samples' sensor noise.")


if __name__ == "__main__":
    main()

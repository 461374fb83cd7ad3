"""Reads against the scheduler: the arm scheduler's lag p99 with and without a read flood.

Starts two ``mmteleop server`` processes (the paper's group-4 scenario, an observer
token ``o1`` each, as in issue 25's reproduction): the measured one and a decoy.
Phases of ``--phase`` seconds (at least the lag window of 10 s) repeat: quiet, decoy
and flood. In a flood ``--threads`` clients read ``/session`` and
``/session/delays`` from the measured server with its observer token as fast as
they are answered (most get 429 past the token's rate); in a decoy phase the same
clients read from the decoy instead. At the end of each phase it reads the measured
server's ``/health`` lag (p99 and max of the items due in the last 10 s: how late
the engine ran them). Printed per phase, then the median p99 of each kind and the
ratios.

The target (flood <= 1.2 x without one) is taken against the decoy phases: there
the machine is as busy as in a flood (the clients' process, a server answering
them), and only whether the reads reach the measured server differs, which is
what reads cost the scheduler. On a 2-core machine a CPU-bound process at
``nice 19`` alone moves the lag p99 by about 1.2x, so the ratio to the quiet
phases measures the machine as much as the server (docs/live_server.md,
"Reads off the critical path"); it is printed too. The clients run at ``nice 19``
for the same reason.

Run: ``.venv/bin/python benchmarks/bench_reads.py [--cycles 4] [--phase 12]``
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.readflood import Phase, run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=4)
    ap.add_argument("--phase", type=float, default=12.0, help="phase length [s] (>= 10)")
    ap.add_argument("--threads", type=int, default=8)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="mmteleop-reads-"))
    env = {"MMTELEOP_OBSERVERS": '["o1"]'}
    srv = ServerProcess(resolve_scenario("paper/group4"), folder / "r.sqlite", env=env)
    decoy = ServerProcess(resolve_scenario("paper/group4"), folder / "d.sqlite", env=env)
    rows: list[Phase] = []
    try:
        q, f, d = run(srv, args.cycles, args.phase, args.threads, rows, decoy=decoy)
    finally:
        srv.stop()
        decoy.stop()
    assert d is not None
    print(f"{'phase':>6} {'lag p99 ms':>11} {'lag max ms':>11}  answers")
    for name, p99, mx, codes in rows:
        print(f"{name:>6} {p99 * 1e3:11.2f} {mx * 1e3:11.2f}  {dict(codes) or ''}")
    print(f"median lag p99: quiet {q * 1e3:.2f} ms, decoy {d * 1e3:.2f} ms, "
          f"flood {f * 1e3:.2f} ms")
    print(f"flood / decoy {f / d:.2f} (target <= 1.2); flood / quiet {f / q:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

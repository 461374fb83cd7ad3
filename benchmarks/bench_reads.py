"""Reads against the scheduler: the arm scheduler's lag p99 with and without a read flood.

Starts ``mmteleop server`` (the paper's group-4 scenario, an observer token ``o1``,
as in issue 25's reproduction) and alternates quiet and flood phases of
``--phase`` seconds (at least the lag window of 10 s). In a flood ``--threads``
clients read ``/session`` and ``/session/delays`` with the observer's token as
fast as they are answered (most get 429 past the token's rate). At the end of
each phase it reads ``/health``'s lag (p99 and max of the items due in the last
10 s: how late the engine ran them). Printed per phase, then the median p99 of
the quiet and the flood phases and their ratio (target: flood <= 1.2 x quiet).

The flood's clients run in a process of their own at the lowest CPU priority
(``nice 19``): on a machine with more runnable work than cores they would
otherwise take the server's CPU time and the ratio would measure the machine, not
what reads cost the scheduler.

Run: ``.venv/bin/python benchmarks/bench_reads.py [--cycles 3] [--phase 12]``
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
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--phase", type=float, default=12.0, help="phase length [s] (>= 10)")
    ap.add_argument("--threads", type=int, default=8)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="mmteleop-reads-"))
    srv = ServerProcess(resolve_scenario("paper/group4"), folder / "r.sqlite",
                        env={"MMTELEOP_OBSERVERS": '["o1"]'})  # fmt: skip
    rows: list[Phase] = []
    try:
        q, f = run(srv, args.cycles, args.phase, args.threads, rows)
    finally:
        srv.stop()
    print(f"{'phase':>6} {'lag p99 ms':>11} {'lag max ms':>11}  answers")
    for name, p99, mx, codes in rows:
        print(f"{name:>6} {p99 * 1e3:11.2f} {mx * 1e3:11.2f}  {dict(codes) or ''}")
    print(f"median lag p99: quiet {q * 1e3:.2f} ms, flood {f * 1e3:.2f} ms, "
          f"ratio {f / q:.2f} (target <= 1.2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Digest of every shipped scenario's run: proves a refactor leaves the runs bit-identical.

For each shipped scenario, a shortened virtual run with its own seed: a SHA-256 of
every message delivery (time, sender, receiver, kind) and of every array of the
recorded trace (true angles, each console's ghost and baselines, delays, counters).

    .venv/bin/python scripts/trace_digest.py --out before.json     # before the change
    .venv/bin/python scripts/trace_digest.py --check before.json   # after: exit 1 if any differs

A change that is *meant* to change behaviour changes digests; a pure refactor must not.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from mmteleop.scenarios.schema.config import builtin_scenarios, load_scenario
from mmteleop.scenarios.virtual.runner import VirtualRun

DURATION_S = 150.0


def digest(name: str, duration_s: float) -> str:
    sc = load_scenario(builtin_scenarios()[name])
    run = VirtualRun(sc, duration_s=min(duration_s, sc.duration_s), event_log=True)
    trace = run.run().freeze()
    h = hashlib.sha256()
    for t, src, dst, kind in run.log or []:
        h.update(f"{t!r}|{src}|{dst}|{kind}\n".encode())
    h.update(np.ascontiguousarray(trace.t_s).tobytes())
    for obj in trace.objects:
        h.update(np.ascontiguousarray(trace.q_true_rad[obj]).tobytes())
    for c in trace.consoles:
        ct = trace.console(c)
        for a in (ct.q_hat_rad, ct.q_naive_rad, ct.q_noshare_rad, ct.tau_u_s, ct.tau_d_s,
                  ct.tau_c_mean_s, ct.object_idx):  # fmt: skip
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(json.dumps(dict(ct.counts), sort_keys=True).encode())
    return h.hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--out", type=Path, help="write the digests to this JSON file")
    ap.add_argument("--check", type=Path, help="compare with the digests in this JSON file")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="virtual s per run")
    args = ap.parse_args()
    got = {}
    for name in sorted(builtin_scenarios()):
        got[name] = digest(name, args.duration)
        print(f"{name:<16} {got[name][:16]}", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"duration_s": args.duration, "digests": got}, indent=1))
    if args.check:
        ref = json.loads(args.check.read_text())
        if ref["duration_s"] != args.duration:
            print(f"reference was made with --duration {ref['duration_s']}", file=sys.stderr)
            return 2
        bad = [n for n in got if ref["digests"].get(n) != got[n]]
        for n in bad:
            print(f"DIFFERS: {n}", file=sys.stderr)
        print("bit-identical" if not bad else f"{len(bad)} of {len(got)} runs differ")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())

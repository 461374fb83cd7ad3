"""Real links: what loss and duplicates cost the ghost, and what the redundancy costs
the links (docs/method.md, "Real links").

For each scenario (default: the default scenario and the paper's groups 1-5), with the
same operators, offsets and delays, it runs

* ideal links, ``copies = 1`` (today's protocol): the consoles with ``R <= 1`` here
  are the ones judged below (fixed before loss is added);
* ``--loss`` and ``--dup`` on every link, ``copies = 1`` (no mechanism);
* the same links, ``copies = --copies`` (the mechanism),

and prints per run the worst judged console's mean ``|E|``, worst period mean, ``E_p``
[mdeg], the share of ticks run otherwise than commanded, the smallest share of time
the ghost rests on known commands, and messages and bytes (JSON text) per second with
their ratio to the ideal run. Targets (issue "Real links"): at <= 5 % loss and 2 %
duplicates every period mean <= 10 mdeg, E_p <= 2.5 deg (aim 50 mdeg), <= 0.1 % of
ticks off, known within 2 points of ideal, overhead <= 2x messages/s and bytes/s.

Run: ``.venv/bin/python benchmarks/bench_real_links.py [--duration 150] [--seed 11]
[--loss 0.05] [--dup 0.02] [--copies 3] [--scenarios default paper/group4]``
(``--sweep`` runs 0, 1, 3, 5, 10, 20 % loss, each with 1 % and 2 % duplicates, on the
first scenario.)
"""

from __future__ import annotations

import argparse
import sys
import time

from scenarios.config import load_scenario, resolve_scenario
from scenarios.lossy import LossPoint, run_point

SCENARIOS = ["default", *(f"paper/group{g}" for g in range(1, 6))]
SWEEP_LOSS = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)
SWEEP_DUP = (0.01, 0.02)


def _row(label: str, p: LossPoint, ideal: LossPoint) -> str:
    return (
        f"{label:<26} {p.e_abs_mdeg:9.2f} {p.e_ma_worst_mdeg:9.2f} {p.e_p_mdeg:10.1f} "
        f"{100 * p.off_ticks:7.3f} {100 * p.known:7.1f} {p.msgs_per_s:8.1f} "
        f"({p.msgs_per_s / ideal.msgs_per_s:4.2f}x) {p.bytes_per_s / 1e3:8.1f} "
        f"({p.bytes_per_s / ideal.bytes_per_s:4.2f}x)"
    )


HEADER = (
    f"{'run':<26} {'|E| mdeg':>9} {'worst Ema':>9} {'E_p mdeg':>10} {'off %':>7} "
    f"{'known %':>7} {'msg/s':>8} {'':8} {'kB/s':>8}"
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=150.0, help="virtual s per run")
    ap.add_argument("--seed", type=int, default=11, help="seed (not the scenarios' own)")
    ap.add_argument("--loss", type=float, default=0.05)
    ap.add_argument("--dup", type=float, default=0.02)
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    ap.add_argument("--sweep", action="store_true", help="the loss sweep on the first scenario")
    args = ap.parse_args(argv)
    print(f"python {sys.version.split()[0]}; {args.duration:g} s per run, seed {args.seed}")
    names = args.scenarios[:1] if args.sweep else args.scenarios
    for name in names:
        sc = load_scenario(resolve_scenario(name))
        t0 = time.perf_counter()
        kw = {"duration_s": args.duration, "seed": args.seed}
        ideal = run_point(sc, 0.0, 0.0, copies=1, **kw)
        judged = tuple(
            c for c, r in zip(ideal.consoles, ideal.r, strict=True) if r is None or r <= 1
        )
        ideal = run_point(sc, 0.0, 0.0, copies=1, consoles=judged, **kw)
        print(f"\n{name}: judged consoles (R <= 1 on ideal links) {', '.join(judged)}")
        print(HEADER)
        print(_row("ideal, copies 1", ideal, ideal))
        points = (
            [(lo, du) for lo in SWEEP_LOSS for du in SWEEP_DUP]
            if args.sweep
            else [(args.loss, args.dup)]
        )
        for loss, dup in points:
            for copies in (1, args.copies):
                p = run_point(sc, loss, dup, copies=copies, consoles=judged, **kw)
                print(_row(f"loss {loss:.0%} dup {dup:.0%} copies {copies}", p, ideal), flush=True)
        print(f"({time.perf_counter() - t0:.0f} s wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Real links: what loss and duplicates cost the ghost, and what the redundancy costs
the links (docs/method.md, "Real links").

For each scenario (default: the default scenario and the paper's groups 1-5), with the
same operators, offsets and delays, it runs

* ideal links, ``copies = 1`` (today's protocol): the consoles with ``R <= 1`` here
  are the ones judged below (fixed before loss is added);
* each ``--loss`` with each ``--dup`` on every link (node's and console-to-console
  links included), ``copies = 1`` (no mechanism, left out with ``--no-baseline``);
* the same links, ``copies = --copies`` (the mechanism),

and prints per run the worst judged console's mean ``|E|``, worst period mean, ``E_p``
[mdeg], the share of ticks run otherwise than commanded, the smallest share of time
the ghost rests on known commands and the largest fall of any console's share against
the ideal run [points], and messages and bytes (JSON text) per second with their ratio
to the ideal run. Then the targets missed (issue "Real links",
:func:`mmteleop.scenarios.report.report_real_links.target_misses`):
at <= 5 % loss and 2 % duplicates every period mean <= 10 mdeg, E_p <= 2.5 deg (aim
50 mdeg), <= 0.1 % of ticks off, known within 2 points of ideal, overhead <= 2x
messages/s and bytes/s; at 10 % loss every period mean <= 50 mdeg.

Run: ``.venv/bin/python benchmarks/bench_real_links.py [--duration 150] [--seed 11]
[--loss 0.05] [--dup 0.02] [--copies 3] [--scenarios default paper/group4]``
(``--sweep``: 0, 1, 3, 5, 10, 20 % loss, each with 1 % and 2 % duplicates.)
"""

from __future__ import annotations

import argparse
import sys
import time

from mmteleop.scenarios.report.report_real_links import target_misses
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.lossy import LossPoint, ideal_point, run_point

SCENARIOS = ["default", *(f"paper/group{g}" for g in range(1, 6))]
SWEEP_LOSS = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)
SWEEP_DUP = (0.01, 0.02)


def _row(label: str, p: LossPoint, ideal: LossPoint) -> str:
    return (
        f"{label:<26} {p.e_abs_mdeg:9.2f} {p.e_ma_worst_mdeg:9.2f} {p.e_p_mdeg:10.1f} "
        f"{100 * p.off_ticks:7.3f} {100 * p.known:7.1f} {100 * p.known_drop(ideal):6.1f} "
        f"{p.msgs_per_s:8.1f} ({p.msgs_per_s / ideal.msgs_per_s:4.2f}x) "
        f"{p.bytes_per_s / 1e3:8.1f} ({p.bytes_per_s / ideal.bytes_per_s:4.2f}x)"
    )


HEADER = (
    f"{'run':<26} {'|E| mdeg':>9} {'worst Ema':>9} {'E_p mdeg':>10} {'off %':>7} "
    f"{'known %':>7} {'drop':>6} {'msg/s':>8} {'':8} {'kB/s':>8}"
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=150.0, help="virtual s per run")
    ap.add_argument("--seed", type=int, default=11, help="seed (not the scenarios' own)")
    ap.add_argument("--loss", type=float, nargs="+", default=[0.05])
    ap.add_argument("--dup", type=float, nargs="+", default=[0.02])
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    ap.add_argument("--sweep", action="store_true", help="the report's loss sweep")
    ap.add_argument("--no-baseline", action="store_true", help="skip the copies = 1 runs")
    args = ap.parse_args(argv)
    print(f"python {sys.version.split()[0]}; {args.duration:g} s per run, seed {args.seed}")
    losses, dups = (SWEEP_LOSS, SWEEP_DUP) if args.sweep else (args.loss, args.dup)
    copies = (args.copies,) if args.no_baseline else (1, args.copies)
    failed: list[str] = []
    for name in args.scenarios:
        sc = load_scenario(resolve_scenario(name))
        t0 = time.perf_counter()
        kw = {"duration_s": args.duration, "seed": args.seed}
        ideal = ideal_point(sc, **kw)
        print(f"\n{name}: judged consoles (R <= 1 on ideal links) {', '.join(ideal.consoles)}")
        print(HEADER)
        print(_row("ideal, copies 1", ideal, ideal))
        for loss in losses:
            for dup in dups:
                for n in copies:
                    p = run_point(sc, loss, dup, copies=n, consoles=ideal.consoles, **kw)
                    print(_row(f"loss {loss:.0%} dup {dup:.0%} copies {n}", p, ideal), flush=True)
                    if n == args.copies:
                        failed += [
                            f"{name} {loss:.0%}/{dup:.0%}: {m}" for m in target_misses(p, ideal)
                        ]
        print(f"({time.perf_counter() - t0:.0f} s wall)")
    print("\ntargets:", "all met" if not failed else "missed:\n  " + "\n  ".join(failed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

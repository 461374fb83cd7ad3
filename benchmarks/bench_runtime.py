"""Speed of the virtual-time runtime (issues: backbone, scenarios).

Prints events per second, and for each paper scenario the wall time of the full
700 s mission with the plant's share of it (the plant alone is timed in the same run
as the baseline: 1 kHz steps of every arm for the mission's duration).
Target on this 2-core machine: <= 15 s per 700 s mission.

First it prints the interpreter and the host's speed at the time: the pure-Python
probe of ``scripts/pyspeed.py`` (the protocol's share of a mission scales with it, the
plant's with the plant-only baseline).

Run: ``.venv/bin/python benchmarks/bench_runtime.py [--quick]``
"""

from __future__ import annotations

import runpy
import sys
import time
from pathlib import Path

from mmteleop.robot_model.plant import Plant
from mmteleop.scenarios.schema.config import builtin_scenarios, load_scenario
from mmteleop.scenarios.virtual.runner import VirtualRun


def plant_only_s(run: VirtualRun) -> float:
    """Wall time of stepping fresh copies of the run's arms for the whole mission."""
    t0 = time.perf_counter()
    for r in run.remotes.values():
        Plant(r.plant.config).run(round(run.duration_s / r.plant.dt))
    return time.perf_counter() - t0


def python_probe_s() -> float:
    """scripts/pyspeed.py's timing of a fixed pure-Python workload in this interpreter."""
    probe = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "pyspeed.py"))
    return float(probe["probe"]())


def main() -> None:
    quick = "--quick" in sys.argv
    print(f"python {sys.version.split()[0]} ({sys.base_prefix})")
    print(f"pure-Python probe (scripts/pyspeed.py): {python_probe_s():.3f} s")
    names = [n for n in sorted(builtin_scenarios()) if n.startswith("paper/")]
    if quick:
        names = names[:1]
    print(
        f"{'scenario':<14} {'virtual s':>9} {'wall s':>7} {'events/s':>9} {'plant-only s':>12} "
        f"{'plant share':>11} {'target':>8}"
    )
    for name in names:
        sc = load_scenario(builtin_scenarios()[name])
        run = VirtualRun(sc, duration_s=120.0 if quick else None)
        t0 = time.perf_counter()
        run.run()
        wall = time.perf_counter() - t0
        base = plant_only_s(run)
        ok = "OK" if wall <= 15.0 * run.duration_s / 700.0 else "MISS"
        print(
            f"{name:<14} {run.duration_s:>9.0f} {wall:>7.1f} {run.stats.events / wall:>9.0f} "
            f"{base:>12.1f} {base / wall:>10.0%} {ok:>8}"
        )
    print(f"pure-Python probe at the end: {python_probe_s():.3f} s")


if __name__ == "__main__":
    main()

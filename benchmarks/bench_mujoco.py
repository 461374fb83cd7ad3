"""Speed of the MuJoCo plant engine (docs/real_arm.md) against the Pinocchio plant.

Prints, for a paper scenario (default ``paper/group1``), the wall time of the full
700 s mission with the arm on the Pinocchio plant and on the MuJoCo plant, measured
in the same run (alternating, best of ``--repeat``), with their ratio; then the
plants alone (1 kHz steps of a fresh arm for the mission's duration, no protocol)
and the MuJoCo plant's construction (URDF compiled, contact pairs sampled, kernels
loaded). Target: the MuJoCo mission <= 2x the Pinocchio mission.

Run: ``.venv/bin/python benchmarks/bench_mujoco.py [--quick] [--repeat N] [SCENARIO]``
(``--quick``: 120 s missions).
"""

from __future__ import annotations

import sys
import time

from mmteleop.robot_model.arm_plant import make_plant
from mmteleop.robot_model.plant import PlantEngine
from mmteleop.scenarios.schema.config import (
    Scenario,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)
from mmteleop.scenarios.virtual.runner import VirtualRun


def on_engine(sc: Scenario, engine: PlantEngine) -> Scenario:
    """The scenario with every arm on ``engine``."""
    data = sc.model_dump(mode="json", exclude_unset=True)
    for obj in data["objects"]:
        obj["plant"] = engine.value
    return parse_scenario(data, f"{sc.name} ({engine.value})")


def mission_s(sc: Scenario, duration_s: float | None) -> tuple[float, float]:
    """(wall time of the run, of building it) [s]."""
    t0 = time.perf_counter()
    run = VirtualRun(sc, duration_s=duration_s)
    t1 = time.perf_counter()
    run.run()
    return time.perf_counter() - t1, t1 - t0


def plant_only_s(sc: Scenario, duration_s: float) -> float:
    """Wall time of stepping a fresh copy of every arm for ``duration_s``, nothing else."""
    plants = [make_plant(sc.plant_config(g)) for g in sc.object_ids]
    t0 = time.perf_counter()
    for p in plants:
        p.run(round(duration_s / p.dt))
    return time.perf_counter() - t0


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    quick = "--quick" in sys.argv
    repeat = 1
    if "--repeat" in sys.argv:
        repeat = int(sys.argv[sys.argv.index("--repeat") + 1])
        args = [a for a in args if a != str(repeat)]
    base = load_scenario(resolve_scenario(args[0] if args else "paper/group1"))
    duration = 120.0 if quick else base.duration_s
    scenarios = {e: on_engine(base, e) for e in PlantEngine}
    best = dict.fromkeys(PlantEngine, float("inf"))
    build = dict.fromkeys(PlantEngine, 0.0)
    for _ in range(repeat):
        for e in PlantEngine:  # alternating: both see the same machine load
            wall, built = mission_s(scenarios[e], duration)
            best[e] = min(best[e], wall)
            build[e] = build[e] or built  # the first build: later ones reuse process caches
    plant = {e: plant_only_s(scenarios[e], duration) for e in PlantEngine}
    pin, mj = PlantEngine.PINOCCHIO, PlantEngine.MUJOCO
    ratio = best[mj] / best[pin]
    print(f"{base.name}: {duration:.0f} s mission, best of {repeat}")
    print(f"{'engine':<10} {'mission s':>9} {'build s':>8} {'plant-only s':>12} {'us/tick':>8}")
    for e in PlantEngine:
        us = plant[e] / (duration * 1e3 * len(base.object_ids)) * 1e6
        print(f"{e.value:<10} {best[e]:>9.1f} {build[e]:>8.2f} {plant[e]:>12.1f} {us:>8.1f}")
    verdict = "OK" if ratio <= 2.0 else "MISS"
    print(f"mujoco / pinocchio mission wall time: {ratio:.2f}x (target <= 2x: {verdict})")


if __name__ == "__main__":
    main()

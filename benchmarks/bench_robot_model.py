"""Speed of the plant and the predictors, against a bare ``pinocchio.aba`` call.

Prints figures and ratios measured in this run (targets on a 2-core machine):
plant >= 100x real time; 20 s prediction <= 16 ms; ghost refresh at a 20 s loop
delay <= 2 ms; fast predictor vs 1 kHz reference rollout <= 1e-3 deg. The plant step
is timed twice: the fused numba tick loop (the default) and the Pinocchio
``rnea``/``aba`` fallback loop (``Plant(..., fused=False)``), with their ratio.

Run: ``.venv/bin/python benchmarks/bench_robot_model.py``
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from mmteleop.robot_model.executor import Executor
from mmteleop.robot_model.plant import Plant, PlantConfig
from mmteleop.robot_model.predictor import FastPredictor
from mmteleop.robot_model.reference import ReferencePredictor

PERIOD = 0.05


def sweep(home: np.ndarray, t0: float, duration: float) -> list[tuple[float, np.ndarray]]:
    t = t0 + PERIOD * np.arange(1, round(duration / PERIOD) + 1)
    amp = np.array([0.4, 0.3, 0.3, 0.3, 0.5, 0.4, 0.5])[: home.size]
    ramp = np.minimum(1.0, (t - t0) / 2.0)[:, None]
    q = home + amp * np.sin(2 * np.pi * (t - t0)[:, None] / 8.0) * ramp
    return list(zip(t.tolist(), q, strict=True))


def best_of(fn, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    cfg = PlantConfig()
    plant = Plant(cfg)
    model, data = plant.true.model, plant.true.model.createData()
    q, v, tau = np.array(plant.q), np.zeros(plant.arm.nq), np.zeros(plant.arm.nq)
    n_aba = 20000

    def bare() -> None:
        for _ in range(n_aba):
            pin.aba(model, data, q, v, tau)

    aba_s = best_of(bare) / n_aba

    plant.run(100)  # warm the kernels
    n_steps = 20000
    step_s = best_of(lambda: plant.run(n_steps), 3) / n_steps
    rtf = cfg.dt / step_s
    slow = Plant(cfg, fused=False)
    slow.run(100)
    slow_s = best_of(lambda: slow.run(n_steps), 3) / n_steps

    items = sweep(np.array(plant.q), 0.0, 20.0)
    m0 = Plant(cfg).measure()

    def predict_20s() -> None:
        fp = FastPredictor(cfg)
        fp.update(m0)
        fp.add_setpoints((i, t_e, qq) for i, (t_e, qq) in enumerate(items))
        fp.trajectory(0.0, 20.0, PERIOD)

    predict_20s()
    pred_s = best_of(predict_20s)

    # Ghost refresh: a console 20 s behind the arm (loop delay), one measurement per 50 ms.
    live = Plant(cfg)
    ex = Executor(live)
    long_items = sweep(np.array(live.q), 0.2, 60.0)
    ex.submit("s", "c1", long_items, now=0.0)
    fp = FastPredictor(cfg)
    fp.update(live.measure())
    for i, (t_e, qq) in enumerate(long_items):
        fp.add_setpoint(i, t_e, qq)
    samples = []
    for t in np.arange(PERIOD, 40.0, PERIOD):
        ex.advance_to(float(t))
        samples.append(live.measure())
    refresh = []
    for k, m in enumerate(samples):
        now = m.t_m + 20.0
        t0 = time.perf_counter()
        fp.update(m)
        fp.state_at(now)
        refresh.append(time.perf_counter() - t0)
        if k > 400:
            break
    refresh_s = float(np.median(refresh[10:]))

    # Accuracy of the shortcut against the 1 kHz nominal rollout from the same anchor.
    fp = FastPredictor(cfg)
    fp.update(m0)
    for i, (t_e, qq) in enumerate(items):
        fp.add_setpoint(i, t_e, qq)
    times = np.arange(0.0, 20.0, PERIOD)
    fast = fp.predict(times)
    t0 = time.perf_counter()
    ref = ReferencePredictor(cfg).predict(m0, items, times)
    ref_s = time.perf_counter() - t0
    err_deg = float(np.degrees(np.abs(fast.q - ref.q)).max())

    rows = [
        ("bare pinocchio.aba", f"{aba_s * 1e6:.2f} us", "1.0x aba", ""),
        (
            "plant step (1 kHz)",
            f"{step_s * 1e6:.2f} us",
            f"{step_s / aba_s:.2f}x aba",
            f"real-time factor {rtf:.0f}x (target >= 100x) {'OK' if rtf >= 100 else 'MISS'}"
            f"{'' if plant.fused else ' [Pinocchio loop: model not supported by the kernel]'}",
        ),
        (
            "plant step, Pinocchio loop",
            f"{slow_s * 1e6:.2f} us",
            f"{slow_s / aba_s:.2f}x aba",
            f"fused kernel is {slow_s / step_s:.1f}x faster",
        ),
        (
            "prediction, 20 s horizon",
            f"{pred_s * 1e3:.2f} ms",
            f"{pred_s / aba_s:.0f}x aba",
            f"target <= 16 ms {'OK' if pred_s <= 0.016 else 'MISS'}",
        ),
        (
            "1 kHz reference rollout, 20 s",
            f"{ref_s * 1e3:.0f} ms",
            f"{ref_s / pred_s:.0f}x fast",
            "",
        ),
        (
            "ghost refresh, 20 s loop delay",
            f"{refresh_s * 1e3:.3f} ms",
            f"{refresh_s / aba_s:.0f}x aba",
            f"target <= 2 ms {'OK' if refresh_s <= 0.002 else 'MISS'}",
        ),
        (
            "fast vs 1 kHz reference",
            f"{err_deg:.2e} deg",
            "",
            f"target <= 1e-3 deg {'OK' if err_deg <= 1e-3 else 'MISS'}",
        ),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value, ratio, note in rows:
        print(f"{name:<{width}}  {value:>14}  {ratio:>14}  {note}")


if __name__ == "__main__":
    main()

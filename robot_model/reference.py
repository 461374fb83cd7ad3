"""The reference prediction: the 1 kHz nominal rollout of the plant itself.

The definition of "the nominal prediction" (same controller, nominal parameters, no
noise), used to check :class:`~mmteleop.robot_model.predictor.FastPredictor` and as its
fallback where the linear shortcut does not hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray
from mmteleop.robot_model.executor import Executor
from mmteleop.robot_model.plant import ControllerState, Measurement, Plant, PlantConfig


@dataclass(frozen=True)
class Prediction:
    """A predicted trajectory sampled at ``t``."""

    t: FloatArray  # [s] (n,)
    q: FloatArray  # [rad] (n, nq)
    dq: FloatArray  # [rad/s] (n, nq)
    linear: bool  # True: exact shortcut (torques and joints stayed inside limits)


class ReferencePredictor:
    """The 1 kHz nominal rollout: the plant itself, nominal parameters, no noise."""

    def __init__(self, config: PlantConfig) -> None:
        self.config = config.nominal()

    def plant_from(self, m: Measurement) -> Plant:
        """A noise-free nominal plant in the measured state."""
        cfg = self.config
        tick = round(m.t_m / cfg.dt)
        plant = Plant(cfg, m.q, tick0=tick)
        ctrl = ControllerState(tick, m.q_ref, m.dq_ref, m.q_goal, round(m.t_ramp_end / cfg.dt), m.w)
        plant.reset_state(m.q, m.dq, ctrl)
        return plant

    def predict(
        self, m: Measurement, schedule: list[tuple[float, FloatArray]], times: npt.ArrayLike
    ) -> Prediction:
        """Roll forward from ``m`` through the setpoints executing after ``t_m``."""
        plant = self.plant_from(m)
        ex = Executor(plant)
        for i, (t_e, q) in enumerate(schedule):
            if round(np.ceil(t_e / plant.dt - 1e-9)) > plant.tick:
                ex.submit_trusted(f"p{i}", "predictor", t_e, q)
        ts = np.atleast_1d(np.asarray(times, dtype=np.float64))
        order = np.argsort(ts)
        q_out = np.empty((ts.size, plant.arm.nq))
        dq_out = np.empty_like(q_out)
        for i in order:
            ex.advance_to(float(ts[i]))
            q_out[i], dq_out[i] = plant.q, plant.dq
        return Prediction(ts, q_out, dq_out, False)

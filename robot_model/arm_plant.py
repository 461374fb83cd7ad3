"""The arm a remote site drives: the interface of every plant engine and of a real arm's driver.

The remote site (``server/remote.py``) and the setpoint executor
(:mod:`mmteleop.robot_model.executor`) use nothing else of an arm. Two simulated engines
implement it -- :class:`mmteleop.robot_model.plant.Plant` (``plant = "pinocchio"``, the default)
and :class:`mmteleop.robot_model.mujoco_plant.MujocoPlant` (``plant = "mujoco"``) -- and a
driver for a real arm (an adapter over a vendor SDK) implements it too; the
contract, what each method must do on hardware and how stamps are mapped from the
device's clock, is docs/real_arm.md.

Time is the tick count of the common time base (``t = tick * dt``, Eqs. 10-11's
stamps): the site asks the arm to run up to a time and reads its measured state
there. The controller's digital state (reference, slope, goal, ramp end, integral)
is reported exactly; measured joint angles and speeds carry the sensor's noise.
"""

from __future__ import annotations

from typing import Protocol

import numpy.typing as npt

from mmteleop.checks import FloatArray
from mmteleop.robot_model.joint_check import JointTable
from mmteleop.robot_model.model import ArmModel
from mmteleop.robot_model.plant import ControllerState, Measurement, Plant, PlantConfig, PlantEngine


class ArmPlant(Protocol):
    """What the remote site and the executor need of an arm."""

    @property
    def config(self) -> PlantConfig:
        """Plant step ``dt``, command period, stability tolerances, engine."""
        ...

    @property
    def arm(self) -> ArmModel:
        """The console's model of this arm: joint names and the limits setpoints are checked
        against."""
        ...

    @property
    def tick(self) -> int:
        """Current tick (``t = tick * dt``)."""
        ...

    @property
    def ramp_end_tick(self) -> int:
        """Tick at which the active setpoint ramp ends (<= ``tick`` when holding)."""
        ...

    @property
    def dt(self) -> float: ...

    @property
    def t(self) -> float: ...

    @property
    def q(self) -> FloatArray:
        """[rad] joint angles now (the simulated truth; a driver returns its latest reading)."""
        ...

    @property
    def dq(self) -> FloatArray: ...

    def controller_state(self) -> ControllerState:
        """The on-board controller's digital state at the current tick."""
        ...

    def apply_setpoint(self, goal: npt.ArrayLike) -> int:
        """Start the ramp to ``goal`` at the current tick (``t_E``); returns its end tick."""
        ...

    def hold(self) -> None:
        """E-stop: stop any ramp and hold the current position."""
        ...

    def run(self, n_ticks: int, *, stop_when_stable: bool = False) -> bool:
        """Run ``n_ticks`` ticks; with ``stop_when_stable`` stop at the first tick where the
        active setpoint is completed and stable (``t'_E``). Returns whether it stopped so."""
        ...

    def advance_to(self, t: float) -> None:
        """Run until the arm's time is ``t`` (rounded down to the tick grid)."""
        ...

    def tick_of(self, t: float) -> int:
        """The tick at or just before time ``t``."""
        ...

    def measure(self) -> Measurement:
        """A measured state sample now, stamped ``t_m`` in the common time base."""
        ...

    def joint_table(self) -> JointTable:
        """The joints as the engine or device has them (the model check)."""
        ...


def make_plant(config: PlantConfig, q0: npt.ArrayLike | None = None, *, tick0: int = 0) -> ArmPlant:
    """The simulated arm of ``config.engine``, at rest at ``q0`` (default home) at ``tick0``.

    Everything is built here (MuJoCo's model compiled, kernels loaded), before the
    arm's first message.
    """
    if config.engine is PlantEngine.MUJOCO:
        # Imported here: the default engine never loads MuJoCo.
        from mmteleop.robot_model.mujoco_plant import MujocoPlant

        return MujocoPlant(config, q0, tick0=tick0)
    return Plant(config, q0, tick0=tick0)

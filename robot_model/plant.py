"""The simulated remote arm ("plant"): 1 kHz forward dynamics under its joint controller.

The plant integrates the *true* dynamics (articulated-body forward dynamics on a
perturbed model, true friction) with a fixed step, driven by the on-board controller
of :mod:`mmteleop.robot_model.controller`, which only knows the *nominal* model (its inverse
dynamics by RNEA). For a serial chain of revolute joints -- every registry arm --
the whole tick loop runs in one numba kernel on arrays copied from the Pinocchio
models at construction (:mod:`mmteleop.robot_model.chain_kernels`; it matches Pinocchio's
``rnea``/``aba`` to round-off). Any other model, or ``fused=False``, steps with
Pinocchio's ``rnea``/``aba`` from a Python loop instead. Measured states
carry seeded Gaussian sensor noise; the controller's own (digital) state -- reference,
slope, active goal, ramp end -- is reported exactly, as a real arm reports its
commanded position.

Time is an integer tick count; ``t = tick * dt`` in the common time base. Nothing here
reads a clock: callers step the plant to the time they want.

:class:`ControlledArm` is the part every simulated arm shares -- the controller's
state, setpoint ramps, the tick bookkeeping and the noisy measurement -- and
:class:`Plant` adds the physics above. ``PlantConfig.engine`` chooses the physics of a
remote site's arm: this plant (``"pinocchio"``, the default) or MuJoCo
(:mod:`mmteleop.robot_model.mujoco_plant`); :mod:`mmteleop.robot_model.arm_plant` is the interface
the remote site drives (docs/real_arm.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError
from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model.chain import Chain, chain_arrays
from mmteleop.robot_model.chain_kernels import run_ticks_kernel
from mmteleop.robot_model.dynamics import Dynamics, Mismatch, nominal_dynamics, true_dynamics
from mmteleop.robot_model.joint_check import JointTable
from mmteleop.robot_model.model import ArmModel, load_arm

# Rows of the controller state a measurement reports, in Measurement's order.
_MEASURED_ROWS = np.array([ctl.XQ, ctl.XV, ctl.XR, ctl.XS, ctl.XGOAL, ctl.XW])


class PlantEngine(StrEnum):
    """The physics that integrates a remote site's arm (docs/real_arm.md)."""

    PINOCCHIO = "pinocchio"
    """Featherstone's ABA on the perturbed Pinocchio model (numba kernels): this module."""
    MUJOCO = "mujoco"
    """The same URDF compiled into MuJoCo: :mod:`mmteleop.robot_model.mujoco_plant`."""


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines one simulated arm."""

    arm: str = "panda"
    dt: float = 1e-3  # [s] plant step (1 kHz)
    gravity: bool = True  # False: space arm
    gains: ctl.Gains = field(default_factory=ctl.Gains)
    mismatch: Mismatch = field(default_factory=Mismatch)
    noise_q: float = 2e-5  # [rad] std of measured joint angles
    noise_dq: float = 1e-3  # [rad/s] std of measured joint velocities
    period_s: float = 0.05  # [s] command period = setpoint ramp duration
    tol_q: float = 1e-3  # [rad] "completed and stable" joint error tolerance
    tol_v: float = 1e-2  # [rad/s] "completed and stable" joint speed tolerance
    seed: int = 0
    engine: PlantEngine = PlantEngine.PINOCCHIO  # what integrates the arm at the remote site

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "engine", PlantEngine(self.engine))
        except ValueError:
            engines = ", ".join(e.value for e in PlantEngine)
            raise ConfigError(
                f"plant engine must be one of {engines}; got {self.engine!r}"
            ) from None
        if not (1e-4 <= self.dt <= 1e-2):
            raise ConfigError(f"plant dt must be in [1e-4, 1e-2] s, got {self.dt!r}")
        if self.noise_q < 0 or self.noise_dq < 0:
            raise ConfigError(f"sensor noise must be >= 0, got {self.noise_q!r}, {self.noise_dq!r}")
        if self.tol_q <= 0 or self.tol_v <= 0:
            raise ConfigError(
                f"stability tolerances must be > 0, got {self.tol_q!r}, {self.tol_v!r}"
            )
        ticks = self.period_s / self.dt
        if self.period_s <= 0 or abs(ticks - round(ticks)) > 1e-6:
            raise ConfigError(
                f"period_s must be a positive multiple of dt={self.dt}, got {self.period_s!r}"
            )

    @property
    def period_ticks(self) -> int:
        return round(self.period_s / self.dt)

    def nominal(self) -> PlantConfig:
        """Same arm and controller, nominal parameters, no sensor noise."""
        return PlantConfig(
            arm=self.arm,
            dt=self.dt,
            gravity=self.gravity,
            gains=self.gains,
            mismatch=Mismatch.none(),
            noise_q=0.0,
            noise_dq=0.0,
            period_s=self.period_s,
            tol_q=self.tol_q,
            tol_v=self.tol_v,
            seed=self.seed,
        )


class Measurement(NamedTuple):
    """One measured state sample of the arm (noisy q, dq; exact controller state).

    Immutable; a named tuple because one is made for every sample of every arm.
    """

    t_m: float  # [s] measurement time
    q: FloatArray  # [rad] measured joint angles (noisy)
    dq: FloatArray  # [rad/s] measured joint velocities (noisy)
    q_ref: FloatArray  # [rad] controller reference at t_m
    dq_ref: FloatArray  # [rad/s] reference slope at t_m
    q_goal: FloatArray  # [rad] active setpoint target
    t_ramp_end: float  # [s] end of the active ramp (<= t_m when holding)
    w: FloatArray  # [rad s] controller integral state at t_m

    @classmethod
    def of_rows(cls, t_m: float, rows: FloatArray, t_ramp_end: float) -> Measurement:
        """A measurement whose arrays are the rows of one ``(6, nq)`` block, in the
        order q, dq, q_ref, dq_ref, q_goal, w (views: the block is not copied)."""
        return cls(t_m, rows[0], rows[1], rows[2], rows[3], rows[4], t_ramp_end, rows[5])


@dataclass(frozen=True)
class ControllerState:
    """The controller's digital state at one tick (what a predictor starts from)."""

    tick: int
    q_ref: FloatArray
    dq_ref: FloatArray
    q_goal: FloatArray
    ramp_end_tick: int
    w: FloatArray  # [rad s] integral of the reference error


def controller_params(
    cfg: PlantConfig, arm: ArmModel, nominal: Dynamics, true: Dynamics
) -> FloatArray:
    """The tick kernels' per-joint parameter matrix (rows ``controller.P*``): gains,
    nominal and true friction, limits and the stability tolerances."""
    lim = arm.limits
    p = np.zeros((ctl.N_P, arm.nq))
    p[ctl.PKP] = cfg.gains.kp
    p[ctl.PKD] = cfg.gains.kd
    p[ctl.PKI] = cfg.gains.ki
    p[ctl.PFVN] = nominal.viscous
    p[ctl.PFCN] = nominal.coulomb
    p[ctl.PFVT] = true.viscous
    p[ctl.PFCT] = true.coulomb
    p[ctl.PLIM] = lim.effort
    p[ctl.PLO] = lim.lower
    p[ctl.PHI] = lim.upper
    p[ctl.PTOLQ] = cfg.tol_q
    p[ctl.PTOLV] = cfg.tol_v
    return p


class ControlledArm(ABC):
    """A simulated arm under the on-board controller (:mod:`mmteleop.robot_model.controller`).

    It owns the controller's state (reference ramp, integral, torque), the tick
    count and the seeded sensor noise; a subclass integrates the physics in
    :meth:`_run_raw` (and mirrors :meth:`reset_state` into its engine in
    :meth:`_state_set`). The nominal model is the console's: the controller's
    inverse dynamics use it, whatever integrates the arm.
    """

    def __init__(
        self, config: PlantConfig | None = None, *, tick0: int = 0, true: Dynamics | None = None
    ) -> None:
        self.config = cfg = config or PlantConfig()
        self.arm: ArmModel = load_arm(cfg.arm)
        self.nominal = nominal_dynamics(self.arm, gravity=cfg.gravity)
        self.true = true or true_dynamics(self.arm, cfg.mismatch, cfg.seed, gravity=cfg.gravity)
        self._rng = np.random.default_rng([cfg.seed, 1])
        self._noise_scale = np.array([[cfg.noise_q], [cfg.noise_dq]])  # (2, 1) [rad, rad/s]
        self._p = controller_params(cfg, self.arm, self.nominal, self.true)
        self._x = np.zeros((ctl.N_X, self.arm.nq))
        self.tick = tick0
        self.ramp_end_tick = tick0
        self._ramping = False

    def _start(self, q0: npt.ArrayLike | None) -> None:
        """Put the arm at ``q0`` (default: home) at rest, holding it (end of a constructor)."""
        q_start = self.arm.home if q0 is None else self.arm.check_q(q0, "q0")
        self.reset_state(q_start, np.zeros(self.arm.nq))

    # -- state ---------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def t(self) -> float:
        """[s] current time."""
        return self.tick * self.config.dt

    @property
    def q(self) -> FloatArray:
        return readonly(self._x[ctl.XQ])

    @property
    def dq(self) -> FloatArray:
        return readonly(self._x[ctl.XV])

    @property
    def tau(self) -> FloatArray:
        """[N m] last commanded (saturated) joint torque."""
        return readonly(self._x[ctl.XCMD])

    def controller_state(self) -> ControllerState:
        x = self._x
        return ControllerState(
            self.tick,
            readonly(x[ctl.XR]),
            readonly(x[ctl.XS]),
            readonly(x[ctl.XGOAL]),
            self.ramp_end_tick,
            readonly(x[ctl.XW]),
        )

    def reset_state(
        self, q: npt.ArrayLike, dq: npt.ArrayLike, ctrl: ControllerState | None = None
    ) -> None:
        """Put the arm at ``(q, dq)``; without ``ctrl`` it holds ``q``."""
        x = self._x
        x[ctl.XQ] = q
        x[ctl.XV] = dq
        x[ctl.XW] = 0.0 if ctrl is None else ctrl.w
        if ctrl is None:
            x[ctl.XGOAL] = q
            ctl.set_reference_kernel(x, self._p, x[ctl.XQ].copy(), np.zeros(self.arm.nq))
            self.ramp_end_tick = self.tick
            self._ramping = False
        else:
            if ctrl.tick != self.tick:
                raise ConfigError(
                    f"controller state is for tick {ctrl.tick}, plant is at {self.tick}"
                )
            x[ctl.XGOAL] = ctrl.q_goal
            ctl.set_reference_kernel(x, self._p, np.array(ctrl.q_ref), np.array(ctrl.dq_ref))
            self.ramp_end_tick = ctrl.ramp_end_tick
            self._ramping = ctrl.ramp_end_tick > self.tick
        self._state_set()

    def _state_set(self) -> None:  # noqa: B027  (a hook: most engines need nothing)
        """Hook: the arm's state was set by :meth:`reset_state` (an engine copies it)."""

    # -- commanding ----------------------------------------------------------
    def apply_setpoint(self, goal: npt.ArrayLike) -> int:
        """Start a ramp to ``goal`` at the current tick; returns the ramp's end tick."""
        g = self.arm.check_q(goal, "setpoint")
        x = self._x
        r = x[ctl.XR].copy()
        n = ctl.ramp_ticks(r, g, self.arm.limits.velocity, self.config.period_ticks, self.dt)
        x[ctl.XGOAL] = g
        ctl.set_reference_kernel(x, self._p, r, (g - r) / (n * self.dt))
        self.ramp_end_tick = self.tick + n
        self._ramping = True
        return self.ramp_end_tick

    def hold(self) -> None:
        """Stop any ramp and hold the current position (e-stop)."""
        x = self._x
        x[ctl.XGOAL] = x[ctl.XQ]
        ctl.set_reference_kernel(x, self._p, x[ctl.XQ].copy(), np.zeros(self.arm.nq))
        self.ramp_end_tick = self.tick
        self._ramping = False

    # -- stepping ------------------------------------------------------------
    def run(self, n_ticks: int, *, stop_when_stable: bool = False) -> bool:
        """Step ``n_ticks`` (or until stable, if asked); returns whether it stopped stable."""
        end = self.tick + n_ticks
        while True:
            if self._ramping and self.tick >= self.ramp_end_tick:
                self._end_ramp()
            if self.tick >= end:
                return False
            stop = min(end, self.ramp_end_tick) if self._ramping else end
            if self._run_raw(stop - self.tick, stop_when_stable):
                return True

    def advance_to(self, t: float) -> None:
        """Step until the plant's time is ``t`` (rounded down to the tick grid)."""
        self.run(self.tick_of(t) - self.tick)

    def tick_of(self, t: float) -> int:
        """The tick at or just before time ``t``."""
        return int(np.floor(t / self.dt + 1e-9))

    def _end_ramp(self) -> None:
        x = self._x
        self._ramping = False
        ctl.set_reference_kernel(x, self._p, x[ctl.XGOAL].copy(), np.zeros(self.arm.nq))

    @abstractmethod
    def _run_raw(self, n: int, stop_when_stable: bool) -> bool:
        """Step ``n`` ticks inside one ramp segment; with ``stop_when_stable`` stop after
        the first stable tick. Returns whether it stopped stable."""

    def joint_table(self) -> JointTable:
        """The joints the physics integrates (the model check,
        :mod:`mmteleop.robot_model.joint_check`)."""
        return JointTable.of_arm(self.arm)

    # -- sensing -------------------------------------------------------------
    def measure(self) -> Measurement:
        """A measured state sample at the current time."""
        cfg, x = self.config, self._x
        n = self.arm.nq
        # One copy of the rows a sample reports; the returned arrays are read-only views.
        rows = x.take(_MEASURED_ROWS, axis=0)
        if cfg.noise_q and cfg.noise_dq:
            # One draw of 2n normals is the same stream as a draw of n for q, then n for dq.
            z = self._rng.standard_normal((2, n))
            z *= self._noise_scale
            rows[:2] += z
        elif cfg.noise_q:
            rows[0] += self._rng.normal(0.0, cfg.noise_q, n)
        elif cfg.noise_dq:
            rows[1] += self._rng.normal(0.0, cfg.noise_dq, n)
        rows.setflags(write=False)
        return Measurement.of_rows(self.t, rows, self.ramp_end_tick * self.dt)


class Plant(ControlledArm):
    """One simulated arm at the remote site, integrated by the numba/Pinocchio dynamics.

    ``fused=False`` forces the Pinocchio loop even where the fused numba kernel
    applies (for comparisons and benchmarks); :attr:`fused` says which one runs.
    """

    def __init__(
        self,
        config: PlantConfig | None = None,
        q0: npt.ArrayLike | None = None,
        *,
        tick0: int = 0,
        true: Dynamics | None = None,
        fused: bool = True,
    ) -> None:
        super().__init__(config, tick0=tick0, true=true)
        self._nom_data = self.nominal.model.createData()
        self._true_data = self.true.model.createData()
        self._chains: tuple[Chain, Chain] | None = None
        if fused:
            try:
                self._chains = (chain_arrays(self.nominal.model), chain_arrays(self.true.model))
            except ValueError:
                self._chains = None  # not a serial revolute chain: the Pinocchio loop runs
        self._start(q0)

    @property
    def fused(self) -> bool:
        """Whether the tick loop runs in the fused numba kernel (else Pinocchio's)."""
        return self._chains is not None

    def _run_raw(self, n: int, stop_when_stable: bool) -> bool:
        # The hot loop: nominal RNEA + torque_kernel, true ABA + integrate_kernel per tick.
        x, p, dt = self._x, self._p, self.dt
        if self._chains is not None:
            nom_c, true_c = self._chains
            done, stable = run_ticks_kernel(
                nom_c.table,
                nom_c.gravity,
                true_c.table,
                true_c.gravity,
                x,
                p,
                dt,
                n,
                stop_when_stable,
            )
            self.tick += done
            return bool(stable)
        # Fallback: two Pinocchio calls and the same two numba kernels per tick.
        q, v, a, tau = x[ctl.XQ], x[ctl.XV], x[ctl.XA], x[ctl.XTAU]
        nom, nd = self.nominal.model, self._nom_data
        tru, td = self.true.model, self._true_data
        rnea, aba = pin.rnea, pin.aba
        torque, integrate = ctl.torque_kernel, ctl.integrate_kernel
        for i in range(n):
            torque(rnea(nom, nd, q, v, a), x, p)
            if integrate(aba(tru, td, q, v, tau), x, p, dt) and stop_when_stable:
                self.tick += i + 1
                return True
        self.tick += n
        return False

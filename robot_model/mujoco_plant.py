"""The remote arm integrated by MuJoCo, under the same on-board controller (``plant = "mujoco"``).

Theory of operation
-------------------
Per 1 ms tick, exactly the on-board controller of :mod:`mmteleop.robot_model.controller` as in
:class:`mmteleop.robot_model.plant.Plant`: the torque ``tau = RNEA_nom(q, dq, a_des) + f_nom(dq)``
from the *nominal* (console's) model, saturated at the effort limits, becomes the
controls of the MuJoCo model's joint motors; one ``mj_step`` integrates the arm
(:mod:`mmteleop.robot_model.mujoco_model`: MuJoCo's own integrator, armature, damping, dry
friction, joint limits and contacts); the controller then reads the new joint state
and advances its reference ramp and integral
(:func:`mmteleop.robot_model.controller.observe_kernel`). The true friction is MuJoCo's
(``dof_damping``, ``dof_frictionloss``), so the controller's parameter rows for the true friction
are zero. Ramps, ``t_E``/``t'_E``, e-stop holds and the seeded sensor noise are
:class:`mmteleop.robot_model.plant.ControlledArm`'s, shared with the Pinocchio plant.

Speed: the tick loop runs as one numba kernel per segment (between setpoint events)
that calls MuJoCo's C ``mj_step`` directly (the library the Python bindings loaded,
through ``ctypes`` on the models' ``_address``), so a batch of ticks costs one Python
call. Where that library cannot be found the same loop runs in Python
(``batched=False`` forces it; both give the same numbers, see the tests).

The MuJoCo model is compiled at construction, never while stepping: a remote site
builds its plant before the first message.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

import mujoco
import numba.experimental.function_type  # noqa: F401  (numba types first-class C functions)
import numpy as np
import numpy.typing as npt
from numba import njit, types
from numba.core.types import WrapperAddressProtocol

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model.chain import chain_arrays
from mmteleop.robot_model.chain_kernels import N_WORK, rnea_into_kernel, rnea_kernel
from mmteleop.robot_model.dynamics import Dynamics
from mmteleop.robot_model.joint_check import JointTable, check_joints
from mmteleop.robot_model.mujoco_model import compile_arm, joint_table
from mmteleop.robot_model.plant import ControlledArm, PlantConfig


class SimulationError(MMTeleopError):
    """MuJoCo found the simulation unstable (and reset its state)."""


_UNSTABLE = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL)


def _mujoco_library() -> ctypes.CDLL | None:
    """The MuJoCo C library the bindings loaded (same file, so the same handle), if found."""
    folder = Path(mujoco.__file__).parent
    for name in (f"libmujoco.so.{mujoco.__version__}", "libmujoco.so", "libmujoco.dylib"):
        if (folder / name).is_file():
            try:
                return ctypes.CDLL(str(folder / name))
            except OSError:
                return None
    return None


class _CFunction(WrapperAddressProtocol):
    """A C function ``void f(const mjModel*, mjData*)`` as a numba first-class function
    (pointers passed as integers), so the kernel that calls it can be cached on disk."""

    def __init__(self, address: int) -> None:
        self._address = address

    def __wrapper_address__(self) -> int:
        return self._address

    def signature(self) -> Any:
        return types.void(types.int64, types.int64)


@functools.cache
def mj_step_function() -> _CFunction | None:
    """MuJoCo's C ``mj_step`` for :func:`run_mujoco_ticks_kernel`, or None without the library."""
    lib = _mujoco_library()
    if lib is None:
        return None
    address = ctypes.cast(lib.mj_step, ctypes.c_void_p).value
    return None if address is None else _CFunction(address)


@njit(cache=True)
def run_mujoco_ticks_kernel(
    step: Any,
    m_addr: int,
    d_addr: int,
    tab: FloatArray,
    g: FloatArray,
    x: FloatArray,
    p: FloatArray,
    qpos: FloatArray,
    qvel: FloatArray,
    ctrl: FloatArray,
    dt: float,
    n: int,
    stop_when_stable: bool,
) -> tuple[int, bool]:  # pragma: no cover
    """Up to ``n`` ticks of the controller around MuJoCo; returns ``(ticks done, stable)``.

    Per tick: nominal RNEA of ``(q, v, a_des)`` and ``torque_kernel`` give the motor
    controls, ``step`` (C ``mj_step``) integrates, ``observe_kernel`` reads the new
    ``qpos``/``qvel`` (views of the ``mjData``) into the controller. ``tab``/``g`` are the
    nominal chain's arrays, ``x``/``p`` the controller's state and parameters.
    """
    nq = x.shape[1]
    w = np.empty((nq, N_WORK))
    tau_c = np.empty(nq)
    q, v, a = x[ctl.XQ], x[ctl.XV], x[ctl.XA]
    for k in range(n):
        rnea_into_kernel(tab, g, q, v, a, tau_c, w)
        ctl.torque_kernel(tau_c, x, p)
        for i in range(nq):
            ctrl[i] = x[ctl.XCMD, i]
        step(m_addr, d_addr)
        if ctl.observe_kernel(qpos, qvel, x, p, dt) and stop_when_stable:
            return k + 1, True
    return n, False


class MujocoPlant(ControlledArm):
    """One simulated arm at the remote site, integrated by MuJoCo (module doc).

    ``model`` replaces the arm compiled from the registry's URDF (a user's own MJCF);
    it must pass the model check against the console's model of ``config.arm``
    (:func:`mmteleop.robot_model.joint_check.check_joints`) and have the plant's timestep.
    """

    def __init__(
        self,
        config: PlantConfig | None = None,
        q0: npt.ArrayLike | None = None,
        *,
        tick0: int = 0,
        true: Dynamics | None = None,
        model: mujoco.MjModel | None = None,
        batched: bool = True,
    ) -> None:
        super().__init__(config, tick0=tick0, true=true)
        cfg = self.config
        if model is None:
            model = compile_arm(self.arm, self.true, gravity=cfg.gravity, dt=cfg.dt)
        elif abs(model.opt.timestep - cfg.dt) > 1e-12:
            raise ConfigError(
                f"MuJoCo model timestep {model.opt.timestep} s differs from the plant step "
                f"{cfg.dt} s"
            )
        check_joints(self.arm, joint_table(model), where="the MuJoCo model")
        if model.nu != self.arm.nq or any(
            int(model.actuator_trnid[i, 0]) != i for i in range(model.nu)
        ):
            raise ConfigError(
                f"the MuJoCo model needs one joint motor per joint in joint order "
                f"({self.arm.nq}); it has {model.nu} actuators"
            )
        self.mj_model = model
        self.mj_data = mujoco.MjData(model)
        # The engine has its own friction: none is subtracted in the torque kernel.
        self._p[ctl.PFVT] = 0.0
        self._p[ctl.PFCT] = 0.0
        try:
            self._nom_chain: Any = chain_arrays(self.nominal.model)
        except ValueError as err:
            raise ConfigError(f"the MuJoCo plant needs a serial revolute chain: {err}") from None
        self._step = mj_step_function() if batched else None
        d, x = self.mj_data, self._x
        # The kernel's arguments but the tick count, once: each property read makes a view.
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._args = (
            self._step,
            model._address,
            d._address,
            self._nom_chain.table,
            self._nom_chain.gravity,
            x,
            self._p,
            self._qpos,
            self._qvel,
            self._ctrl,
            cfg.dt,
        )
        self._warnings = [d.warning[w] for w in _UNSTABLE]  # live views of the counters
        self._start(q0)
        if self._step is not None:  # load the compiled loop now, not at the first message
            self._run_raw(0, False)

    @property
    def batched(self) -> bool:
        """Whether the tick loop runs in the numba kernel around C ``mj_step``."""
        return self._step is not None

    def joint_table(self) -> JointTable:
        """The MuJoCo model's joints (names, limits), for the model check."""
        return joint_table(self.mj_model)

    def _state_set(self) -> None:
        d, x = self.mj_data, self._x
        d.qpos[:] = x[ctl.XQ]
        d.qvel[:] = x[ctl.XV]
        d.qacc_warmstart[:] = 0.0
        d.ctrl[:] = 0.0
        mujoco.mj_forward(self.mj_model, d)

    def _run_raw(self, n: int, stop_when_stable: bool) -> bool:
        before = [w.number for w in self._warnings]
        if self._step is not None:
            done, stable = run_mujoco_ticks_kernel(*self._args, n, stop_when_stable)
        else:
            m, d, x, p, dt = self.mj_model, self.mj_data, self._x, self._p, self.dt
            chain = self._nom_chain
            done, stable = n, False
            q, v, a = x[ctl.XQ], x[ctl.XV], x[ctl.XA]
            for i in range(n):
                ctl.torque_kernel(rnea_kernel(chain.table, chain.gravity, q, v, a), x, p)
                self._ctrl[:] = x[ctl.XCMD]
                mujoco.mj_step(m, d)
                if ctl.observe_kernel(self._qpos, self._qvel, x, p, dt) and stop_when_stable:
                    done, stable = i + 1, True
                    break
        self.tick += done
        if [w.number for w in self._warnings] != before:
            raise SimulationError(
                f"MuJoCo reported an unstable simulation before t = {self.t:.3f} s "
                "(bad accelerations or velocities; it resets the state)"
            )
        return bool(stable)

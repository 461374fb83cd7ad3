"""How wrong a ghost can be that knows every command: the model-mismatch error bound.

Theory of operation
-------------------
The console predicts with the nominal model under the arm's own controller
(:mod:`mmteleop.robot_model.controller`); the arm runs the true model. Both follow the same
reference ``r`` when the console knows every command, and both controllers are
the same inverse-dynamics PID, so the difference ``e = q_true - q_pred`` obeys the
closed loop's *linear* error dynamics driven by what the nominal model gets wrong::

    e'' + Kd e' + Kp e + Ki (integral of e) = d(t)
    d = M_t^-1 [ (M_n - M_t) a_des + (h_n - h_t) + (f_n - f_t) ]

(``M``, ``h``: inertia matrix and bias forces of the nominal ``n`` and true ``t``
models; ``f``: joint friction; ``a_des``: the controller's commanded
acceleration). Starting from the measured state, the prediction differs from the
arm by the sensor noise, which the same dynamics make decay. So, per joint,

    |e(t)| <= ||g||_1 * sup|d| + |response to the measurement noise|

where ``||g||_1`` is the peak-to-peak gain of the error dynamics (the sum of the
absolute impulse response of the discrete closed loop, exactly as the plant
integrates it). ``sup|d|`` is taken over states the planned motion can reach: every
configuration inside the joint limits, joint speeds up to the planner's speed bound
and commanded accelerations up to the largest ``a_des`` the planner's reference can
cause (a train of equal slope steps of ``ACCEL_MAX * period`` every period, run
through the closed loop). It is sampled, not maximised exactly: the bound is a
physics estimate of the worst case, to compare measured errors with, not a proof.

:func:`mismatch_error_bound` returns the bound of the mean over joints of ``|e|``:
the quantity the metrics score.

The MuJoCo engine (``plant = "mujoco"``, :mod:`mmteleop.robot_model.mujoco_model`) integrates
the same true rigid-body parameters, but its Coulomb friction is a dry-friction
constraint: ``|F| <= c_t`` while a joint sticks, ``c_t sign(dq)`` while it slides,
where the nominal model compensates ``c_n tanh(dq / eps)``. The friction gap is then
not evaluated but bounded per joint, whatever ``dq``: for ``dq > 0``,
``c_n tanh - c_t`` lies in ``(-c_t, c_n - c_t]``, and at ``dq = 0`` it is ``-F``, so
``|f_n - f_t| <= |b_n - b_t| |dq| + max(c_n, c_t)`` (``b``: viscous). It enters as
``|M_t^-1| (that gap)`` beside ``|M_t^-1 (rigid-body part)|``. The other engine
differences (damping integrated implicitly: ``O(dt b / M)`` relative; soft joint
limits and contacts) are not in the bound: the planned motion stays inside the
limits and clear of the collidable pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model.dynamics import Dynamics, nominal_dynamics, true_dynamics
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig, PlantEngine

__all__ = [
    "ErrorBound",
    "a_des_bound",
    "error_gain",
    "mismatch_error_bound",
    "schedule_error_bound",
]

NOISE_SIGMAS = 4.0  # the measurement noise enters as this many standard deviations


def error_gain(gains: ctl.Gains, dt: float, horizon_s: float = 5.0) -> float:
    """``||g||_1`` [s^2]: peak position error per unit acceleration disturbance."""
    a = np.asarray(ctl.error_transition(gains, dt))
    z = np.array([dt * dt, dt, 0.0])  # a disturbance d adds d*dt to e' and d*dt^2 to e
    total = 0.0
    for _ in range(round(horizon_s / dt)):
        total += abs(z[0])
        z = a @ z
    return total


def a_des_bound(gains: ctl.Gains, dt: float, period_s: float, accel: float) -> float:
    """Largest ``|a_des|`` [rad/s^2] a reference of linear ramps can cause whose slope
    changes by at most ``accel * period_s`` per ramp (the planner's acceleration bound)."""
    a = np.asarray(ctl.error_transition(gains, dt))
    n = round(period_s / dt)
    ds = accel * period_s
    z = np.zeros(3)
    peak = 0.0
    for _ in range(round(5.0 / period_s)):  # same-sign steps every period until periodic
        z[1] -= ds  # the slope of r jumps by ds: e' = q' - s jumps by -ds
        for _ in range(n):
            acc = -gains.kp * z[0] - gains.kd * z[1] + gains.ki * z[2]
            peak = max(peak, abs(acc))
            z = a @ z
    return peak + accel  # plus the reference's own (average) acceleration


def _disturbance(
    nom: Dynamics,
    true: Dynamics,
    q: FloatArray,
    v: FloatArray,
    acc: FloatArray,
    *,
    dry_friction: bool = False,
) -> FloatArray:
    dn, dt_ = nom.model.createData(), true.model.createData()
    m_n = pin.crba(nom.model, dn, q)
    m_t = pin.crba(true.model, dt_, q)
    m_n = np.triu(m_n) + np.triu(m_n, 1).T
    m_t = np.triu(m_t) + np.triu(m_t, 1).T
    h_n = pin.rnea(nom.model, dn, q, v, np.zeros_like(q))
    h_t = pin.rnea(true.model, dt_, q, v, np.zeros_like(q))
    if dry_friction:  # the MuJoCo engine: the friction gap bounded (module docstring)
        rigid = np.linalg.solve(m_t, (m_n - m_t) @ acc + (h_n - h_t))
        gap = np.abs(nom.viscous - true.viscous) * np.abs(v)
        gap = gap + np.maximum(nom.coulomb, true.coulomb)
        return np.abs(rigid) + np.abs(np.linalg.inv(m_t)) @ gap
    th = np.tanh(v / ctl.COULOMB_EPS)
    f_n = nom.viscous * v + nom.coulomb * th
    f_t = true.viscous * v + true.coulomb * th
    return np.linalg.solve(m_t, (m_n - m_t) @ acc + (h_n - h_t) + (f_n - f_t))


@dataclass(frozen=True)
class ErrorBound:
    """The model-mismatch bound of one plant configuration (module docstring).

    Attributes:
        per_joint_rad: Bound of ``|e_j|`` per joint [rad].
        mean_rad: Bound of the mean over joints of ``|e_j|`` [rad].
        gain_s2: ``||g||_1`` [s^2].
        a_des_max: Largest commanded acceleration considered [rad/s^2].
        d_max: Largest sampled disturbance ``|d_j|`` per joint [rad/s^2].
    """

    per_joint_rad: FloatArray
    mean_rad: float
    gain_s2: float
    a_des_max: float
    d_max: FloatArray

    @property
    def mean_mdeg(self) -> float:
        return math.degrees(self.mean_rad) * 1e3


def mismatch_error_bound(
    config: PlantConfig,
    *,
    speed: FloatArray,
    accel: float,
    horizon_s: float = 0.0,
    samples: int = 400,
    seed: int = 0,
) -> ErrorBound:
    """The bound of the ghost's error when every command is known (module docstring).

    Args:
        config: The arm as simulated (its true model is the one seeded by ``config``;
            ``config.engine`` says whose friction law the arm has).
        speed: Joint speed bound of the planned motion [rad/s] (the consoles' planner
            keeps ``SPEED_FRAC`` of the velocity limits, ``mmteleop.console.rules.planning``).
        accel: The planner's acceleration bound [rad/s^2] (``ACCEL_MAX`` there).
        horizon_s: Shortest time from the measurement to the predicted instant [s]
            (the downlink delay): the noise has decayed that much.
        samples: Random states the disturbance is evaluated at.
        seed: Seed of those states.
    """
    arm = load_arm(config.arm)
    nom = nominal_dynamics(arm, gravity=config.gravity)
    true = true_dynamics(arm, config.mismatch, config.seed, gravity=config.gravity)
    gain = error_gain(config.gains, config.dt)
    a_max = a_des_bound(config.gains, config.dt, config.period_s, accel)
    rng = np.random.default_rng(seed)
    lim = arm.limits
    d_max = np.zeros(arm.nq)
    dry = config.engine is PlantEngine.MUJOCO
    for _ in range(samples):
        q = rng.uniform(lim.lower, lim.upper)
        v = rng.uniform(-1.0, 1.0, arm.nq) * speed
        acc = rng.choice([-1.0, 1.0], arm.nq) * a_max
        d_max = np.maximum(d_max, np.abs(_disturbance(nom, true, q, v, acc, dry_friction=dry)))
    # Measurement noise: the worst response of the error dynamics after the horizon.
    a = np.asarray(ctl.error_transition(config.gains, config.dt))
    z = NOISE_SIGMAS * np.array([config.noise_q, config.noise_dq, 0.0])
    z = np.linalg.matrix_power(a, round(horizon_s / config.dt)) @ z
    noise = 0.0
    for _ in range(round(2.0 / config.dt)):
        noise = max(noise, abs(z[0]))
        z = a @ z
    per_joint = gain * d_max + noise
    return ErrorBound(per_joint, float(per_joint.mean()), gain, a_max, d_max)


def schedule_error_bound(
    config: PlantConfig, q0: FloatArray, goals: FloatArray, *, hold_s: float = 1.0
) -> FloatArray:
    """Per-joint bound of ``|e_j|`` [rad] for one known schedule (module docstring).

    The same bound ``||g||_1 * sup|d|`` as :func:`mismatch_error_bound`, with ``sup|d|``
    taken along this schedule's own motion instead of sampled over the workspace: the
    arm starts at rest at ``q0`` (no noise) and the setpoints ``goals`` (n, nq) apply
    one per command period, each a ramp of one period (no ramp may need stretching).
    The nominal closed loop is followed exactly in error coordinates
    (``q = r + e``, ``dq = s + e'``, ``a_des = -Kp e - Kd e' + Ki w``), and ``d`` is
    evaluated at every tick of it and of ``hold_s`` after the last ramp. ``d`` is taken
    on the nominal motion, not the true one: they differ by ``e`` itself, a second-order
    change of ``d``.
    """
    arm = load_arm(config.arm)
    goals = np.asarray(goals, dtype=np.float64)
    q0 = arm.check_q(q0, "q0")
    if goals.ndim != 2 or goals.shape[1] != arm.nq:
        raise ConfigError(f"goals must be (n, {arm.nq}), got shape {goals.shape}")
    n = config.period_ticks
    slopes = np.diff(np.vstack([q0, goals]), axis=0) / config.period_s
    if (np.abs(slopes) > np.asarray(arm.limits.velocity)).any():
        raise ConfigError("a ramp of the schedule exceeds the velocity limit (it would stretch)")
    nom = nominal_dynamics(arm, gravity=config.gravity)
    true = true_dynamics(arm, config.mismatch, config.seed, gravity=config.gravity)
    a = np.asarray(ctl.error_transition(config.gains, config.dt))
    kp, kd, ki = config.gains.kp, config.gains.kd, config.gains.ki
    z = np.zeros((3, arm.nq))
    r = q0.copy()
    s_prev = np.zeros(arm.nq)
    d_max = np.zeros(arm.nq)
    rows = [*slopes, *[np.zeros(arm.nq)] * max(1, round(hold_s / config.period_s))]
    for s in rows:
        z[1] -= s - s_prev  # the slope of r jumps: e' = dq - s jumps by the opposite
        s_prev = s
        for _ in range(n):
            acc = -kp * z[0] - kd * z[1] + ki * z[2]
            d = _disturbance(nom, true, r + z[0], s + z[1], acc)
            d_max = np.maximum(d_max, np.abs(d))
            z = a @ z
            r = r + s * config.dt
    return error_gain(config.gains, config.dt) * d_max

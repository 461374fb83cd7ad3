"""The MuJoCo plant: the same on-board controller and executor, the arm integrated by MuJoCo.

Bounds come from the controller's spec (the closed loop's error dynamics, the
stability tolerances, one plant step) and the model (armature, friction), never
from a run's output.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from mmteleop.errors import ConfigError
from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model.arm_plant import make_plant
from mmteleop.robot_model.dynamics import Mismatch, nominal_dynamics, true_dynamics
from mmteleop.robot_model.error_bound import error_gain
from mmteleop.robot_model.executor import ExecKind, Executor
from mmteleop.robot_model.joint_check import ModelMismatchError
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.mujoco_model import compile_arm, joint_table
from mmteleop.robot_model.mujoco_plant import MujocoPlant, SimulationError
from mmteleop.robot_model.plant import Plant, PlantConfig, PlantEngine


def quiet(**kw: object) -> PlantConfig:
    """A MuJoCo plant config without sensor noise."""
    return PlantConfig(noise_q=0.0, noise_dq=0.0, engine=PlantEngine.MUJOCO, **kw)  # type: ignore[arg-type]


def test_the_compiled_arm_has_the_urdfs_dynamics() -> None:
    """Without mismatch MuJoCo's inertia matrix (with armature) and bias forces equal the
    nominal Pinocchio model's at random states: the MJCF is the console's arm (only
    the engine differs), with 7 dof, a 1 ms step, one motor per joint at the URDF's
    effort limits, and the arm spec's damping and dry friction."""
    arm = load_arm("panda")
    nom = nominal_dynamics(arm, gravity=True)
    model = compile_arm(arm, true_dynamics(arm, Mismatch.none(), 0), gravity=True, dt=1e-3)
    assert (model.nq, model.nv, model.nu, model.opt.timestep) == (7, 7, 7, 1e-3)
    np.testing.assert_array_equal(model.actuator_ctrlrange[:, 1], arm.limits.effort)
    np.testing.assert_array_equal(model.dof_damping, arm.viscous)
    np.testing.assert_array_equal(model.dof_frictionloss, arm.coulomb)
    np.testing.assert_array_equal(model.dof_armature, arm.spec.armature)
    data = mujoco.MjData(model)
    pdata = nom.model.createData()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(arm.limits.lower, arm.limits.upper)
        v = rng.uniform(-1.0, 1.0, 7)
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(model, data)
        m_mj = np.zeros((7, 7))
        mujoco.mj_fullM(model, data, m_mj)
        m_pin = pin.crba(nom.model, pdata, q)
        m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
        np.testing.assert_allclose(m_mj, m_pin, atol=1e-9)
        h_pin = pin.rnea(nom.model, pdata, q, v, np.zeros(7))
        np.testing.assert_allclose(data.qfrc_bias, h_pin, atol=1e-9)


def test_step_setpoint_is_tracked_and_settles_with_t_e_stable_stamped() -> None:
    """A 0.05 rad step on every joint is reached and stamped t'_E. Bound: the ramp (one
    command period), twice the time the nominal error dynamics (triple pole at 30 rad/s)
    take to bring a 0.05 rad error under tol_q (the approach, and the slip after a
    stick), and two stick phases of MuJoCo's dry friction: a joint stuck with an error
    e > tol_q breaks away at the latest when the integral term's torque
    M_jj Ki e t reaches its friction c_j, i.e. after c_j / (M_jj Ki tol_q) (M_jj the true
    diagonal inertia with armature at the goal); one stick on the approach, one after
    the overshoot the wound-up integral causes."""
    plant = MujocoPlant(quiet())
    ex = Executor(plant)
    goal = plant.arm.home + 0.05
    ex.submit("s", "c1", [(0.2, goal)], now=0.0)
    events = ex.advance_to(3.0)
    assert [e.kind for e in events] == [ExecKind.EXECUTED, ExecKind.STABLE]
    t_exec, t_stable = events[0].t, events[1].t
    assert events[1].t_E == t_exec == pytest.approx(0.2)
    a = np.asarray(ctl.error_transition(plant.config.gains, plant.dt))
    z = np.array([0.05, 0.0, 0.0])
    k = 0
    while abs(z[0]) > plant.config.tol_q or k < 10:
        z = a @ z
        k += 1
    m = pin.crba(plant.true.model, plant.true.model.createData(), goal)
    stick = plant.true.coulomb / (np.diag(m) * plant.config.gains.ki * plant.config.tol_q)
    settle = plant.config.period_s + 2 * k * plant.dt + 2 * float(stick.max())
    assert t_exec + plant.config.period_s < t_stable <= t_exec + settle
    assert np.abs(plant.q - goal).max() < plant.config.tol_q
    assert np.abs(plant.dq).max() < plant.config.tol_v


def test_setpoint_executes_at_t_e_within_one_plant_step() -> None:
    """t_E lies in [t_e, t_e + dt) for an off-grid t_e, as for the Pinocchio plant."""
    plant = MujocoPlant(quiet())
    ex = Executor(plant)
    t_e = 0.1234567
    ex.submit("s", "c1", [(t_e, plant.arm.home + 0.01)], now=0.0)
    (executed,) = [e for e in ex.advance_to(0.5) if e.kind is ExecKind.EXECUTED]
    assert t_e <= executed.t < t_e + plant.dt
    assert plant.controller_state().q_goal == pytest.approx(plant.arm.home + 0.01)


def test_an_estop_holds_where_the_arm_was() -> None:
    """E-stop mid-motion: the queue is dropped, the arm brakes and comes to rest at the
    position it had, within tol_q. The braking excursion is bounded by the nominal
    error dynamics from the measured speed (no mismatch here: only the engine differs;
    the torques stay under the effort limits, so the loop is the linear one) plus
    MuJoCo's dry friction seen as a disturbance: ||g||_1 * |M^-1| c per joint
    (robot_model/error_bound.py's gain and friction gap)."""
    cfg = quiet(mismatch=Mismatch.none())
    plant = MujocoPlant(cfg)
    ex = Executor(plant)
    home = plant.arm.home
    step = np.zeros(7)
    step[[0, 3, 5]] = 0.025  # 0.5 rad/s: braking at Kd * 0.5 rad/s stays under the effort limits
    seq = [(0.1 + 0.05 * i, home + step * (i + 1)) for i in range(10)]
    assert ex.submit("s", "c1", seq, now=0.0).accepted
    ex.advance_to(0.32)
    dropped = ex.hold(0.32)
    assert dropped and all(r.reason.value == "estopped" for r in dropped)
    q_hold, v0 = np.array(plant.q), np.array(plant.dq)
    assert np.abs(v0).max() > 0.3  # it was moving
    a = np.asarray(ctl.error_transition(cfg.gains, cfg.dt))
    nom = nominal_dynamics(plant.arm, gravity=cfg.gravity)
    m = pin.crba(nom.model, nom.model.createData(), q_hold)
    m = np.triu(m) + np.triu(m, 1).T
    friction = error_gain(cfg.gains, cfg.dt) * (np.abs(np.linalg.inv(m)) @ plant.arm.coulomb)
    peak = np.zeros(7)
    for j in range(7):
        z = np.array([0.0, v0[j], 0.0])
        for _ in range(2000):
            z = a @ z
            peak[j] = max(peak[j], abs(z[0]))
    worst = np.zeros(7)
    for _ in range(2000):
        plant.run(1)
        worst = np.maximum(worst, np.abs(plant.q - q_hold))
        assert np.all(np.abs(plant.tau) < plant.arm.limits.effort)  # the linear loop holds
    assert np.all(worst <= peak + friction + 1e-9), (worst, peak + friction)
    assert np.abs(plant.q - q_hold).max() < cfg.tol_q
    assert np.abs(plant.dq).max() < cfg.tol_v
    assert plant.controller_state().q_goal == pytest.approx(q_hold)
    assert ex.queued == 0


def _run(plant: MujocoPlant | Plant) -> tuple[np.ndarray, list[np.ndarray]]:
    ex = Executor(plant)
    home = plant.arm.home
    seq = [(0.05 * (i + 1), home + 0.03 * math.sin(0.3 * i) * np.ones(7)) for i in range(40)]
    ex.submit("s", "c1", seq, now=0.0)
    samples = []
    for k in range(1, 61):
        ex.advance_to(0.05 * k)
        m = plant.measure()
        samples.append(np.concatenate([[m.t_m], m.q, m.dq, m.w]))
    return np.array(plant.q), samples


def test_same_seed_gives_the_same_run_and_the_batched_loop_equals_the_python_loop() -> None:
    """Two MuJoCo plants with one seed run bit for bit alike (noise included); the
    numba loop around C mj_step gives exactly the Python loop's numbers; another seed
    changes the noise."""
    cfg = PlantConfig(engine=PlantEngine.MUJOCO, seed=7)
    a, b = MujocoPlant(cfg), MujocoPlant(cfg)
    slow = MujocoPlant(cfg, batched=False)
    assert a.batched and not slow.batched
    qa, sa = _run(a)
    qb, sb = _run(b)
    _, ss = _run(slow)
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_array_equal(np.array(sa), np.array(sb))
    np.testing.assert_array_equal(np.array(sa), np.array(ss))
    _, sc = _run(MujocoPlant(replace(cfg, seed=8)))
    assert not np.array_equal(np.array(sa), np.array(sc))


def test_the_engines_follow_one_trajectory_within_the_friction_gap() -> None:
    """Without mismatch the Pinocchio and MuJoCo plants integrate the same arm under the
    same controller; they differ only by MuJoCo's friction law and integrator. The
    gap stays inside ||g||_1 * |M^-1| max(c) per joint (the dry-friction term of
    robot_model/error_bound.py), M taken at its smallest over the path's configurations
    through the largest |M^-1| seen."""
    cfg = PlantConfig(noise_q=0.0, noise_dq=0.0, mismatch=Mismatch.none(), gravity=False)
    pq, _ = _run(Plant(cfg))
    mq, _ = _run(MujocoPlant(replace(cfg, engine=PlantEngine.MUJOCO)))
    arm = load_arm("panda")
    nom = nominal_dynamics(arm, gravity=False)
    data = nom.model.createData()
    inv = np.zeros((7, 7))
    for s in np.linspace(-1.0, 1.0, 21):
        m = pin.crba(nom.model, data, arm.home + 0.03 * s)
        inv = np.maximum(inv, np.abs(np.linalg.inv(np.triu(m) + np.triu(m, 1).T)))
    gap = error_gain(cfg.gains, cfg.dt) * (inv @ arm.coulomb)
    assert np.all(np.abs(pq - mq) <= gap), (np.abs(pq - mq), gap)
    assert np.abs(pq - mq).max() > 0.0  # two engines, not one


def test_the_model_check_refuses_a_mismatched_arm() -> None:
    """A MuJoCo model of another arm, or of the Panda with one joint limit changed, is
    refused with the joints named."""
    panda, xarm = load_arm("panda"), load_arm("xarm7")
    other = compile_arm(xarm, true_dynamics(xarm, Mismatch.none(), 0), gravity=True, dt=1e-3)
    with pytest.raises(ModelMismatchError, match=r"panda_joint1.*not in the model: joint1"):
        MujocoPlant(quiet(), model=other)
    edited = compile_arm(panda, true_dynamics(panda, Mismatch.none(), 0), gravity=True, dt=1e-3)
    edited.jnt_range[3, 0] = -2.9
    with pytest.raises(ModelMismatchError, match=r"panda_joint4: lower limit -3\.071800 rad"):
        MujocoPlant(quiet(), model=edited)
    assert joint_table(edited).names == panda.joint_names  # names alone agree


def test_make_plant_builds_the_configured_engine_and_refuses_an_unknown_one() -> None:
    """``PlantConfig.engine`` picks the plant; a bad engine name lists the valid ones."""
    assert isinstance(make_plant(PlantConfig()), Plant)
    assert isinstance(make_plant(quiet()), MujocoPlant)
    with pytest.raises(ConfigError, match="pinocchio, mujoco; got 'bullet'"):
        PlantConfig(engine="bullet")  # type: ignore[arg-type]


@pytest.mark.parametrize("batched", [True, False], ids=["numba_loop", "python_loop"])
def test_an_unstable_simulation_raises_simulation_error_naming_the_time(
    batched: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A state MuJoCo calls unstable (joint speeds of 1e11 rad/s, above its mjMAXVAL of
    1e10) makes either loop raise SimulationError naming the time reached; the ticks
    run are counted, and the next run, from the state MuJoCo reset to, is finite and
    does not raise again (the warning counters are compared per run)."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    p = MujocoPlant(quiet(), batched=batched)
    assert p.batched is batched
    p.run(10)
    p.reset_state(p.q, np.full(p.arm.nq, 1e11))
    with pytest.raises(SimulationError, match=r"unstable simulation before t = 0\.015 s"):
        p.run(5)
    assert p.tick == 15
    p.run(5)
    assert p.tick == 20 and np.isfinite(p.q).all() and np.isfinite(p.dq).all()

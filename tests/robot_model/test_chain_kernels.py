"""The numba serial-chain dynamics against Pinocchio, and the fused plant loop."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model import plant as plant_module
from mmteleop.robot_model.arms import available_arms
from mmteleop.robot_model.chain import chain_arrays
from mmteleop.robot_model.chain_kernels import (
    aba_kernel,
    rnea_kernel,
    rnea_many_kernel,
    run_ticks_kernel,
)
from mmteleop.robot_model.dynamics import Mismatch, nominal_dynamics, true_dynamics
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import Plant, PlantConfig, controller_params

REL_TOL = 1e-9
N_STATES = 25


def _models(arm_name: str, kind: str, gravity: bool) -> pin.Model:
    arm = load_arm(arm_name)
    if kind == "nominal":
        return nominal_dynamics(arm, gravity=gravity).model
    return true_dynamics(arm, Mismatch(), seed=11, gravity=gravity).model


def _states(
    model: pin.Model, rng: np.random.Generator, n: int = N_STATES
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    return [
        (rng.uniform(lo, hi), rng.normal(0.0, 1.5, model.nv), rng.normal(0.0, 10.0, model.nv))
        for _ in range(n)
    ]


def _rel_err(ours: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(ours - ref).max() / max(1.0, float(np.abs(ref).max())))


CASES = [
    (arm, kind, gravity)
    for arm in available_arms()
    for kind in ("nominal", "true")
    for gravity in (True, False)
]


@pytest.mark.parametrize("arm", available_arms())
def test_batch_rnea_matches_pinocchio_row_by_row(arm: str) -> None:
    """The predictor's batched feasibility RNEA equals pin.rnea on every row."""
    model = _models(arm, "nominal", True)
    data = model.createData()
    chain = chain_arrays(model)
    states = _states(model, np.random.default_rng(5))
    q, v, a = (np.array([s[i] for s in states]) for i in range(3))
    tau = rnea_many_kernel(chain.table, chain.gravity, q, v, a)
    ref = np.array([pin.rnea(model, data, *s) for s in states])
    assert tau.shape == ref.shape
    assert _rel_err(tau, ref) < REL_TOL


@pytest.mark.parametrize(("arm", "kind", "gravity"), CASES)
def test_rnea_and_aba_match_pinocchio(arm: str, kind: str, gravity: bool) -> None:
    """Inverse and forward dynamics equal pin.rnea / pin.aba at random states."""
    model = _models(arm, kind, gravity)
    data = model.createData()
    chain = chain_arrays(model)
    rng = np.random.default_rng(5)
    for q, v, u in _states(model, rng):
        tau = rnea_kernel(chain.table, chain.gravity, q, v, u)
        assert _rel_err(tau, pin.rnea(model, data, q, v, u)) < REL_TOL
        ddq = aba_kernel(chain.table, chain.gravity, q, v, u)
        assert _rel_err(ddq, pin.aba(model, data, q, v, u)) < REL_TOL


def test_gravity_off_leaves_no_torque_at_rest() -> None:
    """Without gravity an arm at rest with zero acceleration needs no torque."""
    model = _models("panda", "true", gravity=False)
    chain = chain_arrays(model)
    np.testing.assert_array_equal(chain.gravity, np.zeros(3))
    q = np.array(load_arm("panda").home)
    zero = np.zeros(model.nv)
    np.testing.assert_allclose(rnea_kernel(chain.table, chain.gravity, q, zero, zero), 0.0)
    assert np.abs(rnea_kernel(chain.table, np.array([0.0, 0.0, -9.81]), q, zero, zero)).max() > 1


def test_armature_is_treated_as_pinocchio_does() -> None:
    """rnea adds armature * a; aba inverts M(q) + diag(armature), i.e. inverts our rnea."""
    model = _models("xarm7", "true", gravity=True)
    data = model.createData()
    bare = pin.Model(model)
    bare.armature[:] = 0.0
    bare_data = bare.createData()
    chain, bare_chain = chain_arrays(model), chain_arrays(bare)
    assert np.all(chain.armature > 0)
    rng = np.random.default_rng(9)
    for q, v, a in _states(model, rng, 10):
        with_arm = rnea_kernel(chain.table, chain.gravity, q, v, a)
        without = rnea_kernel(bare_chain.table, bare_chain.gravity, q, v, a)
        np.testing.assert_allclose(with_arm - without, model.armature * a, rtol=0, atol=1e-9)
        # Pinocchio does the same in rnea ...
        pin_diff = pin.rnea(model, data, q, v, a) - pin.rnea(bare, bare_data, q, v, a)
        np.testing.assert_allclose(pin_diff, model.armature * a, rtol=0, atol=1e-9)
        # ... and its aba is the inverse of that rnea (armature included in D).
        ddq = aba_kernel(chain.table, chain.gravity, q, v, a)
        back = rnea_kernel(chain.table, chain.gravity, q, v, ddq)
        assert _rel_err(back, a) < REL_TOL
        assert _rel_err(ddq, aba_kernel(bare_chain.table, bare_chain.gravity, q, v, a)) > 1e-3


def test_chain_arrays_copy_the_model() -> None:
    """Placements, axes and inertias are the model's; the table rebuilds liMi(q)."""
    model = _models("ur5", "true", gravity=True)
    data = model.createData()
    chain = chain_arrays(model)
    assert chain.nq == model.nq == 6
    q = np.linspace(-1.0, 1.2, model.nq)
    pin.forwardKinematics(model, data, q)
    for k in range(chain.nq):
        i = k + 1
        np.testing.assert_array_equal(
            chain.placement_rotation[k], model.jointPlacements[i].rotation
        )
        np.testing.assert_array_equal(
            chain.placement_translation[k], model.jointPlacements[i].translation
        )
        assert chain.mass[k] == model.inertias[i].mass
        np.testing.assert_array_equal(chain.lever[k], model.inertias[i].lever)
        np.testing.assert_array_equal(chain.inertia_com[k], model.inertias[i].inertia)
        np.testing.assert_array_equal(chain.spatial_inertia[k], model.inertias[i].matrix())
        kind = model.joints[i].shortname()
        assert (
            chain.axis[k].tolist()
            == {
                "JointModelRX": [1.0, 0.0, 0.0],
                "JointModelRY": [0.0, 1.0, 0.0],
                "JointModelRZ": [0.0, 0.0, 1.0],
            }[kind]
        )
        t = chain.table[k]
        rot = (t[0:9] + np.cos(q[k]) * t[9:18] + np.sin(q[k]) * t[18:27]).reshape(3, 3)
        np.testing.assert_allclose(rot, data.liMi[i].rotation, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(chain.armature, model.armature)
    np.testing.assert_array_equal(chain.gravity, model.gravity.linear)
    with pytest.raises(ValueError):
        chain.table[0, 0] = 1.0  # read-only snapshot


def _random_inertia(rng: np.random.Generator) -> pin.Inertia:
    moments = np.diag(rng.uniform(0.02, 0.2, 3))  # principal moments
    rot = pin.exp3(rng.normal(size=3))
    return pin.Inertia(rng.uniform(0.5, 3.0), rng.normal(0.0, 0.1, 3), rot @ moments @ rot.T)


def test_unaligned_axes_and_rotated_placements_match_pinocchio() -> None:
    """RevoluteUnaligned joints and arbitrary placements (not only the registry's)."""
    rng = np.random.default_rng(21)
    model = pin.Model()
    parent = 0
    tilted = rng.normal(size=3)
    kinds = [
        pin.JointModelRX(),
        pin.JointModelRevoluteUnaligned(tilted / np.linalg.norm(tilted)),
        pin.JointModelRY(),
        pin.JointModelRevoluteUnaligned(0.6, 0.0, 0.8),
        pin.JointModelRZ(),
    ]
    for k, joint in enumerate(kinds):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(0.0, 0.3, 3))
        parent = model.addJoint(parent, joint, placement, f"j{k}")
        model.appendBodyToJoint(parent, _random_inertia(rng), pin.SE3.Identity())
    model.armature[:] = rng.uniform(0.0, 0.2, model.nv)
    model.lowerPositionLimit[:] = -np.pi
    model.upperPositionLimit[:] = np.pi
    data = model.createData()
    chain = chain_arrays(model)
    assert abs(np.linalg.norm(chain.axis[1]) - 1.0) < 1e-15
    for q, v, u in _states(model, rng):
        tau = rnea_kernel(chain.table, chain.gravity, q, v, u)
        assert _rel_err(tau, pin.rnea(model, data, q, v, u)) < REL_TOL
        ddq = aba_kernel(chain.table, chain.gravity, q, v, u)
        assert _rel_err(ddq, pin.aba(model, data, q, v, u)) < REL_TOL


def _chain_model(*joints: pin.JointModel, parents: tuple[int, ...] | None = None) -> pin.Model:
    model = pin.Model()
    for k, joint in enumerate(joints):
        parent = k if parents is None else parents[k]
        jid = model.addJoint(parent, joint, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])), f"j{k}")
        model.appendBodyToJoint(jid, pin.Inertia.FromBox(1.0, 0.1, 0.1, 0.3), pin.SE3.Identity())
    return model


@pytest.mark.parametrize(
    ("model", "match"),
    [
        (pin.Model(), "no joints besides the universe"),
        (_chain_model(pin.JointModelFreeFlyer(), pin.JointModelRZ()), "'j0'.* JointModelFreeFlyer"),
        (_chain_model(pin.JointModelRZ(), pin.JointModelPZ()), "joint 2 .'j1'. is a JointModelPZ"),
        (_chain_model(pin.JointModelRZ(), pin.JointModelRUBZ()), "JointModelRUBZ"),
        (
            _chain_model(
                pin.JointModelRZ(), pin.JointModelRY(), pin.JointModelRX(), parents=(0, 1, 1)
            ),
            r"joint 3 \('j2'\) has parent joint 1, expected 2: only serial chains",
        ),
        (
            _chain_model(
                pin.JointModelRZ(), pin.JointModelRevoluteUnaligned(np.array([0.0, 0.0, 2.0]))
            ),
            "is not a unit vector",
        ),
    ],
    ids=["empty", "free-flyer", "prismatic", "unbounded", "branching", "non-unit-axis"],
)
def test_unsupported_models_are_refused(model: pin.Model, match: str) -> None:
    """Anything but a serial chain of revolute joints raises ValueError saying what."""
    with pytest.raises(ValueError, match=match):
        chain_arrays(model)


def test_angular_gravity_is_refused() -> None:
    """A gravity with an angular part is not a gravity the kernels model."""
    model = _chain_model(pin.JointModelRZ())
    model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.array([0.0, 0.1, 0.0]))
    with pytest.raises(ValueError, match="angular part"):
        chain_arrays(model)


# -- the fused plant loop ------------------------------------------------------------


def _pair(**kw: object) -> tuple[Plant, Plant]:
    cfg = PlantConfig(noise_q=0.0, noise_dq=0.0, **kw)  # type: ignore[arg-type]
    fused, slow = Plant(cfg), Plant(cfg, fused=False)
    assert fused.fused and not slow.fused
    return fused, slow


def _assert_same_state(a: Plant, b: Plant, tol: float) -> float:
    assert a.tick == b.tick
    dev = 0.0
    for x, y in ((a.q, b.q), (a.dq, b.dq), (a.tau, b.tau)):
        dev = max(dev, float(np.abs(x - y).max()))
    ca, cb = a.controller_state(), b.controller_state()
    assert ca.ramp_end_tick == cb.ramp_end_tick
    for x, y in ((ca.q_ref, cb.q_ref), (ca.dq_ref, cb.dq_ref), (ca.q_goal, cb.q_goal)):
        np.testing.assert_array_equal(x, y)
    dev = max(dev, float(np.abs(ca.w - cb.w).max()))
    assert dev < tol
    return dev


@pytest.mark.parametrize("arm", available_arms())
@pytest.mark.parametrize("gravity", [True, False])
def test_fused_loop_matches_the_pinocchio_loop(arm: str, gravity: bool) -> None:
    """Same config, same setpoints: fused kernel and Pinocchio loop agree over 3000 ticks.

    The steps are moderate on purpose: under long torque saturation the closed loop
    itself amplifies round-off (a 1e-15 nudge of the Pinocchio loop alone grows to
    ~1e-8), which would test the arm's sensitivity, not the kernels.
    """
    fused, slow = _pair(arm=arm, gravity=gravity)
    home = fused.arm.home
    goals = [home + 0.08, home - 0.04, home + np.linspace(-0.06, 0.06, home.size)]
    peak_dq = 0.0
    for goal in goals:
        assert fused.apply_setpoint(goal) == slow.apply_setpoint(goal)
        for _ in range(10):
            assert fused.run(100) is slow.run(100) is False
            _assert_same_state(fused, slow, 1e-9)
            peak_dq = max(peak_dq, float(np.abs(fused.dq).max()))
    assert fused.tick == 3000
    # It moved and settled: a bug that froze both would not pass.
    assert peak_dq > 0.5
    assert np.abs(fused.q - goals[-1]).max() < 1e-3


def test_stop_when_stable_stops_on_the_same_tick() -> None:
    """With stop_when_stable both paths stop on the same (first stable) tick."""
    fused, slow = _pair()
    goal = fused.arm.home + 0.05
    fused.apply_setpoint(goal)
    slow.apply_setpoint(goal)
    assert fused.run(3000, stop_when_stable=True) is True
    assert slow.run(3000, stop_when_stable=True) is True
    assert 50 < fused.tick < 3000
    _assert_same_state(fused, slow, 1e-9)
    # Already stable: the next tick is stable again, both stop after one tick.
    assert fused.run(100, stop_when_stable=True) and slow.run(100, stop_when_stable=True)
    assert fused.tick == slow.tick


def test_run_ticks_kernel_reports_ticks_and_stability() -> None:
    """(n, False) when it runs through, (k < n, True) when it stops on a stable tick."""
    plant = Plant(PlantConfig(noise_q=0.0, noise_dq=0.0))
    plant.apply_setpoint(plant.arm.home + 0.05)
    plant.run(plant.config.period_ticks)  # through the ramp; the arm still lags
    ctrl = plant.controller_state()
    assert ctrl.ramp_end_tick <= plant.tick
    # The kernel's own arrays, built from the plant's public state.
    nom, tru = chain_arrays(plant.nominal.model), chain_arrays(plant.true.model)
    p = controller_params(plant.config, plant.arm, plant.nominal, plant.true)
    x = np.zeros((ctl.N_X, plant.arm.nq))
    x[ctl.XQ], x[ctl.XV], x[ctl.XW], x[ctl.XGOAL] = plant.q, plant.dq, ctrl.w, ctrl.q_goal
    ctl.set_reference_kernel(x, p, np.array(ctrl.q_ref), np.array(ctrl.dq_ref))

    def run(n: int, stop: bool) -> tuple[int, bool]:
        return run_ticks_kernel(
            nom.table, nom.gravity, tru.table, tru.gravity, x, p, plant.dt, n, stop
        )

    assert run(0, True) == (0, False)
    assert run(5, False) == (5, False)
    done, stable = run(5000, True)
    assert stable and 10 < done < 5000
    assert np.abs(x[ctl.XQ] - x[ctl.XGOAL]).max() <= plant.config.tol_q
    assert run(10, True) == (1, True)


def test_plant_falls_back_to_pinocchio_when_the_model_is_unsupported(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """If the chain extraction refuses a model, the plant runs the Pinocchio loop."""

    def refuse(model: pin.Model) -> None:
        raise ValueError("unsupported for this test")

    ref = Plant(PlantConfig(noise_q=0.0, noise_dq=0.0), fused=False)
    monkeypatch.setattr(plant_module, "chain_arrays", refuse)
    plant = Plant(PlantConfig(noise_q=0.0, noise_dq=0.0))
    assert not plant.fused
    for p in (plant, ref):
        p.apply_setpoint(p.arm.home + 0.03)
        p.run(300)
    np.testing.assert_array_equal(plant.q, ref.q)
    np.testing.assert_array_equal(plant.dq, ref.dq)

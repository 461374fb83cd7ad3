"""The simulated arm and its timestamped executor."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mmteleop.errors import ConfigError
from mmteleop.messages import RejectReason
from mmteleop.robot_model.dynamics import Mismatch, true_dynamics
from mmteleop.robot_model.executor import ExecKind, Executor
from mmteleop.robot_model.model import ArmModel
from mmteleop.robot_model.plant import Plant, PlantConfig


def quiet_config(**kw: object) -> PlantConfig:
    """A plant without sensor noise (mismatch stays at its default unless given)."""
    return PlantConfig(noise_q=0.0, noise_dq=0.0, **kw)  # type: ignore[arg-type]


def make(**kw: object) -> tuple[Plant, Executor]:
    plant = Plant(quiet_config(**kw))
    return plant, Executor(plant)


def test_step_setpoint_is_tracked_and_stamped_stable() -> None:
    """A small step is reached, and t'_E is stamped once the arm is within tolerance."""
    plant, ex = make()
    goal = plant.arm.home + 0.05
    res = ex.submit("s", "c1", [(0.2, goal)], now=0.0)
    assert res.accepted == (0,)
    events = ex.advance_to(3.0)
    kinds = [e.kind for e in events]
    assert kinds == [ExecKind.EXECUTED, ExecKind.STABLE]
    t_exec, t_stable = events[0].t, events[1].t
    assert t_exec == pytest.approx(0.2)
    assert 0.25 < t_stable < 1.5
    assert np.abs(plant.q - goal).max() < plant.config.tol_q


def test_setpoint_executes_at_t_e_within_one_plant_step() -> None:
    """t_E lies in [t_e, t_e + dt) for an off-grid t_e."""
    plant, ex = make()
    t_e = 0.1234567
    ex.submit("s", "c1", [(t_e, plant.arm.home + 0.01)], now=0.0)
    (executed,) = [e for e in ex.advance_to(0.5) if e.kind is ExecKind.EXECUTED]
    assert t_e <= executed.t < t_e + plant.dt


def test_setpoints_execute_in_t_e_order_whatever_the_arrival_order() -> None:
    """A later-arriving sequence with earlier t_e runs first."""
    plant, ex = make()
    home = plant.arm.home
    ex.submit("late-plan", "c1", [(0.40, home + 0.02)], now=0.0)
    ex.submit("early-plan", "c1", [(0.20, home + 0.01)], now=0.05)
    executed = [e for e in ex.advance_to(1.0) if e.kind is ExecKind.EXECUTED]
    assert [e.seq_id for e in executed] == ["early-plan", "late-plan"]


def test_arm_holds_last_setpoint_when_commands_stop() -> None:
    """After the last setpoint the arm stays on it."""
    plant, ex = make()
    goal = plant.arm.home + 0.03
    ex.submit("s", "c1", [(0.1, plant.arm.home + 0.015), (0.15, goal)], now=0.0)
    assert ex.queued == len(ex.pending) == 2
    ex.advance_to(6.0)
    assert not ex.pending and ex.queued == 0
    np.testing.assert_array_equal(ex.goal, goal)
    assert np.abs(plant.q - goal).max() < 3e-4
    assert np.abs(plant.dq).max() < 1e-3


def _unchanged(plant: Plant, ex: Executor, before_goal: np.ndarray) -> None:
    assert not ex.pending
    np.testing.assert_array_equal(ex.goal, before_goal)


def test_late_command_is_rejected_with_how_late() -> None:
    """A setpoint arriving after its t_e is refused with the lateness; the rest runs."""
    plant, ex = make()
    home = plant.arm.home
    res = ex.submit("s", "c1", [(0.9, home), (1.05, home + 0.01)], now=1.0)
    assert res.accepted == (1,)
    (rej,) = res.rejected
    assert rej.reason is RejectReason.LATE
    assert rej.index == 0
    assert rej.late_by_s == pytest.approx(0.1)
    assert "0.100000 s after its t_e" in rej.detail


@pytest.mark.parametrize(
    ("q_bad", "reason", "match"),
    [
        ([np.nan] * 7, RejectReason.NON_FINITE, "non-finite"),
        ([0.0] * 6, RejectReason.WRONG_LENGTH, r"expected 7 joint values, got shape \(6,\)"),
        ([0.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0], RejectReason.OUT_OF_LIMITS, "panda_joint4 = 0.5"),
    ],
)
def test_bad_setpoints_are_rejected_and_arm_unaffected(
    q_bad: list[float], reason: RejectReason, match: str
) -> None:
    """NaN, wrong length and out-of-limit targets reject the whole sequence."""
    plant, ex = make()
    goal = ex.goal.copy()
    good = plant.arm.home
    res = ex.submit("s", "c1", [(0.1, good), (0.15, q_bad)], now=0.0)
    assert res.accepted == ()
    (rej,) = res.rejected
    assert rej.reason is reason
    assert rej.index == 1
    assert re.search(match, rej.detail)
    _unchanged(plant, ex, goal)


def test_too_fast_step_is_rejected() -> None:
    """A step implying more than the velocity limit over one period is refused."""
    plant, ex = make()
    home = plant.arm.home
    jump = home.copy()
    jump[0] += 0.2  # 0.2 rad in 50 ms = 4 rad/s > 2.175 rad/s
    res = ex.submit("s", "c1", [(0.1, home), (0.15, jump)], now=0.0)
    (rej,) = res.rejected
    assert rej.reason is RejectReason.TOO_FAST
    assert "panda_joint1 would move at 4.0000 rad/s, limit 2.1750 rad/s" in rej.detail
    _unchanged(plant, ex, home)


def test_first_setpoint_is_checked_against_the_current_hold() -> None:
    """A sequence starting far from the held goal, too soon to get there, is refused."""
    plant, ex = make()
    far = plant.arm.home.copy()
    far[1] += 0.3
    res = ex.submit("s", "c1", [(0.1, far)], now=0.0)  # 0.3 rad in 0.1 s = 3 rad/s
    assert res.rejected[0].reason is RejectReason.TOO_FAST
    assert "panda_joint2 would move at 3.0000 rad/s" in res.rejected[0].detail


def test_a_later_far_start_is_accepted_and_executed_within_velocity_limits() -> None:
    """The same jump with enough time before it is accepted; the ramp keeps under vmax."""
    plant, ex = make()
    far = plant.arm.home.copy()
    far[1] += 0.3
    res = ex.submit("s", "c1", [(0.5, far)], now=0.0)  # 0.3 rad over 0.5 s: 0.6 rad/s
    assert res.accepted == (0,) and not res.rejected
    peak = 0.0
    for t in np.arange(0.5, 1.5, 0.002):
        ex.advance_to(float(t))
        peak = max(peak, float(np.abs(plant.controller_state().dq_ref).max()))
    assert peak <= plant.arm.limits.velocity[1] + 1e-9
    assert np.abs(plant.q - far).max() < 2e-3


def test_non_increasing_t_e_is_malformed() -> None:
    """Setpoints of one sequence must have strictly increasing t_e."""
    plant, ex = make()
    home = plant.arm.home
    res = ex.submit("s", "c1", [(0.2, home), (0.2, home)], now=0.0)
    assert res.rejected[0].reason is RejectReason.MALFORMED


def test_duplicates_are_ignored() -> None:
    """The same sequence delivered twice executes once."""
    plant, ex = make()
    items = [(0.1, plant.arm.home + 0.01)]
    ex.submit("s", "c1", items, now=0.0)
    second = ex.submit("s", "c1", items, now=0.01)
    assert second.duplicates == 1 and second.accepted == ()
    executed = [e for e in ex.advance_to(0.5) if e.kind is ExecKind.EXECUTED]
    assert len(executed) == 1


def test_superseded_setpoints_are_stamped() -> None:
    """A setpoint replaced before it settled is marked superseded."""
    plant, ex = make()
    home = plant.arm.home
    ex.submit("s", "c1", [(0.1, home + 0.01), (0.15, home + 0.02)], now=0.0)
    kinds = [(e.index, e.kind) for e in ex.advance_to(2.0)]
    assert (0, ExecKind.SUPERSEDED) in kinds
    assert kinds[-1] == (1, ExecKind.STABLE)


def test_hold_drops_queued_setpoints() -> None:
    """hold() (e-stop) drops the queue with a reason and keeps the arm still."""
    plant, ex = make()
    ex.submit("s", "c1", [(1.0, plant.arm.home + 0.01)], now=0.0)
    dropped = ex.hold(now=0.5)
    assert [d.reason for d in dropped] == [RejectReason.ESTOPPED]
    ex.advance_to(2.0)
    assert np.abs(plant.q - plant.arm.home).max() < 1e-3


def test_effort_is_saturated_at_urdf_limits(panda: ArmModel) -> None:
    """A violent move never commands more than the effort limits."""
    plant = Plant(quiet_config())
    goal = panda.home.copy()
    goal[1] += 1.0
    plant.apply_setpoint(goal)
    peak = np.zeros(panda.nq)
    for _ in range(100):
        plant.run(5)
        peak = np.maximum(peak, np.abs(plant.tau))
    assert np.all(peak <= panda.limits.effort + 1e-9)
    assert np.any(peak >= panda.limits.effort - 1e-9)  # it did saturate


def test_joint_limits_are_enforced(panda: ArmModel) -> None:
    """Driven into a joint limit, the joint stops at it."""
    plant = Plant(quiet_config())
    q0 = panda.home.copy()
    q0[3] = panda.limits.upper[3] - 0.01
    plant.reset_state(q0, np.zeros(panda.nq))
    dq = np.zeros(panda.nq)
    dq[3] = 2.0  # towards the limit
    plant.reset_state(q0, dq)
    plant.run(200)
    assert plant.q[3] <= panda.limits.upper[3]


def test_measurement_noise_has_the_configured_spread() -> None:
    """Measured q differs from the truth by noise of the configured std."""
    plant = Plant(PlantConfig(noise_q=1e-4, noise_dq=0.0))
    errs = np.array([plant.measure().q - plant.q for _ in range(2000)])
    assert errs.std() == pytest.approx(1e-4, rel=0.05)


def test_same_seed_gives_identical_runs() -> None:
    """Two plants with the same seed produce bit-identical measurements."""
    runs = []
    for _ in range(2):
        plant = Plant(PlantConfig(seed=7))
        ex = Executor(plant)
        ex.submit("s", "c1", [(0.1, plant.arm.home + 0.02)], now=0.0)
        ex.advance_to(0.5)
        runs.append(plant.measure().q)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_seed_changes_the_true_parameters(panda: ArmModel) -> None:
    """Different seeds draw different true inertias; zero mismatch keeps the nominal ones."""
    a = true_dynamics(panda, Mismatch(), seed=1)
    b = true_dynamics(panda, Mismatch(), seed=2)
    assert a.model.inertias[2].mass != b.model.inertias[2].mass
    same = true_dynamics(panda, Mismatch.none(), seed=1)
    assert same.model.inertias[2].mass == panda.model.inertias[2].mass
    np.testing.assert_array_equal(same.viscous, panda.viscous)


def test_gravity_off_zeroes_gravity() -> None:
    """A space arm (gravity off) needs no holding torque."""
    plant = Plant(quiet_config(gravity=False))
    plant.run(100)
    assert np.abs(plant.tau).max() < 1e-9


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"dt": 0.5}, "plant dt"),
        ({"period_s": 0.0505}, "multiple of dt"),
        ({"tol_q": 0.0}, "tolerances"),
    ],
)
def test_bad_plant_config_is_refused(kw: dict[str, float], match: str) -> None:
    """Invalid plant settings raise a ConfigError naming the setting."""
    with pytest.raises(ConfigError, match=match):
        PlantConfig(**kw)  # type: ignore[arg-type]


def test_bad_mismatch_is_refused() -> None:
    """A mismatch spread outside [0, 1) is refused."""
    with pytest.raises(ConfigError, match=r"mismatch.mass must be in \[0, 1\)"):
        Mismatch(mass=1.5)


@settings(max_examples=300, deadline=None)
@given(
    r=hnp.arrays(np.float64, 7, elements=st.floats(-3.0, 3.0)),
    goal=hnp.arrays(np.float64, 7, elements=st.floats(-3.0, 3.0)),
    vmax=hnp.arrays(np.float64, 7, elements=st.floats(0.1, 3.0)),
)
def test_ramp_ticks_is_numpys_formula(r: np.ndarray, goal: np.ndarray, vmax: np.ndarray) -> None:
    """The ramp length from Python floats equals numpy's per-joint max exactly (the
    plant's ramps, and so every run, must not change with how it is computed)."""
    from mmteleop.robot_model.controller import ramp_ticks

    dt, period = 1e-3, 50
    want = max(period, math.ceil(float((np.abs(goal - r) / vmax).max()) / dt - 1e-9))
    assert ramp_ticks(r, goal, vmax, period, dt) == want

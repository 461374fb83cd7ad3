"""Accelerated prediction of the arm (fast event-to-event and 1 kHz reference)."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.errors import ConfigError
from mmteleop.robot_model.dynamics import Mismatch
from mmteleop.robot_model.error_bound import schedule_error_bound
from mmteleop.robot_model.executor import Executor
from mmteleop.robot_model.plant import Plant, PlantConfig
from mmteleop.robot_model.predictor import FastPredictor
from mmteleop.robot_model.reference import ReferencePredictor

PERIOD = 0.05


def sweep(
    home: np.ndarray, t0: float, duration: float, period: float = 8.0
) -> list[tuple[float, np.ndarray]]:
    """A smooth multi-joint sinusoid on the 50 ms grid, starting at home."""
    t = t0 + PERIOD * np.arange(1, round(duration / PERIOD) + 1)
    amp = np.array([0.4, 0.3, 0.3, 0.3, 0.5, 0.4, 0.5])
    ramp = np.minimum(1.0, (t - t0) / 2.0)[:, None]
    q = home + amp * np.sin(2 * np.pi * (t - t0)[:, None] / period) * ramp
    return list(zip(t.tolist(), q, strict=True))


def run_plant(
    cfg: PlantConfig, items: list[tuple[float, np.ndarray]], times: np.ndarray
) -> np.ndarray:
    plant = Plant(cfg)
    ex = Executor(plant)
    res = ex.submit("s", "c1", items, now=0.0)
    assert not res.rejected
    out = []
    for t in times:
        ex.advance_to(float(t))
        out.append(plant.q.copy())
    return np.array(out)


def anchored(cfg: PlantConfig, items: list[tuple[float, np.ndarray]]) -> FastPredictor:
    fp = FastPredictor(cfg)
    fp.update(Plant(cfg).measure())
    for i, (t_e, q) in enumerate(items):
        fp.add_setpoint(("s", i), t_e, q)
    return fp


@pytest.fixture(scope="module")
def exact_cfg() -> PlantConfig:
    return PlantConfig(mismatch=Mismatch.none(), noise_q=0.0, noise_dq=0.0)


def test_fast_predictor_matches_unperturbed_plant_over_20_s(exact_cfg: PlantConfig) -> None:
    """With zero mismatch and noise the fast prediction equals the plant to 1e-9 rad."""
    items = sweep(np.array(Plant(exact_cfg).q), 0.2, 20.0)
    times = np.arange(0.0, 20.3, 0.05)
    truth = run_plant(exact_cfg, items, times)
    pred = anchored(exact_cfg, items).predict(times)
    assert pred.linear
    assert np.abs(pred.q - truth).max() < 1e-9


def test_reference_predictor_is_the_nominal_plant(exact_cfg: PlantConfig) -> None:
    """The 1 kHz reference rollout equals the unperturbed plant."""
    plant = Plant(exact_cfg)
    items = sweep(np.array(plant.q), 0.2, 5.0)
    times = np.arange(0.0, 5.3, 0.1)
    truth = run_plant(exact_cfg, items, times)
    pred = ReferencePredictor(exact_cfg).predict(plant.measure(), items, times)
    assert np.abs(pred.q - truth).max() < 1e-12


def test_error_under_default_mismatch_is_bounded_and_reported(record_property: object) -> None:
    """With the default mismatch the open-loop 20 s prediction error of each joint stays
    inside the model-mismatch bound of this very schedule
    (:func:`~mmteleop.robot_model.error_bound.schedule_error_bound`: the closed loop's
    peak-to-peak gain times the largest disturbance the nominal/true model gap causes
    along the sweep), and is not zero (the mismatch is there)."""
    cfg = PlantConfig(noise_q=0.0, noise_dq=0.0)
    home = np.array(Plant(cfg).q)
    items = sweep(home, 0.2, 20.0)
    times = np.arange(0.0, 20.3, 0.05)
    truth = run_plant(cfg, items, times)
    pred = anchored(cfg, items).predict(times)
    err = np.abs(pred.q - truth).max(axis=0)  # per joint [rad]
    bound = schedule_error_bound(cfg, home, np.array([q for _, q in items]))
    err_mdeg = np.degrees(np.abs(pred.q - truth)) * 1e3
    record_property("max_error_mdeg", float(err_mdeg.max()))  # type: ignore[operator]
    record_property("mean_error_mdeg", float(err_mdeg.mean()))  # type: ignore[operator]
    record_property("bound_mdeg", np.degrees(bound * 1e3).round(1).tolist())  # type: ignore[operator]
    assert (err > 0.0).all()
    assert (err <= bound).all(), (
        f"error {np.degrees(err) * 1e3} mdeg > bound {np.degrees(bound) * 1e3} mdeg"
    )


def test_schedule_bound_is_zero_without_mismatch_and_refuses_bad_schedules(
    exact_cfg: PlantConfig,
) -> None:
    """No model gap, no disturbance: the bound is 0. A schedule of the wrong shape, or
    one whose ramps the controller would stretch (outside the bound's model), is refused."""
    home = np.array(Plant(exact_cfg).q)
    goals = np.array([q for _, q in sweep(home, 0.2, 1.0)])
    assert np.abs(schedule_error_bound(exact_cfg, home, goals, hold_s=0.1)).max() < 1e-12
    with pytest.raises(ConfigError, match=r"goals must be \(n, 7\), got shape \(7,\)"):
        schedule_error_bound(exact_cfg, home, home)
    with pytest.raises(ConfigError, match="exceeds the velocity limit"):
        schedule_error_bound(exact_cfg, home, np.array([home + 1.0]))


def test_consistent_measurement_updates_without_rebuild(exact_cfg: PlantConfig) -> None:
    """A measurement whose controller state matches the schedule costs no rebuild and
    gives the same prediction as a fresh predictor anchored on it."""
    cfg = PlantConfig(noise_q=1e-4, noise_dq=1e-3, mismatch=Mismatch())
    plant = Plant(cfg)
    ex = Executor(plant)
    items = sweep(np.array(plant.q), 0.2, 20.0)
    ex.submit("s", "c1", items, now=0.0)
    fp = anchored(cfg, items)
    rebuilds = fp.rebuilds
    for t in np.arange(0.05, 8.0, 0.05):
        ex.advance_to(float(t))
        fp.update(plant.measure())
        fp.state_at(float(t))  # anchor on each one (updates are lazy)
    assert fp.rebuilds == rebuilds
    fresh = FastPredictor(cfg)
    fresh.update(fp.last_measurement)  # type: ignore[arg-type]
    for i, (t_e, q) in enumerate(items):
        fresh.add_setpoint(("s", i), t_e, q)
    times = np.arange(8.0, 20.0, 0.05)
    np.testing.assert_allclose(fp.predict(times).q, fresh.predict(times).q, atol=1e-9)


def test_unknown_command_triggers_rebuild_from_measurement(exact_cfg: PlantConfig) -> None:
    """A command the console did not know shows in the measured reference; the
    predictor re-anchors on it and then matches the plant again."""
    plant = Plant(exact_cfg)
    ex = Executor(plant)
    home = np.array(plant.q)
    ex.submit("other", "c2", [(0.5, home + 0.02)], now=0.0)
    fp = FastPredictor(exact_cfg)
    fp.update(plant.measure())
    ex.advance_to(1.0)
    before = fp.rebuilds
    fp.update(plant.measure())
    assert fp.rebuilds == before + 1
    ex.advance_to(2.0)
    q_pred, _ = fp.state_at(2.0)
    assert np.abs(q_pred - plant.q).max() < 1e-9


def test_insertion_order_does_not_matter(exact_cfg: PlantConfig) -> None:
    """Setpoints learned out of order give the same prediction as in order."""
    items = sweep(np.array(Plant(exact_cfg).q), 0.2, 4.0)
    a = anchored(exact_cfg, items)
    b = FastPredictor(exact_cfg)
    b.update(Plant(exact_cfg).measure())
    b.predict(np.array([1.0]))  # build part of the base first
    for i in reversed(range(len(items))):
        b.add_setpoint(("s", i), *items[i])
    times = np.arange(0.0, 4.5, 0.05)
    np.testing.assert_allclose(a.predict(times).q, b.predict(times).q, atol=1e-12)


def test_removed_setpoint_is_forgotten(exact_cfg: PlantConfig) -> None:
    """Removing a setpoint restores the prediction without it."""
    home = np.array(Plant(exact_cfg).q)
    fp = anchored(exact_cfg, [(0.3, home + 0.01)])
    fp.remove_setpoint(("s", 0))
    q, _ = fp.state_at(2.0)
    np.testing.assert_allclose(q, home, atol=1e-12)


def test_saturating_plan_falls_back_to_reference(exact_cfg: PlantConfig) -> None:
    """A plan that saturates the torque is predicted by the 1 kHz rollout, flagged."""
    cfg = PlantConfig(mismatch=Mismatch.none(), noise_q=0.0, noise_dq=0.0, gravity=False)
    plant = Plant(cfg)
    home = np.array(plant.q)
    far = home.copy()
    far[1] += 1.0  # ramp at the velocity limit: the reference slope jumps
    fp = FastPredictor(cfg)
    fp.update(plant.measure())
    fp.add_setpoint(("s", 0), 0.1, far)
    approx = fp.predict(np.array([0.5, 1.0]))
    assert not approx.linear and fp.fallbacks == 0
    pred = fp.predict(np.array([0.5, 1.0]), fallback=True)
    assert not pred.linear and fp.fallbacks == 1
    ex = Executor(plant)
    ex.submit_trusted("s", "c1", 0.1, far)
    ex.advance_to(1.0)
    np.testing.assert_allclose(pred.q[1], plant.q, atol=1e-12)


def test_predicting_before_the_last_measurement_is_refused(exact_cfg: PlantConfig) -> None:
    """The predictor only looks forward from its anchor."""
    plant = Plant(exact_cfg)
    plant.run(500)
    fp = FastPredictor(exact_cfg)
    fp.update(plant.measure())
    with pytest.raises(ConfigError, match="before the last measurement"):
        fp.state_at(0.1)


def test_predictor_needs_a_measurement(exact_cfg: PlantConfig) -> None:
    """Asking for a prediction before any measured state is a clear error."""
    with pytest.raises(ConfigError, match="no measured state yet"):
        FastPredictor(exact_cfg).state_at(0.0)


def test_updates_are_lazy_and_only_the_newest_counts() -> None:
    """Samples between two questions are anchored once, on the newest: the answer is
    the one of a predictor that anchored on every sample."""
    cfg = PlantConfig()
    plant = Plant(cfg)
    ex = Executor(plant)
    items = sweep(np.array(plant.q), 0.2, 10.0)
    ex.submit("s", "c1", items, now=0.0)
    res = ex.submit("x", "c2", [(3.025, items[59][1] + 0.002)], now=0.0)  # unknown to both
    assert not res.rejected
    lazy, eager = anchored(cfg, items), anchored(cfg, items)
    for t in np.arange(0.05, 6.0, 0.05):
        ex.advance_to(float(t))
        m = plant.measure()
        lazy.update(m)
        eager.update(m)
        eager.state_at(float(t))
        assert lazy.last_measurement is m
        if round(t / 0.05) % 20 == 0:
            ahead = float(t) + np.array([0.0, 1.0, 3.0])
            np.testing.assert_allclose(lazy.predict(ahead).q, eager.predict(ahead).q, atol=1e-9)
    assert eager.rebuilds >= 2  # the unknown command shows in the measurements
    assert lazy.rebuilds <= eager.rebuilds
    with pytest.raises(ConfigError, match="before the last measurement"):
        lazy.state_at(1.0)

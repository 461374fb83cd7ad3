"""The state set of one object: predictions, replaced by measurements at their stamps."""

from __future__ import annotations

from mmteleop.messages import PredictedTrajectory, StateSample
from mmteleop.server.stateset import StateSet


def measured(t: float, q0: float = 1.0, obj: str = "g1") -> StateSample:
    q = [q0, 0.0]
    return StateSample(object_id=obj, t_m=t, q=q, dq=q, q_ref=q, dq_ref=q, q_goal=q)


def predicted(ts: list[float], q0: float = 0.5, console: str = "c1") -> PredictedTrajectory:
    return PredictedTrajectory(
        console_id=console,
        object_id="g1",
        seq_id="s1",
        t=ts,
        q=[[q0, 0.0] for _ in ts],
        t_s=ts[0],
        t_E_stable_pred=ts[-1],
    )


def kinds(sigma: StateSet) -> list[tuple[float, bool, str]]:
    return [(e.t, e.measured, e.source) for e in sigma.entries()]


def test_a_measured_sample_replaces_the_prediction_at_its_stamp() -> None:
    sigma = StateSet("g1")
    sigma.add_predicted(predicted([1.0, 1.05, 1.1]))
    sigma.add_measured(measured(1.05))
    assert kinds(sigma) == [(1.0, False, "c1"), (1.05, True, "g1"), (1.1, False, "c1")]
    assert sigma.entries(1.05, 1.05)[0].q == (1.0, 0.0)
    assert sigma.replaced == 1 and len(sigma) == 3


def test_a_prediction_never_replaces_a_measurement() -> None:
    sigma = StateSet("g1")
    sigma.add_measured(measured(2.0))
    sigma.add_predicted(predicted([1.95, 2.0]))
    assert kinds(sigma) == [(1.95, False, "c1"), (2.0, True, "g1")]
    assert sigma.replaced == 0


def test_a_newer_prediction_replaces_an_older_one() -> None:
    """Two predictions of one stamp: the last one received holds it."""
    sigma = StateSet("g1")
    sigma.add_predicted(predicted([1.0], q0=0.1, console="c1"))
    sigma.add_predicted(predicted([1.0], q0=0.2, console="c2"))
    [entry] = sigma.entries()
    assert entry.source == "c2" and entry.q == (0.2, 0.0) and not entry.measured
    assert sigma.replaced == 0


def test_stamps_within_one_millisecond_tick_are_the_same_stamp() -> None:
    sigma = StateSet("g1")
    sigma.add_predicted(predicted([1.0]))
    sigma.add_measured(measured(1.0003))
    [entry] = sigma.entries()
    assert entry.measured and entry.t == 1.0003
    assert sigma.replaced == 1


def test_entries_are_in_time_order_within_a_closed_window() -> None:
    sigma = StateSet("g1")
    sigma.add_measured(measured(3.0))
    sigma.add_predicted(predicted([1.0, 2.0]))
    sigma.add_measured(measured(1.5))
    assert [e.t for e in sigma.entries()] == [1.0, 1.5, 2.0, 3.0]
    assert [e.t for e in sigma.entries(1.5, 2.0)] == [1.5, 2.0]
    assert [e.t for e in sigma.entries(t1=1.2)] == [1.0]
    assert [e.t for e in sigma.entries(t0=2.5)] == [3.0]


def test_latest_is_the_newest_measurement_whatever_the_arrival_order() -> None:
    """A sample that arrives late goes into the set but does not become the latest."""
    sigma = StateSet("g1")
    assert sigma.latest is None
    sigma.add_measured(measured(2.0, q0=2.0))
    sigma.add_measured(measured(1.0, q0=1.0))
    assert sigma.latest is not None and sigma.latest.t_m == 2.0
    assert [e.t for e in sigma.entries()] == [1.0, 2.0]


def test_only_the_recent_window_is_kept() -> None:
    """A measurement at ``t`` drops what is older than ``t - keep_s``."""
    sigma = StateSet("g1", keep_s=1.0)
    sigma.add_predicted(predicted([0.5, 1.0, 2.5]))
    for t in (0.0, 1.0, 2.0):
        sigma.add_measured(measured(t))
    assert [e.t for e in sigma.entries()] == [1.0, 2.0, 2.5]
    assert len(sigma) == 3

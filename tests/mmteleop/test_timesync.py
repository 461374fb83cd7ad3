"""Tests of party clocks and the NTP-style offset estimator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.timesync import OffsetEstimator, PartyClock, SyncExchange

TRUE_OFFSET_S = 3.7


def _exchange(
    local: PartyClock, remote: PartyClock, t_true_s: float, up_s: float, down_s: float
) -> SyncExchange:
    """One exchange started at true time t_true_s with the given one-way delays."""
    hold_s = 0.01  # remote processing time
    return SyncExchange(
        t1_s=local.local_time(t_true_s),
        t2_s=remote.local_time(t_true_s + up_s),
        t3_s=remote.local_time(t_true_s + up_s + hold_s),
        t4_s=local.local_time(t_true_s + up_s + hold_s + down_s),
    )


def test_party_clock_maps_true_to_local() -> None:
    """local = offset + true without drift."""
    assert PartyClock(offset_s=2.0).local_time(10.0) == 12.0


def test_party_clock_drift_scales_rate() -> None:
    """A +100 ppm clock gains 1 ms in 10 s."""
    assert PartyClock(drift_ppm=100.0).local_time(10.0) == pytest.approx(10.001, abs=1e-12)


def test_party_clock_round_trips() -> None:
    """true_time inverts local_time."""
    clock = PartyClock(offset_s=-1.5, drift_ppm=37.0)
    assert clock.true_time(clock.local_time(123.4)) == pytest.approx(123.4, abs=1e-9)


def test_party_clock_offset_to_other() -> None:
    """offset_to is the other clock minus this one."""
    assert PartyClock(1.0).offset_to(PartyClock(4.7), 0.0) == pytest.approx(3.7)


def test_party_clock_refuses_nonfinite_offset() -> None:
    """A non-finite offset is a ConfigError."""
    with pytest.raises(ConfigError, match="offset_s must be finite"):
        PartyClock(offset_s=float("inf"))


def test_party_clock_refuses_stopped_clock() -> None:
    """A drift of -1e6 ppm (a stopped clock) is refused."""
    with pytest.raises(ConfigError, match="drift_ppm must be > -1e6"):
        PartyClock(drift_ppm=-1e6)


def test_exchange_offset_and_round_trip() -> None:
    """Symmetric delays give the exact offset and the wire time."""
    ex = SyncExchange(t1_s=0.0, t2_s=13.7, t3_s=13.8, t4_s=20.1)
    assert ex.offset_s == pytest.approx(3.7)
    assert ex.round_trip_s == pytest.approx(20.0)


def test_exchange_refuses_reply_before_request() -> None:
    """t4 before t1 is a ProtocolError."""
    with pytest.raises(ProtocolError, match=r"t4_s=1\.0.*t1_s=2\.0"):
        SyncExchange(t1_s=2.0, t2_s=3.0, t3_s=3.0, t4_s=1.0)


def test_exchange_refuses_remote_reply_before_receive() -> None:
    """t3 before t2 is a ProtocolError."""
    with pytest.raises(ProtocolError, match=r"t3_s=2\.0.*t2_s=3\.0"):
        SyncExchange(t1_s=0.0, t2_s=3.0, t3_s=2.0, t4_s=5.0)


def test_exchange_refuses_negative_round_trip() -> None:
    """Remote processing longer than the local span is a ProtocolError."""
    with pytest.raises(ProtocolError, match=r"round-trip delay -1\.0 s is negative"):
        SyncExchange(t1_s=0.0, t2_s=0.0, t3_s=2.0, t4_s=1.0)


def test_estimator_without_exchanges_refuses() -> None:
    """No exchange, no estimate: perfect sync is never assumed."""
    est = OffsetEstimator()
    assert not est.ready
    with pytest.raises(ProtocolError, match="clock offset is unknown"):
        est.estimate()


def test_estimator_refuses_bad_window() -> None:
    """A window below 1 is a ConfigError."""
    with pytest.raises(ConfigError, match="window must be an integer >= 1, got 0"):
        OffsetEstimator(window=0)


def test_estimator_picks_minimum_round_trip() -> None:
    """The estimate comes from the exchange with the smallest round trip."""
    est = OffsetEstimator(window=4)
    est.add_stamps(0.0, 5.0, 5.0, 6.0)  # rtt 6, offset 2
    est.add_stamps(10.0, 14.0, 14.0, 11.0)  # rtt 1, offset 3.5
    est.add_stamps(20.0, 30.0, 30.0, 22.0)  # rtt 2, offset 9
    result = est.estimate()
    assert (result.offset_s, result.round_trip_s, result.error_bound_s) == (3.5, 1.0, 0.5)


def test_estimator_forgets_beyond_window() -> None:
    """An exchange older than the window no longer counts."""
    est = OffsetEstimator(window=2)
    est.add_stamps(0.0, 0.5, 0.5, 0.0)  # rtt 0, offset 0.5
    est.add_stamps(10.0, 12.0, 12.0, 12.0)  # rtt 2
    est.add_stamps(20.0, 22.0, 22.0, 23.0)  # rtt 3
    assert est.estimate().round_trip_s == 2.0
    assert est.total_exchanges == 3


def test_estimator_converts_between_clocks() -> None:
    """to_remote and to_local apply the estimated offset both ways."""
    est = OffsetEstimator()
    est.add_stamps(0.0, 4.7, 4.7, 2.0)  # offset 3.7, rtt 2
    assert est.to_remote(10.0) == pytest.approx(13.7)
    assert est.to_local(13.7) == pytest.approx(10.0)


def test_offset_under_asymmetric_jitter_converges() -> None:
    """With up jitter U(0, 2) s and down jitter U(0, 0.2) s, 50 exchanges give 3.7 +/- 0.1 s."""
    rng = np.random.default_rng(20210101)
    local = PartyClock(offset_s=0.0)
    remote = PartyClock(offset_s=TRUE_OFFSET_S)
    est = OffsetEstimator(window=50)
    for k in range(50):
        up_s = 0.5 + rng.uniform(0.0, 2.0)
        down_s = 0.5 + rng.uniform(0.0, 0.2)
        result = est.add(_exchange(local, remote, 10.0 * k, up_s, down_s))
    assert abs(result.offset_s - TRUE_OFFSET_S) < 0.1
    assert result.contains(TRUE_OFFSET_S)


def test_single_exchange_error_bound_contains_truth() -> None:
    """Even one very asymmetric exchange brackets the true offset."""
    local, remote = PartyClock(1.0), PartyClock(1.0 + TRUE_OFFSET_S)
    result = OffsetEstimator().add(_exchange(local, remote, 0.0, up_s=2.0, down_s=0.0))
    assert abs(result.offset_s - TRUE_OFFSET_S) > 0.9
    assert result.contains(TRUE_OFFSET_S)


@given(
    offset_s=st.floats(min_value=-1e4, max_value=1e4),
    up_s=st.floats(min_value=0.0, max_value=30.0),
    down_s=st.floats(min_value=0.0, max_value=30.0),
)
def test_error_bound_always_contains_true_offset(
    offset_s: float, up_s: float, down_s: float
) -> None:
    """For any non-negative one-way delays the bound rtt/2 contains the true offset."""
    local, remote = PartyClock(0.0), PartyClock(offset_s)
    ex = _exchange(local, remote, 100.0, up_s, down_s)
    result = OffsetEstimator().add(ex)
    assert result.low_s - 1e-9 <= offset_s <= result.high_s + 1e-9

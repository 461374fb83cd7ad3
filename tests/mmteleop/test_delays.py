"""Tests of delay maintenance: estimators, the delay matrix and the prober."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.delays import ConsoleRow, DelayKind, DelayMatrix
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.estimators import RunningMax, SlidingWindowMax, make_estimator, one_way_delay
from mmteleop.probes import DelayProber, ProbeResult
from mmteleop.timesync import OffsetEstimator

# A probe every second: 2 s delay with a 9 s spike at t = 3.
SPIKE_TRACE = [(float(t), 9.0 if t == 3 else 2.0) for t in range(11)]


def _matrix(**kwargs: object) -> DelayMatrix:
    return DelayMatrix(["c1", "c2", "c3"], ["g1"], "S", **kwargs)  # type: ignore[arg-type]


def test_one_way_delay_without_offset() -> None:
    """dt = t_recv - t_send when the clocks agree."""
    assert one_way_delay(10.0, 12.75) == 2.75


def test_one_way_delay_corrects_offset() -> None:
    """A receiver clock 3.5 s ahead is subtracted."""
    assert one_way_delay(10.0, 16.25, offset_s=3.5) == 2.75


def test_running_max_on_spike_trace() -> None:
    """The running max (Eq. 13) rises to the spike and never comes back."""
    est = RunningMax()
    assert [est.update(d, t) for t, d in SPIKE_TRACE] == [2.0] * 3 + [9.0] * 8


def test_sliding_window_max_on_spike_trace() -> None:
    """A 4 s window holds the spike while it is in the window, then recovers."""
    est = SlidingWindowMax(window_s=4.0)
    got = [est.update(d, t) for t, d in SPIKE_TRACE]
    assert got == [2.0, 2.0, 2.0, 9.0, 9.0, 9.0, 9.0, 9.0, 2.0, 2.0, 2.0]


def test_sliding_window_ages_out_without_new_samples() -> None:
    """Asking later without new samples drops the expired spike."""
    est = SlidingWindowMax(window_s=4.0)
    est.update(9.0, 0.0)
    est.update(2.0, 1.0)
    assert est.estimate(4.0) == 9.0
    assert est.estimate(4.5) == 2.0


def test_sliding_window_keeps_latest_when_silent() -> None:
    """With no sample in the window the latest sample is kept."""
    est = SlidingWindowMax(window_s=1.0)
    est.update(9.0, 0.0)
    est.update(3.0, 0.5)
    assert est.estimate(100.0) == 3.0


def test_sliding_window_refuses_time_going_back() -> None:
    """The sliding window refuses an estimate at an earlier time."""
    est = SlidingWindowMax(window_s=1.0)
    est.update(1.0, 5.0)
    with pytest.raises(ProtocolError, match=r"time went backwards: asked at 4\.0 s after 5\.0 s"):
        est.estimate(4.0)


def test_estimators_have_no_estimate_before_samples() -> None:
    """Without samples both policies report None."""
    assert RunningMax().estimate() is None
    assert SlidingWindowMax(1.0).estimate(0.0) is None


def test_running_max_initial_value() -> None:
    """RunningMax may start from a prior estimate."""
    est = RunningMax(initial_s=5.0)
    assert est.update(2.0, 0.0) == 5.0


def test_estimators_refuse_negative_sample() -> None:
    """A negative delay sample is a ProtocolError."""
    with pytest.raises(ProtocolError, match=r"delay sample -0\.5 s is negative"):
        RunningMax().update(-0.5, 0.0)


def test_window_must_be_positive() -> None:
    """A zero window is a ConfigError."""
    with pytest.raises(ConfigError, match=r"window_s must be a finite time > 0, got 0\.0"):
        SlidingWindowMax(0.0)


@given(
    st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 30.0)), min_size=1, max_size=60),
    st.floats(0.1, 10.0),
)
def test_sliding_window_equals_brute_force(
    steps: list[tuple[float, float]], window_s: float
) -> None:
    """The window max equals the max of samples in [now - window, now] (or the latest)."""
    est = SlidingWindowMax(window_s)
    t = 0.0
    seen: list[tuple[float, float]] = []
    for dt, delay in steps:
        t += dt
        seen.append((t, delay))
        got = est.update(delay, t)
        inside = [d for ts, d in seen if ts >= t - window_s]
        assert got == max(inside)


@given(st.lists(st.floats(0.0, 30.0), min_size=1, max_size=50), st.floats(0.1, 10.0))
def test_window_max_never_exceeds_running_max(delays: list[float], window_s: float) -> None:
    """The sliding-window max is never above the running max."""
    run, win = RunningMax(), SlidingWindowMax(window_s)
    for k, d in enumerate(delays):
        assert win.update(d, float(k)) <= run.update(d, float(k))


def test_make_estimator_by_name() -> None:
    """Policies are built by their scenario-file names."""
    assert isinstance(make_estimator("running_max")(), RunningMax)
    sw = make_estimator("sliding_window_max", window_s=30.0)()
    assert isinstance(sw, SlidingWindowMax) and sw.window_s == 30.0


def test_make_estimator_unknown_lists_choices() -> None:
    """An unknown policy name lists the valid ones."""
    with pytest.raises(
        ConfigError, match="unknown delay estimator 'ewma'; choose one of 'running_max'"
    ):
        make_estimator("ewma")


def test_make_estimator_window_needed() -> None:
    """The sliding window policy needs a window."""
    with pytest.raises(ConfigError, match="needs window_s"):
        make_estimator("sliding_window_max")


def test_matrix_classifies_pairs() -> None:
    """Pairs map to the matrices of Eqs. 4-9."""
    m = _matrix()
    assert [
        m.kind(*p) for p in [("c1", "c2"), ("c1", "g1"), ("g1", "c1"), ("c1", "S"), ("S", "c1")]
    ] == [
        DelayKind.CONSOLE_CONSOLE,
        DelayKind.UPLINK,
        DelayKind.DOWNLINK,
        DelayKind.CONSOLE_NODE,
        DelayKind.NODE_CONSOLE,
    ]


def test_matrix_fill_and_get() -> None:
    """observe fills a pair from its stamps and get returns the estimate."""
    m = _matrix()
    assert m.observe("c1", "g1", t_send_s=10.0, t_recv_s=12.75, now=13.0) == 2.75
    assert m.get("c1", "g1") == 2.75
    assert m.get("g1", "c1") is None


def test_matrix_running_max_by_default() -> None:
    """The default policy is the paper's running max."""
    m = _matrix()
    for t, d in SPIKE_TRACE:
        m.observe_delay("S", "c2", d, t)
    assert m.get("S", "c2") == 9.0


def test_matrix_with_sliding_window_recovers() -> None:
    """With a sliding-window policy the matrix recovers after the spike."""
    m = _matrix(estimator=make_estimator("sliding_window_max", window_s=4.0))
    for t, d in SPIKE_TRACE:
        m.observe_delay("S", "c2", d, t)
    assert m.get("S", "c2") == 2.0


def test_matrix_reports_mean_and_last() -> None:
    """stat gives the mean of recent samples, the latest sample and the count."""
    m = _matrix(mean_samples=4)
    for t, d in SPIKE_TRACE[:5]:  # 2, 2, 2, 9, 2
        m.observe_delay("c1", "c2", d, t)
    stat = m.stat("c1", "c2")
    assert stat is not None
    assert (stat.estimate_s, stat.mean_s, stat.last_s, stat.samples) == (9.0, 3.75, 2.0, 5)


def test_matrix_applies_clock_offset() -> None:
    """A known clock offset is subtracted from the stamps."""
    m = _matrix()
    m.observe("c1", "c2", t_send_s=0.0, t_recv_s=3.5, now=1.0, offset_s=3.0)
    assert m.get("c1", "c2") == 0.5


def test_matrix_clamps_small_negative_sample() -> None:
    """A slightly negative sample (offset error) is read as 0 and counted."""
    m = _matrix(negative_tolerance_s=0.05)
    m.observe("c1", "c2", t_send_s=1.0, t_recv_s=0.97, now=1.0)
    stat = m.stat("c1", "c2")
    assert stat is not None and (stat.estimate_s, stat.clamped) == (0.0, 1)


def test_matrix_refuses_large_negative_sample() -> None:
    """A clearly negative sample is refused and records nothing."""
    m = _matrix()
    with pytest.raises(
        ProtocolError, match=r"c1->c2 is -3\.0 s, below -0\.05 s: the clocks are not in sync"
    ):
        m.observe("c1", "c2", t_send_s=5.0, t_recv_s=2.0, now=5.0)
    assert m.get("c1", "c2") is None


def test_matrix_unknown_party_lists_known() -> None:
    """An unknown party is a ProtocolError listing the known ones."""
    with pytest.raises(ProtocolError, match="unknown party 'c9'; known parties: c1, c2, c3, g1, S"):
        _matrix().observe_delay("c9", "g1", 1.0, 0.0)


def test_matrix_refuses_object_to_object() -> None:
    """No delay is kept between two objects."""
    m = DelayMatrix(["c1"], ["g1", "g2"])
    with pytest.raises(ProtocolError, match="no delay is kept from object 'g1' to object 'g2'"):
        m.observe_delay("g1", "g2", 1.0, 0.0)


def test_matrix_refuses_time_going_back() -> None:
    """Samples must come in non-decreasing now."""
    m = _matrix()
    m.observe_delay("c1", "g1", 1.0, 5.0)
    with pytest.raises(ProtocolError, match=r"now=4\.0 s after 5\.0 s"):
        m.observe_delay("c1", "g1", 1.0, 4.0)


def test_matrix_require_unmeasured_pair() -> None:
    """require on an unmeasured pair names it and the measured ones."""
    m = _matrix()
    m.observe_delay("c1", "g1", 1.0, 0.0)
    with pytest.raises(ProtocolError, match="no delay measured yet for c2->g1; measured: c1->g1"):
        m.require("c2", "g1")


def test_matrix_refuses_duplicate_ids() -> None:
    """A party id used twice is a ConfigError."""
    with pytest.raises(ConfigError, match=r"unique across consoles, objects, node: \['c1'\]"):
        DelayMatrix(["c1", "c2"], ["c1"])


def test_matrix_exports_nested_dicts() -> None:
    """to_dict nests T_c, T_u and T_d by console, and T'_u, T'_d by console."""
    m = _matrix()
    m.observe_delay("c1", "c2", 3.0, 0.0)
    m.observe_delay("c1", "g1", 6.0, 0.0)
    m.observe_delay("g1", "c1", 11.0, 0.0)
    m.observe_delay("c1", "S", 0.5, 0.0)
    m.observe_delay("S", "c1", 0.25, 0.0)
    assert m.to_dict() == {
        "T_c": {"c1": {"c2": 3.0}},
        "T_u": {"c1": {"g1": 6.0}},
        "T_d": {"c1": {"g1": 11.0}},
        "T'_u": {"c1": 0.5},
        "T'_d": {"c1": 0.25},
        "node->object": {},
        "object->node": {},
    }


def test_matrix_export_unknown_statistic() -> None:
    """An unknown statistic lists the valid ones."""
    with pytest.raises(
        ConfigError, match=r"statistic='median'; choose one of \('estimate', 'mean', 'last'\)"
    ):
        _matrix().to_dict(statistic="median")


def test_console_row() -> None:
    """The console row is [T_c^i with 0 for itself, T_u^i, tau_i] (Eq. 14)."""
    m = _matrix()
    m.observe_delay("c2", "c1", 3.0, 0.0)
    m.observe_delay("c2", "g1", 6.0, 0.0)
    m.observe_delay("S", "c2", 0.4, 0.0)
    row = m.console_row("c2")
    assert row == ConsoleRow("c2", {"c1": 3.0, "c2": 0.0, "c3": None}, {"g1": 6.0}, 0.4)
    assert row.as_list() == [3.0, 0.0, None, 6.0, 0.4]


def test_console_row_of_object_is_refused() -> None:
    """Only consoles have a row."""
    with pytest.raises(ProtocolError, match="'g1' is not a console"):
        _matrix().console_row("g1")


def test_prober_first_round_at_start() -> None:
    """The first round goes to every peer at the start time."""
    prober = DelayProber("S", ["c1", "c2"], period_s=1.0, start_s=0.0)
    assert prober.poll(0.0) == [("c1", 0, 0.0), ("c2", 1, 0.0)]


def test_prober_waits_for_period() -> None:
    """No probes between rounds; the next round comes one period later."""
    prober = DelayProber("S", ["c1"], period_s=1.0)
    prober.poll(0.0)
    assert prober.poll(0.999) == []
    assert prober.poll(1.0) == [("c1", 1, 1.0)]
    assert prober.next_due_s == 2.0


def test_prober_late_poll_sends_one_round_and_keeps_grid() -> None:
    """A late poll sends one round stamped now and keeps the period grid."""
    prober = DelayProber("S", ["c1"], period_s=1.0)
    prober.poll(0.0)
    assert prober.poll(3.5) == [("c1", 1, 3.5)]
    assert prober.next_due_s == 4.0


def test_prober_matches_echo() -> None:
    """An echo gives forward and backward one-way delays."""
    prober = DelayProber("c1", ["g1"], period_s=1.0)
    (probe,) = prober.poll(10.0)
    result = prober.on_echo(
        "g1", probe.probe_id, t_remote_recv_s=12.75, now=19.0, t_remote_reply_s=13.0
    )
    assert result is not None
    assert (result.forward_s(), result.backward_s()) == (2.75, 6.0)
    assert prober.outstanding == 0


def test_prober_duplicate_echo_is_ignored() -> None:
    """A second echo of an answered probe returns None and is counted."""
    prober = DelayProber("S", ["c1"], period_s=1.0)
    (probe,) = prober.poll(0.0)
    prober.on_echo("c1", probe.probe_id, 1.0, now=2.0)
    assert prober.on_echo("c1", probe.probe_id, 1.0, now=2.1) is None
    assert prober.stale_echoes == 1


def test_prober_unknown_probe_id() -> None:
    """An echo for a probe never sent is a ProtocolError."""
    prober = DelayProber("S", ["c1"], period_s=1.0)
    prober.poll(0.0)
    with pytest.raises(ProtocolError, match=r"probe id 5, which was never sent \(ids sent: 0..0\)"):
        prober.on_echo("c1", 5, 1.0, now=2.0)


def test_prober_echo_from_wrong_peer() -> None:
    """An echo from a peer the probe was not sent to is refused and changes nothing."""
    prober = DelayProber("S", ["c1", "c2"], period_s=1.0)
    prober.poll(0.0)
    with pytest.raises(ProtocolError, match="came from 'c2', but it was sent to 'c1'"):
        prober.on_echo("c2", 0, 1.0, now=2.0)
    assert prober.outstanding == 2


def test_prober_times_out_lost_probes() -> None:
    """Probes unanswered past the timeout are dropped and counted."""
    prober = DelayProber("S", ["c1"], period_s=1.0, timeout_s=2.5)
    prober.poll(0.0)
    prober.poll(1.0)
    prober.poll(3.0)
    assert (prober.outstanding, prober.expired) == (2, 1)


def test_prober_refuses_self_as_peer() -> None:
    """A party cannot probe itself."""
    with pytest.raises(ConfigError, match="peers must be distinct ids other than 'S'"):
        DelayProber("S", ["S", "c1"], period_s=1.0)


def test_prober_refuses_zero_period() -> None:
    """The probing period must be positive."""
    with pytest.raises(ConfigError, match=r"period_s must be a finite time > 0, got 0\.0"):
        DelayProber("S", ["c1"], period_s=0.0)


def test_probe_result_feeds_matrix_both_ways() -> None:
    """observe_probe records the forward and the return leg."""
    m = _matrix()
    result = ProbeResult("c1", "g1", 0, 10.0, 12.75, 13.0, 19.0)
    m.observe_probe(result, now=19.0)
    assert (m.get("c1", "g1"), m.get("g1", "c1")) == (2.75, 6.0)


def test_probe_result_with_offset() -> None:
    """A known 3.7 s peer-clock offset corrects both legs; the exchange's bound contains it."""
    result = ProbeResult(
        "c1", "g1", 0, t_send_s=10.0, t_remote_recv_s=16.45, t_remote_reply_s=16.7, t_recv_s=19.0
    )
    est = OffsetEstimator()
    ex = result.exchange()
    assert ex is not None
    offset = est.add(ex).offset_s  # (6.45 - 2.3) / 2 = 2.075: biased by asymmetric delays
    assert result.forward_s(3.7) == pytest.approx(2.75)
    assert result.backward_s(3.7) == pytest.approx(6.0)
    assert abs(offset - 3.7) <= est.estimate().error_bound_s


# ------------------------------------------------------------ drift over the information age


def test_a_steady_link_does_not_drift() -> None:
    """A constant delay learned a round trip late changes by nothing."""
    m = _matrix()
    for t in range(1, 40):
        m.observe_delay("c1", "g1", 2.0, t + 4.0, sent_at=float(t))
    assert m.drift("c1", "g1") == 0.0
    assert m.freshest("c1", "g1") == 2.0


def test_a_ramping_link_drifts_by_its_slope_over_the_information_age() -> None:
    """Delay rising 0.1 s per second, a sample sent every second and learned 5.5 s
    later: at each send the freshest known sample is 6 s old, 0.6 s short."""
    m = _matrix()
    for t in range(1, 60):
        m.observe_delay("c1", "g1", 2.0 + 0.1 * t, t + 5.5, sent_at=float(t))
    assert m.drift("c1", "g1") == pytest.approx(0.6)
    assert m.freshest("c1", "g1") == pytest.approx(2.0 + 0.1 * 59)
    assert m.recent("c1", "g1") == pytest.approx(2.0 + 0.1 * 59)  # the largest lately


def test_recent_is_the_largest_delay_of_the_last_half_minute() -> None:
    """The bound starts from the largest delay sent within RECENT_S of the freshest."""
    from mmteleop.delay_drift import RECENT_S

    m = _matrix()
    m.observe_delay("c1", "g1", 9.0, 2.0, sent_at=1.0)
    m.observe_delay("c1", "g1", 3.0, 12.0, sent_at=11.0)
    assert m.recent("c1", "g1") == 9.0 and m.freshest("c1", "g1") == 3.0
    m.observe_delay("c1", "g1", 2.0, 13.0 + RECENT_S, sent_at=12.0 + RECENT_S)
    assert m.recent("c1", "g1") == 2.0


def test_samples_without_a_send_time_do_not_count_for_drift() -> None:
    """A delay reported without its send time (another party's row) tells nothing
    about what a sender was short by."""
    m = _matrix()
    for t in range(1, 20):
        m.observe_delay("c1", "g1", 2.0 + t, float(t))
    assert m.drift("c1", "g1") == 0.0 and m.freshest("c1", "g1") is None
    assert m.get("c1", "g1") == 21.0


def test_drift_forgets_changes_older_than_its_window() -> None:
    """A burst of change long ago no longer widens the bound."""
    from mmteleop.delay_drift import DRIFT_WINDOW_S

    m = _matrix()
    for t in range(1, 11):  # jumping by 3 s per sample
        m.observe_delay("c1", "g1", 1.0 + 3 * (t % 2), t + 0.5, sent_at=float(t))
    assert m.drift("c1", "g1") == pytest.approx(3.0)
    t_late = 12.0 + DRIFT_WINDOW_S
    for t in (t_late, t_late + 1.0):  # then steady
        m.observe_delay("c1", "g1", 1.0, t + 0.5, sent_at=t)
    assert m.drift("c1", "g1", t_late + 1.5) == 0.0


def test_prober_warms_up_faster_until_every_peer_answered() -> None:
    """Rounds come every period / 5 until each peer has answered warmup_answers probes."""
    pr = DelayProber("c1", ["c2", "g1"], 1.0, warmup_answers=2)
    assert pr.warming_up and len(pr.poll(0.0)) == 2 and pr.next_due_s == pytest.approx(0.2)
    for probe in pr.poll(0.2) + pr.poll(0.4):
        pr.on_echo(probe.dst, probe.probe_id, probe.t_send_s + 0.01, probe.t_send_s + 0.02)
    assert not pr.warming_up
    assert len(pr.poll(0.61)) == 2
    assert pr.next_due_s == pytest.approx(1.6)  # back to the normal period
    with pytest.raises(ConfigError, match="warmup_period_s"):
        DelayProber("c1", ["c2"], 1.0, warmup_answers=1, warmup_period_s=2.0)


def test_revision_moves_with_every_change_and_not_with_reads() -> None:
    """A reader may keep what it derived from the matrix while ``revision`` stands:
    a sample, a later time or a drift window moved on changes it; a read does not."""
    d = DelayMatrix(["c1"], ["g1"], estimator=lambda: SlidingWindowMax(1.0))
    r0 = d.revision
    d.observe_delay("c1", "g1", 0.5, now=1.0, sent_at=0.5)
    r1 = d.revision
    assert r1 != r0
    for read in (
        lambda: d.get("c1", "g1"),
        lambda: d.drift("c1", "g1"),
        lambda: d.recent("c1", "g1"),
        lambda: d.drift_samples("c1", "g1"),
        lambda: d.get("c1", "g1", now=1.0),  # the same time: nothing moves
    ):
        read()
        assert d.revision == r1
    d.get("c1", "g1", now=3.0)  # the window ages out: the estimate may change
    r2 = d.revision
    assert r2 != r1
    d.drift("c1", "g1", now=3.0)  # the drift window may have moved
    assert d.revision != r2

"""Tests of the emulated links."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.server.link import DelayDist, Link, LinkSpec, link_seed
from mmteleop.server.links import LinkTable, delay_trace, parse_link_key

UNIFORM = LinkSpec(base_s=6.0, fluct_s=2.0, dist=DelayDist.UNIFORM)
WALK = LinkSpec(base_s=6.0, fluct_s=2.0, dist=DelayDist.RANDOM_WALK, walk_step_s=0.2)


def _draws(table: LinkTable, src: str, dst: str, n: int = 200) -> list[list[float]]:
    return [table.transmit(src, dst, 0.05 * k) for k in range(n)]


def test_constant_link_delivers_after_base_delay() -> None:
    """dist='none' delivers exactly base_s after sending."""
    link = Link(LinkSpec(base_s=2.75))
    assert link.transmit(1.0) == [3.75]


def test_same_seed_same_draws() -> None:
    """Two tables with the same seed draw the same delivery times."""
    a = LinkTable({"c1->g1": UNIFORM}, seed=7)
    b = LinkTable({"c1->g1": UNIFORM}, seed=7)
    assert _draws(a, "c1", "g1") == _draws(b, "c1", "g1")


def test_other_seed_other_draws() -> None:
    """A different master seed changes the draws."""
    a = LinkTable({"c1->g1": UNIFORM}, seed=7)
    b = LinkTable({"c1->g1": UNIFORM}, seed=8)
    assert _draws(a, "c1", "g1") != _draws(b, "c1", "g1")


def test_directions_draw_independently() -> None:
    """c1->g1 and g1->c1 with the same spec draw different delays."""
    table = LinkTable(default=UNIFORM, seed=1)
    assert _draws(table, "c1", "g1") != _draws(table, "g1", "c1")


def test_adding_a_link_does_not_change_another() -> None:
    """A new link in the table leaves the draws of an existing link unchanged."""
    alone = LinkTable({"c1->g1": UNIFORM}, seed=3)
    more = LinkTable({"c2->g1": UNIFORM, "c1->g1": UNIFORM, "c1->c2": WALK}, seed=3)
    for k in range(50):
        more.transmit("c2", "g1", 0.05 * k)
        more.transmit("c1", "c2", 0.05 * k)
    assert _draws(alone, "c1", "g1") == _draws(more, "c1", "g1")


def test_link_seed_is_stable_across_processes() -> None:
    """The per-link seed is derived from the names, not from Python's salted hash."""
    first = np.random.default_rng(link_seed(0, "c1", "g1")).integers(0, 2**31)
    assert int(first) == int(np.random.default_rng(link_seed(0, "c1", "g1")).integers(0, 2**31))
    assert link_seed(0, "c1", "g1").spawn_key != link_seed(0, "g1", "c1").spawn_key


def test_messages_reorder() -> None:
    """With a fluctuation wider than the send period, later messages can arrive first."""
    table = LinkTable({"c1->g1": UNIFORM}, seed=0)
    arrivals = [table.transmit("c1", "g1", 0.05 * k)[0] for k in range(100)]
    assert arrivals != sorted(arrivals)


def test_loss_rate_within_tolerance() -> None:
    """About 10 % of messages are lost on a 10 % lossy link."""
    link = Link(LinkSpec(base_s=1.0, loss=0.1), seed=11)
    n = 20_000
    lost = sum(not link.transmit(0.01 * k) for k in range(n))
    assert abs(lost / n - 0.1) < 0.01
    assert link.lost == lost


def test_duplication_rate_within_tolerance() -> None:
    """About 5 % of messages arrive twice on a 5 % duplicating link."""
    link = Link(LinkSpec(base_s=1.0, fluct_s=0.5, dist=DelayDist.UNIFORM, duplicate=0.05), seed=12)
    n = 20_000
    twice = sum(len(link.transmit(0.01 * k)) == 2 for k in range(n))
    assert abs(twice / n - 0.05) < 0.008


def test_duplicate_copies_come_sorted() -> None:
    """A duplicated message lists its two arrival times earliest first."""
    link = Link(LinkSpec(base_s=1.0, fluct_s=0.5, dist=DelayDist.UNIFORM, duplicate=1.0), seed=2)
    for k in range(100):
        first, second = link.transmit(float(k))
        assert first <= second


def test_loss_does_not_change_delay_draws() -> None:
    """Raising the loss probability leaves the delays of surviving messages unchanged."""
    clean = Link(UNIFORM, seed=5)
    lossy = Link(LinkSpec(base_s=6.0, fluct_s=2.0, dist=DelayDist.UNIFORM, loss=0.3), seed=5)
    for k in range(200):
        a, b = clean.transmit(float(k)), lossy.transmit(float(k))
        assert b in ([], a)


def test_uniform_stays_in_band() -> None:
    """Uniform delays lie in [base - fluct, base + fluct]."""
    d = delay_trace(UNIFORM, [0.1 * k for k in range(5000)], seed=4)
    assert d.min() >= 4.0 and d.max() <= 8.0
    assert abs(d.mean() - 6.0) < 0.05


def test_uniform_is_truncated_at_zero() -> None:
    """With fluct above base the uniform band starts at 0 (paper's tau_c 0 (0.2))."""
    spec = LinkSpec(base_s=0.0, fluct_s=0.2, dist=DelayDist.UNIFORM)
    assert spec.bounds_s == (0.0, 0.2)
    assert delay_trace(spec, [float(k) for k in range(1000)]).min() >= 0.0


def test_gaussian_has_requested_spread() -> None:
    """Gaussian delays far from zero have mean base and sigma fluct."""
    spec = LinkSpec(base_s=11.0, fluct_s=0.5, dist=DelayDist.GAUSSIAN)
    d = delay_trace(spec, [float(k) for k in range(20_000)], seed=9)
    assert abs(d.mean() - 11.0) < 0.02
    assert abs(d.std() - 0.5) < 0.02


def test_random_walk_is_a_function_of_time() -> None:
    """The random walk gives the same delay for the same send time."""
    link = Link(WALK, seed=1)
    assert link.delay_at(12.34) == link.delay_at(12.34)


def test_random_walk_starts_at_base() -> None:
    """At t0 the walk is at the base delay."""
    assert Link(WALK, seed=1, t0_s=100.0).delay_at(100.0) == 6.0


def test_random_walk_moves_by_bounded_steps() -> None:
    """Successive walk values (one period apart) differ by at most walk_step_s."""
    d = delay_trace(WALK, [0.05 * k for k in range(20_000)], seed=3)
    assert np.max(np.abs(np.diff(d))) <= 0.2 + 1e-12
    assert d.max() - d.min() > 1.0  # it does wander


def test_random_walk_trace_does_not_depend_on_query_order() -> None:
    """Querying the walk out of order gives the same values."""
    times = [0.05 * k for k in range(3000)]
    forward = delay_trace(WALK, times, seed=8)
    link = Link(WALK, np.random.SeedSequence(8))
    backward = [link.delay_at(t) for t in reversed(times)]
    assert list(forward) == backward[::-1]


@settings(max_examples=40, deadline=None)
@given(
    base_s=st.floats(min_value=0.0, max_value=20.0),
    fluct_s=st.floats(min_value=0.0, max_value=5.0),
    step_s=st.floats(min_value=0.0, max_value=10.0),
    seed=st.integers(min_value=0, max_value=2**32),
)
def test_random_walk_stays_in_bounds(
    base_s: float, fluct_s: float, step_s: float, seed: int
) -> None:
    """Whatever the step size, the walk stays inside [max(0, base-fluct), base+fluct]."""
    spec = LinkSpec(base_s, fluct_s, DelayDist.RANDOM_WALK, walk_step_s=step_s)
    lo, hi = spec.bounds_s
    d = delay_trace(spec, [0.037 * k for k in range(2000)], seed=seed)
    assert lo <= d.min() and d.max() <= hi


@settings(max_examples=40, deadline=None)
@given(
    dist=st.sampled_from([DelayDist.UNIFORM, DelayDist.GAUSSIAN, DelayDist.RANDOM_WALK]),
    base_s=st.floats(min_value=0.0, max_value=20.0),
    fluct_s=st.floats(min_value=0.0, max_value=20.0),
    seed=st.integers(min_value=0, max_value=2**32),
)
def test_delays_never_negative(dist: DelayDist, base_s: float, fluct_s: float, seed: int) -> None:
    """No model ever produces a negative delay, nor a delivery before sending."""
    link = Link(LinkSpec(base_s, fluct_s, dist), seed=seed)
    for k in range(300):
        t = 0.05 * k
        assert all(arrival >= t for arrival in link.transmit(t))


def test_trace_does_not_disturb_live_link() -> None:
    """LinkTable.trace draws from a fresh copy of the link."""
    a = LinkTable({"c1->g1": UNIFORM}, seed=2)
    b = LinkTable({"c1->g1": UNIFORM}, seed=2)
    a.trace("c1", "g1", [0.0, 1.0, 2.0])
    assert _draws(a, "c1", "g1") == _draws(b, "c1", "g1")


def test_trace_matches_what_the_link_would_draw() -> None:
    """The trace equals the delays a fresh link of the table draws."""
    table = LinkTable({"c1->g1": UNIFORM}, seed=2)
    trace = table.trace("c1", "g1", [0.0, 1.0, 2.0])
    assert list(trace) == [table.link("c1", "g1").delay_at(t) for t in (0.0, 1.0, 2.0)]


def test_default_link_used_for_unlisted_pair() -> None:
    """An unlisted pair gets the default spec."""
    table = LinkTable({"c1->g1": UNIFORM}, default=LinkSpec(base_s=0.5))
    assert table.spec("c2", "g1") == LinkSpec(base_s=0.5)


def test_missing_link_without_default_is_config_error() -> None:
    """An unlisted pair without a default names the pair and the known links."""
    table = LinkTable({"c1->g1": UNIFORM})
    with pytest.raises(
        ConfigError, match=r"no link c2->g1 and no default link; known links: c1->g1"
    ):
        table.transmit("c2", "g1", 0.0)


def test_from_config_reads_tables() -> None:
    """from_config builds links and default from plain tables."""
    table = LinkTable.from_config(
        {
            "default": {"base_s": 0.1},
            "links": {"c1->g1": {"base_s": 2.75, "fluct_s": 2, "dist": "random_walk"}},
        },
        seed=5,
    )
    assert table.spec("c1", "g1") == LinkSpec(2.75, 2.0, DelayDist.RANDOM_WALK)
    assert table.pairs() == [("c1", "g1")]


def test_from_config_unknown_key_names_it() -> None:
    """An unknown link setting is a ConfigError listing the valid keys."""
    with pytest.raises(
        ConfigError, match=r"links\.c1->g1: unknown key 'bsae_s'; valid keys are base_s"
    ):
        LinkTable.from_config({"links": {"c1->g1": {"bsae_s": 1.0}}})


def test_from_config_bad_value_gives_path() -> None:
    """A bad value is reported with its config path."""
    with pytest.raises(
        ConfigError, match=r"links\.c1->g1\.loss must be a probability in \[0, 1\], got 1\.5"
    ):
        LinkTable.from_config({"links": {"c1->g1": {"loss": 1.5}}})


def test_from_config_unknown_top_level_key() -> None:
    """An unknown top-level key is a ConfigError."""
    with pytest.raises(ConfigError, match="unknown key 'link' in link config"):
        LinkTable.from_config({"link": {}})


def test_from_config_duplicate_pair_spellings() -> None:
    """Two spellings of the same pair are refused."""
    with pytest.raises(ConfigError, match="link c1->g1 is given twice"):
        LinkTable.from_config({"links": {"c1->g1": {}, "c1 -> g1": {}}})


def test_unknown_dist_lists_choices() -> None:
    """An unknown delay model lists the valid ones."""
    with pytest.raises(
        ConfigError, match="dist='pareto' is not a delay model; choose one of 'none'"
    ):
        LinkSpec(dist="pareto")  # type: ignore[arg-type]


def test_fluct_without_dist_is_refused() -> None:
    """A fluctuation with dist='none' would silently do nothing, so it is refused."""
    with pytest.raises(ConfigError, match=r"fluct_s=2\.0 has no effect with dist='none'"):
        LinkSpec(base_s=6.0, fluct_s=2.0)


def test_negative_base_is_refused() -> None:
    """A negative base delay is a ConfigError."""
    with pytest.raises(ConfigError, match=r"base_s must be >= 0, got -1\.0"):
        LinkSpec(base_s=-1.0)


def test_string_number_is_refused() -> None:
    """A number given as text is a ConfigError."""
    with pytest.raises(ConfigError, match=r"link\.base_s must be a number, got '2'"):
        LinkSpec.from_mapping({"base_s": "2"})


def test_zero_walk_period_is_refused() -> None:
    """The walk period must be positive."""
    with pytest.raises(ConfigError, match="walk_period_s must be > 0"):
        LinkSpec(walk_period_s=0.0)


def test_negative_seed_is_refused() -> None:
    """The master seed must be a non-negative integer."""
    with pytest.raises(ConfigError, match="seed must be an integer >= 0, got -1"):
        LinkTable(seed=-1)


def test_self_link_is_refused() -> None:
    """A party cannot link to itself."""
    with pytest.raises(ConfigError, match="links party 'c1' to itself"):
        parse_link_key("c1->c1")


def test_malformed_link_key_is_refused() -> None:
    """A key without '->' is a ConfigError with an example."""
    with pytest.raises(ConfigError, match="must look like 'src->dst'"):
        parse_link_key("c1g1")


def test_nonfinite_send_time_is_refused() -> None:
    """A NaN send time is a ProtocolError."""
    with pytest.raises(ProtocolError, match="c1->g1: send time must be finite"):
        LinkTable(default=UNIFORM).transmit("c1", "g1", float("nan"))


def test_spec_round_trips_through_dict() -> None:
    """to_dict and from_mapping are inverses."""
    assert LinkSpec.from_mapping(WALK.to_dict()) == WALK


def test_random_walk_interpolates_between_steps_as_specified() -> None:
    """Between two steps of the walk the delay is their linear interpolation, on a
    step it is the step's value, whether or not the next steps were drawn yet."""
    spec = LinkSpec(base_s=1.0, fluct_s=0.3, dist=DelayDist.RANDOM_WALK, walk_period_s=0.1)
    ahead, fresh = Link(spec, seed=3), Link(spec, seed=3)
    ahead.delay_at(500.0)  # draws far ahead: the fast path is taken below
    for t in (0.0, 0.05, 0.1, 0.37, 12.34, 99.99, 102.4):
        x = t / 0.1
        k = math.floor(x)
        a, b = ahead.delay_at(k * 0.1), ahead.delay_at((k + 1) * 0.1)
        want = a if x == k else min(max(a + (b - a) * (x - k), 0.7), 1.3)
        assert ahead.delay_at(t) == pytest.approx(want, abs=1e-12)
        assert fresh.delay_at(t) == ahead.delay_at(t)  # steps drawn late or early alike


def test_a_random_walk_link_keeps_bounded_memory_over_hours() -> None:
    """Three hours of sends over a walking link (one every 30 ms): its memory stays
    bounded (it kept every walk step drawn: 32 B a step, 6.9 MB for these 216 000) and
    its delays are those of a link asked only now and then (dropping old steps changes no
    draw); a step dropped long ago is refused by name."""
    import tracemalloc

    sends = range(0, 360_000, 1)  # 3 h at one send every 30 ms
    picked = set(range(7, 360_000, 33_333))
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        link = Link(WALK, seed=4)
        seen = {k: d for k in sends if (d := link.delay_at(k * 0.03)) is not None and k in picked}
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    # Kept: 17 blocks of 1 024 steps at 32 B, with the link's generators and the dict.
    assert grown < 17 * 1024 * 32 + 100_000, grown
    other = Link(WALK, seed=4)
    assert {k: other.delay_at(k * 0.03) for k in sorted(picked)} == seen
    late = Link(WALK, seed=4, name="c1->g1")
    late.delay_at(3 * 3600.0)
    with pytest.raises(ProtocolError, match=r"c1->g1: .*10\.000 s is no longer kept"):
        late.delay_at(10.0)

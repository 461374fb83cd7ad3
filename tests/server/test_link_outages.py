"""Outages of the emulated links: windows [t0, t1) of send time, modes drop and hold."""

from __future__ import annotations

import dataclasses

import pytest

from mmteleop.errors import ConfigError
from mmteleop.server.link import DelayDist, Link, LinkSpec, Outage, OutageMode, link_seed
from mmteleop.server.links import LinkTable

LOSSY = LinkSpec(base_s=2.0, fluct_s=0.5, dist=DelayDist.UNIFORM, loss=0.05, duplicate=0.02)
TIMES = [0.05 * k for k in range(2000)]  # 100 s of sends at 20 Hz


def _with(spec: LinkSpec, *windows: Outage) -> LinkSpec:
    return dataclasses.replace(spec, outages=windows)


def _run(spec: LinkSpec, seed: int = 3) -> list[list[float]]:
    link = Link(spec, link_seed(seed, "c1", "S"))
    return [link.transmit(t) for t in TIMES]


def test_drop_loses_everything_sent_in_the_window_and_nothing_else() -> None:
    """Mode drop: no message sent in [t0, t1) gets through; outside, the same draws."""
    free = _run(LOSSY)
    dark = _run(_with(LOSSY, Outage(30.0, 60.0, OutageMode.DROP)))
    for t, a, b in zip(TIMES, free, dark, strict=True):
        assert b == ([] if 30.0 <= t < 60.0 else a)


def test_hold_delivers_once_in_order_after_the_window() -> None:
    """Mode hold: each message of the window arrives once, in send order, after t1 plus
    a delay of the link's model; later messages never overtake the held burst."""
    spec = _with(LOSSY, Outage(30.0, 60.0, OutageMode.HOLD))
    free, dark = _run(LOSSY), _run(spec)
    lo, hi = LOSSY.bounds_s
    held = [d for t, d in zip(TIMES, dark, strict=True) if 30.0 <= t < 60.0]
    assert all(len(d) == 1 for d in held)  # neither lost nor duplicated: TCP-like
    arrivals = [d[0] for d in held]
    assert arrivals == sorted(arrivals)
    assert 60.0 + lo <= arrivals[0] and arrivals[-1] <= 60.0 + hi
    last_held = arrivals[-1]
    for t, a, b in zip(TIMES, free, dark, strict=True):
        if t < 30.0:
            assert b == a
        elif t >= 60.0:
            assert b == [max(x, last_held) for x in a]  # same draws, after the burst


def test_outage_leaves_other_links_and_later_draws_unchanged() -> None:
    """Draws are made as if the link were up: after the burst, deliveries are the same."""
    free = _run(LOSSY)
    dark = _run(_with(LOSSY, Outage(10.0, 12.0, OutageMode.HOLD)))
    assert dark[-500:] == free[-500:]


def test_table_from_config_applies_outages() -> None:
    """The table the runtimes build (virtual and live) darkens exactly the listed link."""
    cfg = {
        "default": {"base_s": 1.0},
        "links": {"c1->S": {"base_s": 1.0, "outages": [{"t0_s": 5.0, "t1_s": 8.0}]}},
    }
    table = LinkTable.from_config(cfg, seed=1)
    assert table.transmit("c1", "S", 6.0) == []
    assert table.transmit("S", "c1", 6.0) == [7.0]
    assert table.transmit("c1", "S", 8.0) == [9.0]
    assert table.link("c1", "S").dark == 1


@pytest.mark.parametrize(
    ("window", "match"),
    [
        ({"t0_s": 5.0, "t1_s": 5.0}, r"links\.c1->S\.outages\[0\]\.t1_s must be after"),
        ({"t0_s": -1.0, "t1_s": 5.0}, r"outages\[0\]\.t0_s must be a finite number >= 0"),
        ({"t0_s": 1.0, "t1_s": 5.0, "mode": "lose"}, r"outages\[0\]\.mode='lose'.*'drop', 'hold'"),
        ({"t0_s": 1.0, "t1_s": 5.0, "then": 1}, r"outages\[0\]: unknown key 'then'"),
        ({"t0_s": 1.0}, r"outages\[0\]\.t1_s: required key is missing"),
    ],
)
def test_bad_window_is_refused_naming_it(window: dict[str, object], match: str) -> None:
    """A bad window in a link table names the link, the window and the key."""
    with pytest.raises(ConfigError, match=match):
        LinkSpec.from_mapping({"base_s": 1.0, "outages": [window]}, "links.c1->S")


def test_overlapping_windows_are_refused() -> None:
    """Two windows of one link that overlap are ambiguous (which mode?) and refused."""
    with pytest.raises(ConfigError, match=r"outages\[1\]: \[2\.0, 4\.0\) overlaps outages\[0\]"):
        LinkSpec(outages=(Outage(1.0, 3.0), Outage(2.0, 4.0, OutageMode.HOLD)))
    spec = LinkSpec(outages=(Outage(3.0, 4.0), Outage(1.0, 3.0)))  # touching is fine; sorted
    assert [o.t0_s for o in spec.outages] == [1.0, 3.0]
    assert LinkSpec.from_mapping(spec.to_dict()) == spec

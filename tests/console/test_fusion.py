"""Tests for mmteleop.console.rules.fusion: Eq. 24 on the command grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.console.rules.fusion import fuse, tick_of, time_of_tick
from mmteleop.errors import ConfigError, ProtocolError

N_JOINTS = 7
CONSOLES = ("c1", "c2", "c3")

angle_st = st.floats(-3.0, 3.0, allow_nan=False)
vector_st = st.lists(angle_st, min_size=N_JOINTS, max_size=N_JOINTS).map(np.array)
weight_st = st.floats(0.01, 100.0)
ticks_st = st.lists(st.integers(-50, 50), min_size=1, max_size=20, unique=True)


@st.composite
def overlapping_streams(draw: st.DrawFn) -> dict[str, dict[int, np.ndarray]]:
    """Three consoles with commands on the same ticks."""
    ticks = draw(ticks_st)
    return {cid: {k: draw(vector_st) for k in ticks} for cid in CONSOLES}


@st.composite
def ragged_streams(draw: st.DrawFn) -> dict[str, dict[int, np.ndarray]]:
    """Three consoles with commands on partly overlapping ticks (the primary's may be empty)."""
    out: dict[str, dict[int, np.ndarray]] = {}
    for cid in CONSOLES:
        ticks = draw(st.lists(st.integers(0, 30), max_size=15, unique=True))
        out[cid] = {k: draw(vector_st) for k in ticks}
    return out


# ------------------------------------------------------------------ properties


@given(streams=overlapping_streams(), chosen=st.sampled_from(CONSOLES), w=weight_st)
def test_single_weight_gives_that_console(
    streams: dict[str, dict[int, np.ndarray]], chosen: str, w: float
) -> None:
    """Weights on one console only give exactly that console's commands."""
    weights = {cid: (w if cid == chosen else 0.0) for cid in CONSOLES}
    result = fuse("c1", streams, weights)
    for k, c in streams[chosen].items():
        np.testing.assert_array_equal(result.command_at(k), c)
        assert result.fused_from(k) == (chosen,)


@given(
    ticks=ticks_st,
    c=vector_st,
    weights=st.fixed_dictionaries({cid: weight_st for cid in CONSOLES}),
)
def test_equal_commands_unchanged(
    ticks: list[int], c: np.ndarray, weights: dict[str, float]
) -> None:
    """Identical commands fuse to that command, bit for bit."""
    streams = {cid: {k: c.copy() for k in ticks} for cid in CONSOLES}
    result = fuse("c1", streams, weights)
    for k in ticks:
        np.testing.assert_array_equal(result.command_at(k), c)


@given(
    streams=ragged_streams(),
    weights=st.fixed_dictionaries({cid: weight_st for cid in CONSOLES}),
)
def test_fused_inside_convex_hull(
    streams: dict[str, dict[int, np.ndarray]], weights: dict[str, float]
) -> None:
    """Each fused joint lies between the contributors' per-joint min and max."""
    result = fuse("c1", streams, weights)
    for k in result.ticks:
        here = np.stack([s[int(k)] for s in streams.values() if int(k) in s])
        out = result.command_at(int(k))
        assert np.all(out >= here.min(axis=0) - 1e-12)
        assert np.all(out <= here.max(axis=0) + 1e-12)


@given(
    streams=ragged_streams(),
    weights=st.fixed_dictionaries({cid: weight_st for cid in CONSOLES}),
)
def test_ticks_are_union_and_unchanged(
    streams: dict[str, dict[int, np.ndarray]], weights: dict[str, float]
) -> None:
    """The result covers exactly the union of all consoles' ticks."""
    result = fuse("c1", streams, weights)
    expected = sorted(set().union(*(s.keys() for s in streams.values())))
    assert result.ticks.tolist() == expected


# ------------------------------------------------------------------ examples


def _example() -> dict[str, dict[int, np.ndarray]]:
    return {
        "c1": {10: np.array([1.0, 2.0]), 11: np.array([1.0, 2.0])},
        "c2": {11: np.array([3.0, 0.0]), 12: np.array([5.0, 5.0])},
        "c3": {11: np.array([0.0, 4.0])},
    }


def test_worked_example_fused_tick() -> None:
    """Tick 11: (2*[1,2] + 1*[3,0] + 1*[0,4]) / 4 = [1.25, 2.0]."""
    result = fuse("c1", _example(), {"c1": 2.0, "c2": 1.0, "c3": 1.0})
    np.testing.assert_allclose(result.command_at(11), [1.25, 2.0])
    assert result.fused_from(11) == ("c1", "c2", "c3")


def test_worked_example_primary_only_tick_passes_through() -> None:
    """Tick 10 has only the primary's command, which stands unchanged."""
    result = fuse("c1", _example(), {"c1": 2.0, "c2": 1.0, "c3": 1.0})
    np.testing.assert_array_equal(result.command_at(10), [1.0, 2.0])
    assert result.fused_from(10) == ("c1",)


def test_worked_example_auxiliary_only_tick_forwarded() -> None:
    """Tick 12 has only an auxiliary's command, forwarded unchanged."""
    result = fuse("c1", _example(), {"c1": 2.0, "c2": 1.0, "c3": 1.0})
    np.testing.assert_array_equal(result.command_at(12), [5.0, 5.0])
    assert result.fused_from(12) == ("c2",)


def test_worked_example_fused_counts() -> None:
    """One fused tick; each of its three contributors counts one fused command."""
    result = fuse("c1", _example(), {"c1": 2.0, "c2": 1.0, "c3": 1.0})
    assert result.n_fused == 1
    assert result.fused_counts() == {"c1": 1, "c2": 1, "c3": 1}
    assert result.fused_mask.tolist() == [False, True, False]


def test_auxiliaries_without_primary_fused() -> None:
    """Two auxiliaries on a tick without the primary are fused among themselves."""
    streams = {"c1": {}, "c2": {5: np.array([0.0])}, "c3": {5: np.array([3.0])}}
    result = fuse("c1", streams, {"c1": 1.0, "c2": 2.0, "c3": 1.0})
    np.testing.assert_allclose(result.command_at(5), [1.0])


def test_zero_weight_console_not_a_contributor() -> None:
    """A muted console's command is ignored and it is not listed in fused_from."""
    streams = _example()
    del streams["c2"][12]
    result = fuse("c1", streams, {"c1": 2.0, "c2": 0.0, "c3": 2.0})
    np.testing.assert_allclose(result.command_at(11), [0.5, 3.0])
    assert result.fused_from(11) == ("c1", "c3")


def test_result_arrays_read_only() -> None:
    """The fused commands cannot be modified in place."""
    result = fuse("c1", _example(), {"c1": 1.0, "c2": 1.0, "c3": 1.0})
    with pytest.raises(ValueError, match="read-only"):
        result.commands[0, 0] = 9.0


def test_empty_streams_give_empty_result() -> None:
    """No commands at all give an empty result."""
    result = fuse("c1", {"c1": {}, "c2": {}}, {"c1": 1.0, "c2": 1.0})
    assert len(result) == 0
    assert result.n_fused == 0


# ------------------------------------------------------------------ errors


def test_negative_weight_refused() -> None:
    """A negative weight is refused, naming the console and the value."""
    with pytest.raises(ConfigError, match=r"weight of console 'c2' .* >= 0, got -1\.0"):
        fuse("c1", _example(), {"c1": 1.0, "c2": -1.0, "c3": 1.0})


def test_nan_weight_refused() -> None:
    """A NaN weight is refused."""
    with pytest.raises(ConfigError, match=r"weight of console 'c3' .* got nan"):
        fuse("c1", _example(), {"c1": 1.0, "c2": 1.0, "c3": math.nan})


def test_unknown_weight_id_refused() -> None:
    """A weight for a console without a stream is refused by name."""
    with pytest.raises(ConfigError, match=r"unknown console ids \['c9'\]"):
        fuse("c1", _example(), {"c1": 1.0, "c2": 1.0, "c3": 1.0, "c9": 1.0})


def test_missing_weight_refused() -> None:
    """A stream without a weight is refused by name."""
    with pytest.raises(ConfigError, match=r"no weight for console ids \['c3'\]"):
        fuse("c1", _example(), {"c1": 1.0, "c2": 1.0})


def test_all_zero_contributors_refused() -> None:
    """A tick whose consoles all have weight 0 is refused, naming tick and consoles."""
    streams = {"c1": {4: np.zeros(2)}, "c2": {4: np.ones(2)}}
    with pytest.raises(ConfigError, match=r"at tick 4 every console .* weight 0: \['c1', 'c2'\]"):
        fuse("c1", streams, {"c1": 0.0, "c2": 0.0})


def test_missing_primary_stream_refused() -> None:
    """The primary must have a stream, even an empty one."""
    with pytest.raises(ConfigError, match=r"primary 'c0' has no stream"):
        fuse("c0", _example(), {"c1": 1.0, "c2": 1.0, "c3": 1.0})


def test_mismatched_joint_count_between_consoles_refused() -> None:
    """Joint vectors of different lengths across consoles are refused."""
    streams = {"c1": {0: np.zeros(7)}, "c2": {0: np.zeros(6)}}
    with pytest.raises(ConfigError, match=r"differ in length between consoles"):
        fuse("c1", streams, {"c1": 1.0, "c2": 1.0})


def test_mismatched_joint_count_within_console_refused() -> None:
    """Joint vectors of different lengths within one stream are refused."""
    streams = {"c1": {0: np.zeros(7), 1: np.zeros(6)}}
    with pytest.raises(ConfigError, match=r"'c1' at tick 1 has 6 joints"):
        fuse("c1", streams, {"c1": 1.0})


def test_non_finite_command_refused() -> None:
    """A non-finite joint value is refused, naming console and tick."""
    streams = {"c1": {3: np.array([0.0, math.inf])}}
    with pytest.raises(ConfigError, match=r"'c1' at tick 3 is not finite"):
        fuse("c1", streams, {"c1": 1.0})


def test_non_integer_tick_refused() -> None:
    """A non-integer tick key is refused."""
    streams = {"c1": {0.5: np.zeros(2)}}
    with pytest.raises(ConfigError, match=r"a tick must be an integer, got 0\.5"):
        fuse("c1", streams, {"c1": 1.0})  # type: ignore[dict-item]


def test_command_at_unknown_tick() -> None:
    """Asking for a tick without a command is refused."""
    result = fuse("c1", _example(), {"c1": 1.0, "c2": 1.0, "c3": 1.0})
    with pytest.raises(ConfigError, match=r"tick 99 has no command"):
        result.command_at(99)


# ------------------------------------------------------------------ grid


def test_tick_of_on_grid() -> None:
    """t_e = 8.25 s on the 50 ms grid is tick 165."""
    assert tick_of(8.25, 0.05) == 165


def test_tick_of_within_tolerance() -> None:
    """A t_e off the grid by less than 1e-6 s maps to the nearest tick."""
    assert tick_of(8.25 + 9e-7, 0.05) == 165


def test_tick_of_off_grid_refused() -> None:
    """A t_e off the grid by more than 1e-6 s is refused, naming the value."""
    with pytest.raises(ProtocolError, match=r"t_e_s = 8\.26 is .* off the 0\.05 s command grid"):
        tick_of(8.26, 0.05)


def test_tick_of_bad_period_refused() -> None:
    """A non-positive period is refused."""
    with pytest.raises(ConfigError, match=r"period_s .* > 0 s, got 0\.0"):
        tick_of(1.0, 0.0)


@given(k=st.integers(-(10**7), 10**7))
def test_tick_round_trip(k: int) -> None:
    """tick_of inverts time_of_tick on the 50 ms grid."""
    assert tick_of(time_of_tick(k)) == k

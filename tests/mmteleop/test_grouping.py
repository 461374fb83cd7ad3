"""Tests for mmteleop.grouping: the time-sharing tree grouping (Eqs. 1-3)."""

from __future__ import annotations

import random
from collections.abc import Sequence

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.errors import ConfigError
from mmteleop.grouping import group, id_sort_key
from mmteleop.messages import Assignment, Group, GroupKind, GroupTable

FIG2_CONSOLES = ["c1", "c2", "c3", "ci", "cm"]
FIG2_OBJECTS = ["g1", "g2", "g3", "gj", "gn"]
FIG2_NEEDS = {
    "c1": ["g1", "g2", "g3"],
    "c2": ["g3"],
    "c3": ["g3"],
    "ci": ["gj"],
    "cm": ["gn"],
}


def _assignment(needs: dict[str, list[str]], primaries: dict[str, str] | None = None) -> Assignment:
    return Assignment(t_start=10.0, t_end=20.0, needs=needs, primaries=primaries or {})


def _table(
    needs: dict[str, list[str]],
    consoles: Sequence[str],
    objects: Sequence[str],
    primaries: dict[str, str] | None = None,
) -> GroupTable:
    return group(_assignment(needs, primaries), consoles, objects)


def _members(table: GroupTable) -> list[tuple[GroupKind, list[str], list[str], str | None]]:
    return [(g.group_kind, g.consoles, g.objects, g.primary) for g in table.groups]


# ------------------------------------------------------------------ the paper's example


def test_fig2_groups_exactly() -> None:
    """The paper's Fig. 2 assignment gives exactly the paper's four groups."""
    table = group(_assignment(FIG2_NEEDS), FIG2_CONSOLES, FIG2_OBJECTS, subtask_index=2)
    assert table == GroupTable(
        subtask_index=2,
        t_start=10.0,
        t_end=20.0,
        groups=[
            Group(group_id="G1", group_kind=GroupKind.SM_MS, consoles=["c1"], objects=["g1", "g2"]),
            Group(
                group_id="G2",
                group_kind=GroupKind.MM_SS,
                consoles=["c2", "c3"],
                objects=["g3"],
                primary="c2",
            ),
            Group(group_id="G3", group_kind=GroupKind.SM_SS, consoles=["ci"], objects=["gj"]),
            Group(group_id="G4", group_kind=GroupKind.SM_SS, consoles=["cm"], objects=["gn"]),
        ],
        unhonoured=[("c1", "g3")],
    )


def test_fig2_primary_from_assignment() -> None:
    """A primary named in the assignment leads the MM/SS group."""
    table = _table(FIG2_NEEDS, FIG2_CONSOLES, FIG2_OBJECTS, primaries={"g3": "c3"})
    shared = table.group_of_object("g3")
    assert shared is not None
    assert shared.primary == "c3"


# ------------------------------------------------------------------ rules


def test_default_primary_is_lowest_id_naturally() -> None:
    """Without a named primary, the lowest id in natural order (c9 before c10) leads."""
    table = _table({"c10": ["g1"], "c9": ["g1"]}, ["c9", "c10"], ["g1"])
    assert _members(table) == [(GroupKind.MM_SS, ["c9", "c10"], ["g1"], "c9")]


def test_shared_object_with_one_exclusive_needer_is_sm_ss() -> None:
    """A shared object needed only-by-itself by one console forms an SM/SS group with it."""
    table = _table({"c1": ["g1", "g2"], "c2": ["g2"]}, ["c1", "c2"], ["g1", "g2"])
    assert _members(table) == [
        (GroupKind.SM_SS, ["c1"], ["g1"], None),
        (GroupKind.SM_SS, ["c2"], ["g2"], None),
    ]
    assert table.unhonoured == [("c1", "g2")]


def test_shared_object_falls_back_to_free_consoles() -> None:
    """A shared object nobody needs alone goes to all its consoles not yet grouped."""
    needs = {"c1": ["g1", "g2"], "c2": ["g1", "g2"]}
    table = _table(needs, ["c1", "c2"], ["g1", "g2"])
    assert _members(table) == [(GroupKind.MM_SS, ["c1", "c2"], ["g1"], "c1")]
    assert table.unhonoured == [("c1", "g2"), ("c2", "g2")]


def test_object_without_free_console_stays_ungrouped() -> None:
    """A shared object whose consoles all keep exclusive objects is left out and reported."""
    needs = {"c1": ["g1", "g3"], "c2": ["g2", "g3"]}
    table = _table(needs, ["c1", "c2"], ["g1", "g2", "g3"])
    assert table.group_of_object("g3") is None
    assert table.unhonoured == [("c1", "g3"), ("c2", "g3")]


def test_unneeded_objects_and_idle_consoles_are_left_out() -> None:
    """Objects nobody needs and consoles that need nothing are in no group."""
    table = _table({"c1": ["g1"]}, ["c1", "c2"], ["g1", "g2"])
    assert _members(table) == [(GroupKind.SM_SS, ["c1"], ["g1"], None)]
    assert table.unhonoured == []


def test_group_ids_follow_lowest_console() -> None:
    """Groups are numbered G1, G2, ... by their lowest console id."""
    table = _table({"c2": ["g1"], "c1": ["g2"]}, ["c1", "c2"], ["g1", "g2"])
    assert [(g.group_id, g.consoles) for g in table.groups] == [("G1", ["c1"]), ("G2", ["c2"])]


def test_window_copied_from_assignment() -> None:
    """The table's window is the assignment's."""
    table = _table({"c1": ["g1"]}, ["c1"], ["g1"])
    assert (table.t_start, table.t_end) == (10.0, 20.0)


def test_natural_sort_key_orders_numbers() -> None:
    """id_sort_key puts c2 before c10 and keeps distinct ids distinct."""
    assert sorted(["c10", "c2", "c1", "S"], key=id_sort_key) == ["S", "c1", "c2", "c10"]
    assert id_sort_key("c01") != id_sort_key("c1")


# ------------------------------------------------------------------ determinism


def test_same_input_same_table() -> None:
    """Two calls with the same input give equal tables."""
    first = _table(FIG2_NEEDS, FIG2_CONSOLES, FIG2_OBJECTS)
    assert _table(FIG2_NEEDS, FIG2_CONSOLES, FIG2_OBJECTS) == first


def test_input_order_does_not_matter() -> None:
    """Reordering consoles, objects and needs gives the same table."""
    reordered = {c: list(reversed(objs)) for c, objs in reversed(FIG2_NEEDS.items())}
    table = _table(reordered, FIG2_CONSOLES[::-1], FIG2_OBJECTS[::-1])
    assert table == _table(FIG2_NEEDS, FIG2_CONSOLES, FIG2_OBJECTS)


# ------------------------------------------------------------------ invalid assignments


def test_empty_assignment_rejected() -> None:
    """An assignment in which nobody needs anything is refused."""
    with pytest.raises(ConfigError, match=r"empty assignment"):
        _table({}, ["c1"], ["g1"])


def test_console_needing_nothing_rejected() -> None:
    """A console listed with no objects is refused, naming it."""
    with pytest.raises(ConfigError, match=r"console 'c2' needs nothing"):
        _table({"c1": ["g1"], "c2": []}, ["c1", "c2"], ["g1"])


def test_unknown_console_rejected() -> None:
    """A console in needs that the system does not have is refused, naming it."""
    with pytest.raises(ConfigError, match=r"unknown console 'c9' in needs"):
        _table({"c9": ["g1"]}, ["c1"], ["g1"])


def test_unknown_object_rejected() -> None:
    """An object in needs that the system does not have is refused, naming it."""
    with pytest.raises(ConfigError, match=r"unknown object 'g9' needed by console 'c1'"):
        _table({"c1": ["g9"]}, ["c1"], ["g1"])


def test_duplicate_object_in_needs_rejected() -> None:
    """A console listing one object twice is refused, naming both."""
    with pytest.raises(ConfigError, match=r"console 'c1' lists object 'g1' twice"):
        _table({"c1": ["g1", "g1"]}, ["c1"], ["g1"])


def test_duplicate_console_id_rejected() -> None:
    """A console list with a repeated id is refused."""
    with pytest.raises(ConfigError, match=r"consoles lists 'c1' twice"):
        _table({"c1": ["g1"]}, ["c1", "c1"], ["g1"])


def test_id_used_for_console_and_object_rejected() -> None:
    """An id that names both a console and an object is refused."""
    with pytest.raises(ConfigError, match=r"both a console and an object: \['x1'\]"):
        _table({"c1": ["g1"]}, ["c1", "x1"], ["g1", "x1"])


def test_unknown_primary_object_rejected() -> None:
    """A primary for an object the system does not have is refused."""
    with pytest.raises(ConfigError, match=r"unknown object 'g9' in primaries"):
        _table({"c1": ["g1"]}, ["c1"], ["g1"], primaries={"g9": "c1"})


def test_unknown_primary_console_rejected() -> None:
    """A primary that is not a known console is refused."""
    with pytest.raises(ConfigError, match=r"unknown console 'c9' as primary of 'g1'"):
        _table({"c1": ["g1"]}, ["c1"], ["g1"], primaries={"g1": "c9"})


def test_primary_not_needing_object_rejected() -> None:
    """A primary that does not need its object is refused."""
    with pytest.raises(ConfigError, match=r"primary 'c2' of object 'g1' does not need 'g1'"):
        _table({"c1": ["g1"], "c2": ["g2"]}, ["c1", "c2"], ["g1", "g2"], primaries={"g1": "c2"})


def test_primary_outside_group_rejected() -> None:
    """Fig. 2 with c1 as primary of g3 is refused: c1 is not in g3's group."""
    with pytest.raises(ConfigError, match=r"primary 'c1' of object 'g3' is not in the group"):
        _table(FIG2_NEEDS, FIG2_CONSOLES, FIG2_OBJECTS, primaries={"g3": "c1"})


def test_primary_of_ungrouped_object_rejected() -> None:
    """A primary for an object that ends up in no group is refused."""
    needs = {"c1": ["g1", "g3"], "c2": ["g2", "g3"]}
    with pytest.raises(ConfigError, match=r"primary 'c1' of object 'g3' cannot be honoured"):
        _table(needs, ["c1", "c2"], ["g1", "g2", "g3"], primaries={"g3": "c1"})


# ------------------------------------------------------------------ properties


@st.composite
def _systems(draw: st.DrawFn) -> tuple[dict[str, list[str]], list[str], list[str]]:
    """A random system: consoles, objects and a valid assignment over them."""
    consoles = [f"c{i}" for i in range(1, draw(st.integers(1, 7)) + 1)]
    objects = [f"g{j}" for j in range(1, draw(st.integers(1, 7)) + 1)]
    active = draw(st.lists(st.sampled_from(consoles), min_size=1, unique=True))
    needs = {
        c: draw(st.lists(st.sampled_from(objects), min_size=1, max_size=4, unique=True))
        for c in active
    }
    return needs, consoles, objects


@given(_systems())
def test_groups_partition_consoles_and_objects(
    system: tuple[dict[str, list[str]], list[str], list[str]],
) -> None:
    """Groups are disjoint and draw only on the system's consoles and objects."""
    needs, consoles, objects = system
    table = _table(needs, consoles, objects)
    grouped_consoles = [c for g in table.groups for c in g.consoles]
    grouped_objects = [o for g in table.groups for o in g.objects]
    assert len(grouped_consoles) == len(set(grouped_consoles))
    assert len(grouped_objects) == len(set(grouped_objects))
    assert set(grouped_consoles) <= set(needs)
    assert set(grouped_objects) <= set(objects)


@given(_systems())
def test_group_kinds_match_cardinalities(
    system: tuple[dict[str, list[str]], list[str], list[str]],
) -> None:
    """Every group is SM/SS 1:1, SM/MS 1:>=2 or MM/SS >=2:1, primary only for MM/SS."""
    table = _table(*system)
    for g in table.groups:
        sizes = (len(g.consoles), len(g.objects))
        if g.group_kind is GroupKind.SM_SS:
            assert sizes == (1, 1) and g.primary is None
        elif g.group_kind is GroupKind.SM_MS:
            assert sizes[0] == 1 and sizes[1] >= 2 and g.primary is None
        else:
            assert sizes[0] >= 2 and sizes[1] == 1 and g.primary in g.consoles


@given(_systems())
def test_every_pair_honoured_or_reported(
    system: tuple[dict[str, list[str]], list[str], list[str]],
) -> None:
    """Requested pairs inside a group and reported pairs split the requests exactly."""
    needs, consoles, objects = system
    table = _table(needs, consoles, objects)
    requested = {(c, o) for c, objs in needs.items() for o in objs}
    honoured = {(c, o) for g in table.groups for c in g.consoles for o in g.objects}
    reported = set(table.unhonoured)
    assert honoured <= requested
    assert honoured.isdisjoint(reported)
    assert honoured | reported == requested
    assert len(table.unhonoured) == len(reported)


@given(_systems())
def test_exclusive_objects_stay_with_their_console(
    system: tuple[dict[str, list[str]], list[str], list[str]],
) -> None:
    """An object only one console needs is always in that console's group."""
    needs, consoles, objects = system
    table = _table(needs, consoles, objects)
    for c, objs in needs.items():
        for o in objs:
            if all(o not in other for d, other in needs.items() if d != c):
                home = table.group_of_object(o)
                assert home is not None and home.consoles == [c]


@given(_systems(), st.randoms(use_true_random=False))
def test_grouping_ignores_input_order(
    system: tuple[dict[str, list[str]], list[str], list[str]], rnd: random.Random
) -> None:
    """Shuffling consoles, objects and needs leaves the table unchanged."""
    needs, consoles, objects = system
    items = [(c, rnd.sample(objs, len(objs))) for c, objs in needs.items()]
    rnd.shuffle(items)
    shuffled = _table(
        dict(items), rnd.sample(consoles, len(consoles)), rnd.sample(objects, len(objects))
    )
    assert shuffled == _table(needs, consoles, objects)


@given(_systems())
def test_group_ids_are_consecutive(
    system: tuple[dict[str, list[str]], list[str], list[str]],
) -> None:
    """Groups are numbered G1..GN in order, by increasing lowest console id."""
    table = _table(*system)
    assert [g.group_id for g in table.groups] == [f"G{n}" for n in range(1, len(table.groups) + 1)]
    firsts = [id_sort_key(g.consoles[0]) for g in table.groups]
    assert firsts == sorted(firsts)

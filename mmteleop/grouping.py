"""Time-sharing tree grouping of one sub-task (Eqs. 1-3).

Theory of operation
-------------------
For a sub-task, the mediation node partitions consoles and objects into disjoint
groups of three kinds: SM/SS (one console, one object), SM/MS (one console, two or
more objects) and MM/SS (two or more consoles, one object). :func:`group` is a pure
function of the sub-task's :class:`~mmteleop.messages.Assignment`. Its rules, in
the order they are applied:

1. **Exclusive objects stay with their console.** An object needed by exactly one
   console is *exclusive*. Each console with exclusive objects gets one group with
   all of them: SM/SS for one, SM/MS for several.
2. **A shared object goes to the consoles that need only it.** For each object
   needed by two or more consoles, the consoles whose whole need is that object
   form its group: MM/SS if there are two or more, SM/SS if there is one.
3. **Otherwise to its free consoles.** A shared object that rule 2 left without a
   group goes, in id order, to all of its consoles that are not yet in a group
   (they have no other granted object).
4. **A console is in at most one group.** Rules 1-3 never put a console in two
   groups; an object that finds no free console stays ungrouped.
5. **Nothing is dropped silently.** Every requested (console, object) pair whose
   console and object do not end up in the same group is reported in
   ``GroupTable.unhonoured``: that console only monitors that object.

The paper's Fig. 2 is the example: c1 needs g1, g2, g3; c2 and c3 need g3; ci needs
gj; cm needs gn. Rule 1 gives SM/MS {c1; g1, g2}, SM/SS {ci; gj}, SM/SS {cm; gn};
rule 2 gives MM/SS {c2, c3; g3}; rule 5 reports (c1, g3).

Primary of an MM/SS group: ``assignment.primaries[object]`` if given, else the
lowest console id. SM groups have no primary (``None``).

Determinism: ids are ordered "naturally" (digit runs compare as numbers, so c2 comes
before c10; ties broken by the plain string). Group members are listed in that
order, groups are numbered "G1", "G2", ... in the order of their lowest console
id, and unhonoured pairs are sorted by (console, object).

Invalid assignments raise :class:`~mmteleop.errors.ConfigError`: an empty
assignment, a console needing nothing, a duplicate object in a console's list,
unknown console or object ids (also in ``primaries``), duplicate or clashing ids
in ``consoles``/``objects``, a primary that does not need its object, and a
primary that does not end up in its object's group.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from mmteleop.errors import ConfigError
from mmteleop.messages import Assignment, Group, GroupKind, GroupTable

__all__ = ["group", "id_sort_key"]

_DIGITS = re.compile(r"(\d+)")


def id_sort_key(party_id: str) -> tuple[tuple[tuple[int, int | str], ...], str]:
    """Natural sort key of a party id: ``"c2" < "c10"``, ties broken by the string."""
    parts = tuple(
        (0, int(chunk)) if chunk.isdigit() else (1, chunk)
        for chunk in _DIGITS.split(party_id)
        if chunk
    )
    return parts, party_id


def _sorted(ids: Iterable[str]) -> list[str]:
    return sorted(ids, key=id_sort_key)


def group(
    assignment: Assignment,
    consoles: Sequence[str],
    objects: Sequence[str],
    *,
    subtask_index: int = 0,
) -> GroupTable:
    """Partition consoles and objects into SM/SS, SM/MS and MM/SS groups.

    Args:
        assignment: The sub-task: window, console -> needed objects, primaries.
        consoles: Ids of all consoles in the system.
        objects: Ids of all objects in the system.
        subtask_index: Position of the sub-task in its schedule, copied into the table.

    Returns:
        The group table for the sub-task window, with the unhonoured pairs.

    Raises:
        ConfigError: The assignment cannot be partitioned; the message says why.
    """
    _validate(assignment, consoles, objects)
    needs = {c: set(objs) for c, objs in assignment.needs.items()}
    needers: dict[str, set[str]] = {}
    for console, objs in needs.items():
        for obj in objs:
            needers.setdefault(obj, set()).add(console)

    members: list[tuple[list[str], list[str]]] = []  # (consoles, objects) per group
    taken: set[str] = set()

    # Rule 1: exclusive objects stay with their console.
    for console in _sorted(needs):
        exclusive = [o for o in _sorted(needs[console]) if len(needers[o]) == 1]
        if exclusive:
            members.append(([console], exclusive))
            taken.add(console)

    shared = [o for o in _sorted(needers) if len(needers[o]) >= 2]
    grouped: set[str] = set()
    # Rule 2: a shared object goes to the consoles that need only it.
    for obj in shared:
        only = [c for c in _sorted(needers[obj]) if needs[c] == {obj}]
        if only:
            members.append((only, [obj]))
            taken.update(only)
            grouped.add(obj)
    # Rule 3: otherwise to all of its consoles that are still free.
    for obj in shared:
        if obj in grouped:
            continue
        free = [c for c in _sorted(needers[obj]) if c not in taken]
        if free:
            members.append((free, [obj]))
            taken.update(free)
            grouped.add(obj)

    members.sort(key=lambda m: id_sort_key(m[0][0]))
    _check_primaries(assignment.primaries, members)
    groups = [
        _make_group(f"G{n}", group_consoles, group_objects, assignment.primaries)
        for n, (group_consoles, group_objects) in enumerate(members, start=1)
    ]

    # Rule 5: report every requested pair outside the console's group.
    placed = {(c, o) for g in groups for c in g.consoles for o in g.objects}
    unhonoured = [(c, o) for c in _sorted(needs) for o in _sorted(needs[c]) if (c, o) not in placed]
    return GroupTable(
        subtask_index=subtask_index,
        t_start=assignment.t_start,
        t_end=assignment.t_end,
        groups=groups,
        unhonoured=unhonoured,
    )


def _make_group(
    group_id: str, consoles: list[str], objects: list[str], primaries: dict[str, str]
) -> Group:
    if len(consoles) >= 2:
        obj = objects[0]
        return Group(
            group_id=group_id,
            group_kind=GroupKind.MM_SS,
            consoles=consoles,
            objects=objects,
            primary=primaries.get(obj, consoles[0]),
        )
    kind = GroupKind.SM_SS if len(objects) == 1 else GroupKind.SM_MS
    return Group(group_id=group_id, group_kind=kind, consoles=consoles, objects=objects)


def _check_primaries(primaries: dict[str, str], members: list[tuple[list[str], list[str]]]) -> None:
    """A named primary must end up in the group of its object."""
    for obj, primary in sorted(primaries.items()):
        home = next((m for m in members if obj in m[1]), None)
        if home is None:
            raise ConfigError(
                f"primary {primary!r} of object {obj!r} cannot be honoured: {obj!r} is in "
                "no group (every console that needs it is already in another group)"
            )
        if primary not in home[0]:
            raise ConfigError(
                f"primary {primary!r} of object {obj!r} is not in the group of {obj!r} "
                f"(its consoles are {home[0]})"
            )


def _check_ids(what: str, ids: Sequence[str]) -> set[str]:
    seen: set[str] = set()
    for party_id in ids:
        if party_id in seen:
            raise ConfigError(f"{what} lists {party_id!r} twice")
        seen.add(party_id)
    return seen


def _validate(assignment: Assignment, consoles: Sequence[str], objects: Sequence[str]) -> None:
    known_consoles = _check_ids("consoles", consoles)
    known_objects = _check_ids("objects", objects)
    clash = known_consoles & known_objects
    if clash:
        raise ConfigError(f"ids used for both a console and an object: {_sorted(clash)}")
    if not assignment.needs:
        raise ConfigError("empty assignment: no console needs any object")
    for console, objs in sorted(assignment.needs.items()):
        if console not in known_consoles:
            raise ConfigError(
                f"unknown console {console!r} in needs; known consoles: {_sorted(known_consoles)}"
            )
        if not objs:
            raise ConfigError(f"console {console!r} needs nothing; leave it out of needs")
        seen: set[str] = set()
        for obj in objs:
            if obj not in known_objects:
                raise ConfigError(
                    f"unknown object {obj!r} needed by console {console!r}; "
                    f"known objects: {_sorted(known_objects)}"
                )
            if obj in seen:
                raise ConfigError(f"console {console!r} lists object {obj!r} twice")
            seen.add(obj)
    for obj, primary in sorted(assignment.primaries.items()):
        if obj not in known_objects:
            raise ConfigError(
                f"unknown object {obj!r} in primaries; known objects: {_sorted(known_objects)}"
            )
        if primary not in known_consoles:
            raise ConfigError(
                f"unknown console {primary!r} as primary of {obj!r}; "
                f"known consoles: {_sorted(known_consoles)}"
            )
        if obj not in assignment.needs.get(primary, []):
            raise ConfigError(
                f"primary {primary!r} of object {obj!r} does not need {obj!r} in this sub-task"
            )

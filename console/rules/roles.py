"""Roles and command timing inside an MM/SS group (Eqs. 12, 20-23, 27).

Theory of operation
-------------------
An MM/SS group has one *primary* console ``p``; every other group console ``q`` is an
*auxiliary* (it may command, through the primary) or an *observer* (it may not)::

    q is AUXILIARY  if  tau_p^q <  tau_T                      (Eq. 20)
    q is OBSERVER   if  tau_p^q >= tau_T
    tau_T = k_p * tau_p^u                                     (Eq. 21)
    1 < k_p <= 1 + max_y(tau_p^y) / tau_p^u                   (Eq. 22, y: auxiliaries)

``tau_p^q`` is the one-way delay primary -> q, ``tau_p^u`` the primary's uplink to
the object. Eq. 22 depends on *who* is an auxiliary, and Eq. 20 depends on
``tau_T``; :func:`assign_roles` resolves the circle with one fixed rule:

1. ``tau_T = k_p * tau_p^u`` (Eq. 21) and classify every console with it (Eq. 20);
2. validate ``k_p`` against Eq. 22 taken over the consoles step 1 made
   auxiliaries; when step 1 made none, over *all* other group consoles.

The fallback in step 2 keeps the upper bound finite (an infinite bound would
make the observer classification meaningless). With no auxiliaries we have
``tau_T <= min_q tau_p^q``, so the fallback bound never rejects a ``k_p > 1``: a
small ``k_p`` is always allowed and simply yields a group of observers. What
step 2 does reject is a threshold larger than the auxiliaries need:
``tau_T > tau_p^u + max_y tau_p^y``. :func:`admissible_k_p` lists the resulting
union of admissible intervals, for error messages and for choosing ``k_p``.

Every function here is pure and linear in the number of consoles: re-evaluating
roles as delay estimates change is just calling :func:`assign_roles` again.

Execution times (Eqs. 12, 23) are not computed here: the rule that runs is
:meth:`mmteleop.console.agent.timing.Timing.lead` (docs/method.md, "Roles and execution times
inside an MM/SS group"). A primary or single console sends tick ``k`` at
``t_e - tau_T``; an auxiliary sends it ``tau_T + dt_p`` plus a bound of its own link
to the primary before ``t_e``, so that it is at the primary when the primary sends
its own tick. (Eq. 23 read literally, ``t_e = t_send_to_primary + dt_p + tau_T``,
would leave the farthest auxiliaries ``tau_T - tau_p^u - tau_p^y`` early, that is
late for fusion whenever ``k_p < 1 + tau_p^y / tau_p^u``.)

In the MM/SS *system* mode (Eqs. 25-27) the primary also plays the mediation node
and Eq. 27 bounds ``k_p`` by the primary's delays to *all* other consoles:
:func:`k_p_bounds_system` and :func:`assign_roles_system`. The threshold and the
bounds (Eqs. 21, 22, 27) are :mod:`mmteleop.console.rules.threshold`'s.

All times and delays are in seconds, in the common time base.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from mmteleop.console.rules.threshold import (
    admissible_k_p,
    check_delay,
    check_in_bounds,
    check_threshold,
    fmt_intervals,
    k_p_bounds,
    k_p_bounds_system,
    tau_threshold,
)
from mmteleop.errors import ConfigError
from mmteleop.messages import GroupRole

__all__ = [
    "RoleAssignment",
    "assign_roles",
    "assign_roles_system",
    "classify",
]

# ------------------------------------------------------------------------- Eq. 20


def _group_members(primary: str, consoles: Iterable[str], monitors: Iterable[str]) -> list[str]:
    members = list(consoles)
    seen: set[str] = set()
    for cid in members:
        if cid in seen:
            raise ConfigError(f"console {cid!r} is listed twice in consoles {members!r}")
        seen.add(cid)
    for cid in monitors:
        if cid == primary or cid in seen:
            raise ConfigError(
                f"console {cid!r} cannot be both in the group {[primary, *members]!r} "
                "and a monitor (monitors are consoles outside the group)"
            )
    return [cid for cid in members if cid != primary]


def classify(
    primary: str,
    consoles: Iterable[str],
    tau_p_to_s: Mapping[str, float],
    tau_T_s: float,
    *,
    monitors: Iterable[str] = (),
) -> dict[str, GroupRole]:
    """Roles by Eq. 20: auxiliary if ``tau_p^q < tau_T``, else observer.

    Args:
        primary: The primary console's id (PRIMARY in the result).
        consoles: The group's console ids; listing the primary is optional.
        tau_p_to_s: Primary -> console delays [s]; needed for every non-primary group
            console, other keys are ignored.
        tau_T_s: Delay threshold [s], > 0 (Eq. 21).
        monitors: Consoles outside the group; they get MONITOR.

    Returns:
        A new dict, console id -> role: the primary first, then the group consoles
        in the given order, then the monitors.
    """
    tau_T = check_threshold(tau_T_s)
    monitor_list = list(monitors)
    others = _group_members(primary, consoles, monitor_list)
    roles: dict[str, GroupRole] = {primary: GroupRole.PRIMARY}
    for cid in others:
        if cid not in tau_p_to_s:
            raise ConfigError(
                f"no primary -> console delay for {cid!r}; tau_p_to_s has {sorted(tau_p_to_s)!r}"
            )
        delay = check_delay(f"tau_p_to_s[{cid!r}]", tau_p_to_s[cid])
        roles[cid] = GroupRole.AUXILIARY if delay < tau_T else GroupRole.OBSERVER
    for cid in monitor_list:
        roles[cid] = GroupRole.MONITOR
    return roles


# ---------------------------------------------------------------- role assignment


@dataclass(frozen=True)
class RoleAssignment:
    """Consistent roles of an MM/SS group for one set of delay estimates.

    Attributes:
        primary: The primary console's id.
        roles: Console id -> role (read-only).
        k_p: The threshold coefficient used.
        tau_T_s: Delay threshold ``max(k_p * tau_p^u, floor)`` [s] (Eq. 21 and the margin rule).
        k_p_bounds: ``(low_exclusive, high_inclusive)`` that ``k_p`` was validated
            against (Eq. 22 or Eq. 27).
    """

    primary: str
    roles: Mapping[str, GroupRole]
    k_p: float
    tau_T_s: float
    k_p_bounds: tuple[float, float]
    _by_role: Mapping[GroupRole, tuple[str, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        roles = MappingProxyType(dict(self.roles))
        object.__setattr__(self, "roles", roles)
        by_role = {r: tuple(c for c, rc in roles.items() if rc is r) for r in GroupRole}
        object.__setattr__(self, "_by_role", MappingProxyType(by_role))

    def with_role(self, role: GroupRole) -> tuple[str, ...]:
        """Console ids holding ``role``, in assignment order."""
        return self._by_role[role]

    @property
    def auxiliaries(self) -> tuple[str, ...]:
        """Auxiliary console ids."""
        return self._by_role[GroupRole.AUXILIARY]

    @property
    def observers(self) -> tuple[str, ...]:
        """Observer console ids."""
        return self._by_role[GroupRole.OBSERVER]

    def role_of(self, console: str) -> GroupRole:
        """The role of ``console``; unknown ids raise :class:`ConfigError`."""
        try:
            return self.roles[console]
        except KeyError:
            raise ConfigError(
                f"console {console!r} has no role; known consoles: {list(self.roles)!r}"
            ) from None


def assign_roles(
    primary: str,
    consoles: Iterable[str],
    tau_p_to_s: Mapping[str, float],
    tau_pu_s: float,
    k_p: float,
    *,
    monitors: Iterable[str] = (),
    floor_s: float = 0.0,
) -> RoleAssignment:
    """Roles and threshold of an MM/SS group, resolving Eqs. 20-22 together.

    Rule: ``tau_T = max(k_p * tau_p^u, floor_s)``; classify with it (Eq. 20);
    validate ``k_p`` against Eq. 22 over the consoles classified auxiliary, or over
    all other group consoles when none is (see the module docstring). ``floor_s``
    is the margin rule's bound of the uplink
    (:func:`mmteleop.console.rules.threshold.threshold_floor`); 0 gives the paper's Eq. 21.

    Args:
        primary: The primary console's id.
        consoles: The group's console ids (listing the primary is optional); at least
            one console besides the primary (single-console groups use Eq. 12).
        tau_p_to_s: Primary -> console delays [s] for every other group console.
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        k_p: Threshold coefficient.
        monitors: Consoles outside the group (MONITOR).
        floor_s: Lowest threshold [s], >= 0.

    Raises:
        ConfigError: Bad delays, ids, or a ``k_p`` outside Eq. 22; the message lists
            the admissible ``k_p`` intervals for these delays.
    """
    monitor_list = list(monitors)
    others = _group_members(primary, consoles, monitor_list)
    if not others:
        raise ConfigError(
            f"MM/SS group of primary {primary!r} has no other console; "
            "a single-console group uses Eq. 12 (mmteleop.console.agent.timing.Timing)"
        )
    tau_T = max(tau_threshold(k_p, tau_pu_s), check_delay("floor_s", floor_s))
    roles = classify(primary, others, tau_p_to_s, tau_T, monitors=monitor_list)
    auxiliaries = [cid for cid in others if roles[cid] is GroupRole.AUXILIARY]
    basis = auxiliaries or others
    group_delays = {cid: tau_p_to_s[cid] for cid in others}
    bounds = k_p_bounds(tau_pu_s, {cid: tau_p_to_s[cid] for cid in basis})
    what = "auxiliaries" if auxiliaries else "all other group consoles (no auxiliary)"
    check_in_bounds(
        k_p,
        bounds,
        "Eq. 22",
        f" over {what} {basis!r}; admissible k_p for these delays: "
        f"{fmt_intervals(admissible_k_p(tau_pu_s, group_delays))}",
    )
    return RoleAssignment(primary, roles, float(k_p), tau_T, bounds)


def assign_roles_system(
    primary: str,
    consoles: Iterable[str],
    tau_p_to_s: Mapping[str, float],
    tau_pu_s: float,
    k_p: float,
    *,
    floor_s: float = 0.0,
) -> RoleAssignment:
    """Roles in MM/SS system mode (Eqs. 25-27): Eq. 27 over all other consoles, then Eq. 20.

    Args:
        primary: The primary console's id (it also plays the mediation node).
        consoles: Every console of the system (listing the primary is optional).
        tau_p_to_s: Primary -> console delays [s] for every other console.
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        k_p: Threshold coefficient.
        floor_s: Lowest threshold [s] (as in :func:`assign_roles`).
    """
    others = _group_members(primary, consoles, ())
    missing = [cid for cid in others if cid not in tau_p_to_s]
    if missing:
        raise ConfigError(
            f"no primary -> console delay for {missing!r}; tau_p_to_s has {sorted(tau_p_to_s)!r}"
        )
    bounds = k_p_bounds_system(tau_pu_s, {cid: tau_p_to_s[cid] for cid in others})
    check_in_bounds(k_p, bounds, "Eq. 27", f" over consoles {others!r}")
    tau_T = max(tau_threshold(k_p, tau_pu_s), check_delay("floor_s", floor_s))
    roles = classify(primary, others, tau_p_to_s, tau_T)
    return RoleAssignment(primary, roles, float(k_p), tau_T, bounds)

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

Execution times (Eq. 23): a primary command is due at ``t_send + tau_T``; an
auxiliary command at ``t_send_to_primary + dt_p + tau_T`` (``dt_p``: the
primary's processing time). An auxiliary command reaches the primary (and is
processed) ``tau_T - tau_p^u - tau_p^y`` before the primary must send that tick
to the object (:func:`auxiliary_slack_s`); ``dt_p`` cancels. The slack is >= 0
only for ``k_p >= 1 + tau_p^y / tau_p^u``, so below the Eq. 22 upper bound the
farthest auxiliaries are classified auxiliary yet arrive late for fusion; the
fusion and the remote site have to treat such commands as late (docs/method.md,
"Roles and execution times", says how the auxiliary's lead avoids that). A
single-console group uses Eq. 12: ``t_e = t_send + tau_T`` with ``tau_T >= tau_u``
(the uplink estimate).

In the MM/SS *system* mode (Eqs. 25-27) the primary also plays the mediation node
and Eq. 27 bounds ``k_p`` by the primary's delays to *all* other consoles:
:func:`k_p_bounds_system` and :func:`assign_roles_system`. The threshold and the
bounds (Eqs. 21, 22, 27) are :mod:`console.threshold`'s.

All times and delays are in seconds, in the common time base.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from console.threshold import (
    admissible_k_p,
    check_delay,
    check_in_bounds,
    check_threshold,
    check_time,
    check_uplink,
    fmt_intervals,
    k_p_bounds,
    k_p_bounds_system,
    tau_threshold,
)
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.messages import GroupRole

__all__ = [
    "RoleAssignment",
    "assign_roles",
    "assign_roles_system",
    "auxiliary_slack_s",
    "classify",
    "execution_time",
    "execution_time_single_console",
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
    is the margin rule's bound of the uplink (:func:`console.threshold.threshold_floor`);
    0 gives the paper's Eq. 21.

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
            "a single-console group uses Eq. 12 (execution_time_single_console)"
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


# ------------------------------------------------------------------ Eqs. 12, 23


def execution_time(
    role: GroupRole,
    t_plan_send_s: float,
    tau_T_s: float,
    primary_processing_s: float = 0.0,
) -> float:
    """Desired execution time ``t_e`` of an MM/SS group command (Eq. 23).

    Args:
        role: The commanding console's role.
        t_plan_send_s: PRIMARY: planned send time to the object; AUXILIARY: planned
            send time to the primary [s].
        tau_T_s: Delay threshold [s], > 0.
        primary_processing_s: The primary's processing time ``dt_p`` [s], >= 0;
            auxiliary commands only (must stay 0 for the primary).

    Returns:
        ``t_e`` [s].

    Raises:
        ProtocolError: ``role`` may not command (observer, monitor).
    """
    if not isinstance(role, GroupRole):
        raise ConfigError(f"role must be one of {[r.name for r in GroupRole]}, got {role!r}")
    if not role.may_command:
        raise ProtocolError(
            f"a console in role {role.name} may not command; "
            f"only {GroupRole.PRIMARY.name} and {GroupRole.AUXILIARY.name} consoles may"
        )
    t_send = check_time("t_plan_send_s", t_plan_send_s)
    tau_T = check_threshold(tau_T_s)
    dt_p = check_delay("primary_processing_s", primary_processing_s)
    if role is GroupRole.PRIMARY:
        if dt_p != 0.0:
            raise ConfigError(
                f"primary_processing_s = {primary_processing_s!r} applies to AUXILIARY "
                "commands only (Eq. 23); it must be 0 for PRIMARY"
            )
        return t_send + tau_T
    return t_send + dt_p + tau_T


def auxiliary_slack_s(tau_T_s: float, tau_pu_s: float, tau_py_s: float) -> float:
    """How early an auxiliary command is ready at the primary for fusion [s].

    The command (Eq. 23 ``t_e``) reaches the primary at ``t_send + tau_p^y`` and is
    ready at ``+ dt_p``; the primary must send tick ``t_e`` to the object by
    ``t_e - tau_p^u``. The difference, ``tau_T - tau_p^u - tau_p^y``, does not depend
    on ``t_send`` or ``dt_p``; negative means the command is late. (Link delays are
    taken symmetric: auxiliary -> primary = ``tau_p^y``.)

    Args:
        tau_T_s: Delay threshold [s] (Eq. 21).
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        tau_py_s: Primary <-> auxiliary one-way delay [s], >= 0.
    """
    tau_T = check_threshold(tau_T_s)
    return tau_T - check_uplink(tau_pu_s) - check_delay("tau_py_s", tau_py_s)


def execution_time_single_console(
    t_plan_send_s: float, tau_T_s: float, tau_u_estimate_s: float
) -> float:
    """Desired execution time in a single-console group (Eq. 12).

    Args:
        t_plan_send_s: Planned send time to the object(s) [s].
        tau_T_s: The console's delay threshold [s]; at least the uplink estimate.
        tau_u_estimate_s: Estimated console -> object uplink delay [s], >= 0.

    Returns:
        ``t_e = t_plan_send_s + tau_T_s`` [s].
    """
    t_send = check_time("t_plan_send_s", t_plan_send_s)
    tau_u = check_delay("tau_u_estimate_s", tau_u_estimate_s)
    tau_T = float(tau_T_s)
    if not (math.isfinite(tau_T) and tau_T >= tau_u and tau_T > 0.0):
        raise ConfigError(
            f"tau_T_s = {tau_T_s!r} must be finite, > 0 and >= the uplink estimate "
            f"tau_u_estimate_s = {tau_u:.6g} s (Eq. 12)"
        )
    return t_send + tau_T

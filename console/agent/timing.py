"""When a console's setpoints run and when they must leave (Eqs. 12, 20-23).

* ``tau_T``: an MM/SS console takes the primary's announced threshold (Eqs. 21,
  22); a single-console group (and a console that does not use the method) uses
  Eq. 12 over its own uplink, ``tau_T = k_p * tau_u``, never below the threshold
  rule's floor (:mod:`mmteleop.console.rules.threshold`).
* The lead: tick ``k`` runs at ``t_e = k * period`` and is sent ``lead`` before it:
  ``tau_T`` for the primary and single consoles (Eq. 12), and for an auxiliary
  ``tau_T + dt_p`` plus a bound of its link to the primary, so that its tick is at
  the primary when the primary sends its own (Eq. 23).
* The reach: how long before ``t_e`` a tick must at least be on its way.

See docs/method.md, "Roles and execution times inside an MM/SS group".
"""

from __future__ import annotations

from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.group_view import GroupView
from mmteleop.console.agent.settings import SM_K_P, AgentSettings
from mmteleop.messages import GroupRole


class Timing:
    """The timing rules over a console's group view and delay upkeep."""

    def __init__(self, view: GroupView, links: DelayUpkeep, settings: AgentSettings) -> None:
        self._view = view
        self._links = links
        self._settings = settings

    def tau_T(self, obj: str | None = None) -> float | None:
        """The delay threshold the console uses now [s] (``None``: not known yet)."""
        view = self._view
        obj = obj or view.object_id
        if view.group is None or obj is None:
            return None
        if view.mm and self._settings.uses_method:
            return view.roles.tau_T_s if view.roles else None  # the primary's (Eqs. 21, 23)
        # Single-console group, or a console without the method using its uplink (Eq. 12).
        tau_u = self._links.estimate(obj)
        floor = None if tau_u is None else self._links.floor(obj, tau_u)
        if tau_u is None or floor is None:
            return None
        return max((self._settings.k_p or SM_K_P) * tau_u, floor)

    def lead(self, tau_T: float) -> float | None:
        """How long before its ``t_e`` a tick is sent (Eqs. 12, 23; ``None``: the link to
        the primary cannot be bounded yet).

        The primary sends tick ``k`` at ``t_e - tau_T``. An auxiliary's tick must be at
        the primary by then, so that the primary fuses it at once and every auxiliary
        (``tau_p^q < tau_T``, Eq. 20) holds the fused tick before it runs: Eq. 23's
        "planned send time to the primary" is the time it reaches the primary, and the
        auxiliary sends that much earlier again, by a bound of its link to the primary.
        """
        g = self._view.group
        if not (
            self._view.role is GroupRole.AUXILIARY
            and self._settings.uses_method
            and g
            and g.primary
        ):
            return tau_T
        link = self._links.bound(g.primary)
        return None if link is None else tau_T + self._settings.primary_processing_s + link

    def fusion_reach(self, *, bound: bool = True) -> float | None:
        """How long before its ``t_e`` the primary must send a fused tick at the latest
        [s]: it must reach the arm and every auxiliary (Eq. 20) before it runs (by the
        delay bounds; with ``bound=False`` by the estimates)."""
        obj, roles = self._view.object_id, self._view.roles
        if obj is None or roles is None:
            return None
        auxiliaries = [c for c, r in roles.roles.items() if r is GroupRole.AUXILIARY]
        delay = self._links.bound if bound else self._links.estimate
        reach = [b for c in [obj, *auxiliaries] if (b := delay(c)) is not None]
        return max(reach) if reach else None

    def reach(self, obj: str, lead: float) -> float:
        """How long before its ``t_e`` a planned tick must at least be on its way [s].

        An own stream whose next tick is closer to its ``t_e`` than this restarts from
        the next tick it can still send in time. One that is only behind its planned
        send times (``tau_T`` rose) goes on without a gap: the gap would leave the arm
        holding while the other consoles still expect the commands they were sent for
        it. So this is the *estimate* of the slowest link the tick must cross, not its
        bound: a tick sent between the two very likely still arrives in time.
        """
        view = self._view
        if view.mm and self._settings.uses_method:
            if view.leads_mm:
                return self.fusion_reach(bound=False) or lead
            # An auxiliary: its tick must be at the primary by the primary's planned
            # send time; a period of slack absorbs a timer that fires a little late.
            return lead - self._settings.command_period_s
        return self._links.estimate(obj) or lead

"""Scenario families beyond the paper (docs/method.md), built with :func:`parse_scenario`.

Every sweep point is a :class:`SweepPoint`: a label, the parameters that define
it, and a plain scenario table (a ``dict`` that
:func:`~mmteleop.scenarios.schema.config.parse_scenario` validates), so a point pickles cheaply to a
worker process or a Ray task.

- :func:`ratio_sweep`: the paper's three-console MM/SS mission with one loop delay
  (``tau_u`` 6 s, ``tau_d`` 11 s, both ±2 s, like Table 1 group 5) and every
  console <-> console link set to ``tau_c = R * (tau_u + tau_d)`` (±0.5 s), for
  ``R`` from 0 to 2, once with the paper's running-max delay estimator (Eq. 13) and
  once with the sliding-window maximum.
- :func:`team_sweep`: ``n`` consoles sharing ``k`` arms, each arm an MM/SS group of
  ``n / k`` consoles whose primary rotates over the three periods (with several
  arms the node arbitrates: the primary takes its role only in an MM/SS system). Delays cycle
  through group 4's three console sites (Table 2: up 2.75 / 6 / 11 s, down 6 / 11 /
  15.5 s) and every console <-> console link is 3 s (±0.5 s), so ``R <= 1``.
- :func:`route_sweep`: the three-console mission at ``R > 1`` with shared intent
  sent over the direct console links or through the node ``S``, whose spokes are
  either near (3 s) or far (15 s). The runner maps ``share_route = "fastest"`` to
  the direct link, so the "fastest" policy is chosen here, per scenario, from the
  configured delay matrix (:func:`fastest_route`): the route whose mean base delay
  over the console pairs is smaller.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mmteleop.errors import ConfigError
from mmteleop.estimators import EstimatorPolicy
from mmteleop.method import ShareRoute
from mmteleop.scenarios.schema.config import Scenario, parse_scenario

__all__ = [
    "ESTIMATORS",
    "SweepPoint",
    "fastest_route",
    "mission_table",
    "ratio_sweep",
    "route_sweep",
    "team_sweep",
]

TAU_U_S, TAU_D_S = 6.0, 11.0
"""Loop delay of the ratio and route sweeps (Table 1 group 5's) [s]."""
LOOP_FLUCT_S, TAU_C_FLUCT_S = 2.0, 0.5
"""Fluctuations of the loop and console links [s] (the paper's "(2)" and 0.5)."""
SITES = ((2.75, 6.0), (6.0, 11.0), (11.0, 15.5))
"""Group 4's console sites: (tau_u, tau_d) [s] (Table 2)."""
TEAM_TAU_C_S = 3.0
"""Console <-> console delay in the team sweep [s]."""
ESTIMATORS = (EstimatorPolicy.RUNNING_MAX, EstimatorPolicy.SLIDING_WINDOW_MAX)
"""Delay estimator policies the ratio sweep compares."""
NODE_SPOKES_S = {"near": 3.0, "far": 15.0}
"""Console <-> node delays of the route sweep [s]."""


@dataclass(frozen=True)
class SweepPoint:
    """One scenario of a sweep.

    Attributes:
        sweep: Sweep name (``"ratio"``, ``"team"``, ``"route"``).
        label: Unique, readable label of the point.
        params: The swept parameters (numbers and strings), reported as columns.
        table: The scenario table for :func:`~mmteleop.scenarios.schema.config.parse_scenario`.
    """

    sweep: str
    label: str
    params: Mapping[str, float | int | str]
    table: Mapping[str, Any] = field(repr=False)

    def scenario(self) -> Scenario:
        """The validated scenario. Raises ConfigError if the table is invalid."""
        return parse_scenario(copy.deepcopy(dict(self.table)), source=f"sweep {self.label}")


def _spec(base_s: float, fluct_s: float, dist: str) -> dict[str, Any]:
    return {"base_s": base_s, "fluct_s": fluct_s, "dist": dist}


def mission_table(
    name: str,
    consoles_of: Sequence[Sequence[str]],
    *,
    duration_s: float,
    seed: int,
    links: Mapping[str, Mapping[str, Any]],
    method: Mapping[str, Any] | None = None,
    node_s: float = 0.1,
) -> dict[str, Any]:
    """The paper's three-period mission for arms ``g1..gk``.

    Args:
        name: Scenario name.
        consoles_of: Per arm, the ids of the consoles sharing it (an MM/SS group;
            the primary of period ``p`` is the ``p % len``-th console).
        duration_s: Mission length [s]; periods split it in three.
        seed: Scenario seed (also the shared behaviour seed, so a team pursues one task).
        links: ``[links.pairs]`` entries.
        method: ``[method]`` entries over the paper's (``k_p = "auto"``, direct
            sharing, the primary as arbiter with one arm, the node with several).
        node_s: Default delay of a console or an object to the node [s].

    Raises:
        ConfigError: No arm, an arm without consoles, or a bad duration.
    """
    if not consoles_of or any(not group for group in consoles_of):
        raise ConfigError(f"every arm needs at least one console, got {consoles_of!r}")
    if not duration_s > 0:
        raise ConfigError(f"duration_s must be > 0, got {duration_s!r}")
    arms = [f"g{j + 1}" for j in range(len(consoles_of))]
    offsets = (0.0, 0.01, -0.01)
    consoles = []
    for group in consoles_of:
        for i, cid in enumerate(group):
            consoles.append(
                {
                    "id": cid,
                    "behaviour": "waypoints",
                    "behaviour_seed": seed,
                    "behaviour_params": {"offset_rad": offsets[i % 3] * (1 + i // 3)},
                }
            )
    bounds = [0.0, round(duration_s / 3, 3), round(2 * duration_s / 3, 3), duration_s]
    subtasks = []
    for p in range(3):
        t0, t1 = bounds[p], bounds[p + 1]
        needs = {c: [g] for g, group in zip(arms, consoles_of, strict=True) for c in group}
        primaries = {g: group[p % len(group)] for g, group in zip(arms, consoles_of, strict=True)}
        starts = [t0, round((t0 + t1) / 2, 3)] if p != 1 else [t0]
        subtasks.append(
            {
                "t_start": t0,
                "t_end": t1,
                "needs": needs,
                "primaries": primaries,
                "sequence_starts": starts,
            }
        )
    return {
        "name": name,
        "seed": seed,
        "duration_s": float(duration_s),
        "method": {
            "k_p": "auto",
            # The primary may take the node's functions only in an MM/SS system (one arm).
            "arbiter": "primary" if len(arms) == 1 else "node",
            "share_route": "direct",
            **(method or {}),
        },
        "objects": [{"id": g, "arm": "panda", "gravity": False} for g in arms],
        "consoles": consoles,
        "links": {"default": {"base_s": 0.1}, "node": {"base_s": node_s}, "pairs": dict(links)},
        "subtasks": subtasks,
    }


def _three_console_links(tau_c_s: float, node_spoke_s: float | None = None) -> dict[str, Any]:
    pairs: dict[str, Any] = {}
    for c in ("c1", "c2", "c3"):
        pairs[f"{c}->g1"] = _spec(TAU_U_S, LOOP_FLUCT_S, "random_walk")
        pairs[f"g1->{c}"] = _spec(TAU_D_S, LOOP_FLUCT_S, "random_walk")
        if node_spoke_s is not None:
            pairs[f"{c}<->S"] = _spec(node_spoke_s, TAU_C_FLUCT_S, "uniform")
    for a, b in itertools.combinations(("c1", "c2", "c3"), 2):
        pairs[f"{a}<->{b}"] = _spec(tau_c_s, TAU_C_FLUCT_S, "uniform")
    return pairs


def ratio_sweep(
    ratios: Sequence[float], *, duration_s: float, seed: int = 11, window_s: float = 30.0
) -> list[SweepPoint]:
    """Three consoles, one arm, ``tau_c = R * loop`` for each ``R`` and estimator."""
    points = []
    for estimator, r in itertools.product(ESTIMATORS, ratios):
        if r < 0:
            raise ConfigError(f"delay ratios must be >= 0, got {r!r}")
        label = f"ratio-{estimator}-R{r:g}"
        table = mission_table(
            label,
            [["c1", "c2", "c3"]],
            duration_s=duration_s,
            seed=seed,
            links=_three_console_links(r * (TAU_U_S + TAU_D_S)),
            method={"estimator": estimator, "window_s": window_s},
        )
        points.append(SweepPoint("ratio", label, {"estimator": estimator, "R_set": r}, table))
    return points


def team_sweep(
    sizes: Sequence[tuple[int, int]], *, duration_s: float, seed: int = 12
) -> list[SweepPoint]:
    """``n`` consoles on ``k`` arms for each ``(n, k)`` in ``sizes``.

    Raises:
        ConfigError: ``k < 1`` or fewer than ``k`` consoles.
    """
    points = []
    for n, k in sizes:
        if k < 1 or n < k:
            raise ConfigError(f"a team needs 1 <= arms <= consoles, got {n} consoles, {k} arms")
        ids = [f"c{i + 1}" for i in range(n)]
        groups = [ids[j::k] for j in range(k)]
        pairs: dict[str, Any] = {}
        for j, group in enumerate(groups):
            for i, cid in enumerate(group):
                up, down = SITES[i % len(SITES)]
                pairs[f"{cid}->g{j + 1}"] = _spec(up, LOOP_FLUCT_S, "random_walk")
                pairs[f"g{j + 1}->{cid}"] = _spec(down, LOOP_FLUCT_S, "random_walk")
        for a, b in itertools.combinations(ids, 2):
            pairs[f"{a}<->{b}"] = _spec(TEAM_TAU_C_S, TAU_C_FLUCT_S, "uniform")
        label = f"team-{n}c-{k}g"
        table = mission_table(label, groups, duration_s=duration_s, seed=seed, links=pairs)
        points.append(SweepPoint("team", label, {"consoles": n, "arms": k}, table))
    return points


def fastest_route(table: Mapping[str, Any]) -> ShareRoute:
    """Direct or via the node: the smaller mean base delay over console pairs.

    The direct delay of a pair is its ``a<->b`` (or ``a->b``) base delay, the node
    delay the sum of the two spokes ``a->S`` and ``S->b``; unlisted links take the
    ``node`` or ``default`` spec, as the scenario loader does.
    """
    sc = parse_scenario(copy.deepcopy(dict(table)), source="fastest_route")
    links = sc.link_table()
    ids = sc.console_ids
    direct, via = [], []
    for a, b in itertools.permutations(ids, 2):
        direct.append(links.spec(a, b).base_s)
        via.append(links.spec(a, "S").base_s + links.spec("S", b).base_s)
    if not direct:
        return ShareRoute.DIRECT
    if sum(via) / len(via) < sum(direct) / len(direct):
        return ShareRoute.NODE
    return ShareRoute.DIRECT


def route_sweep(ratios: Sequence[float], *, duration_s: float, seed: int = 13) -> list[SweepPoint]:
    """At each ``R`` and node placement, shared intent direct vs via the node."""
    points = []
    for r, (where, spoke_s) in itertools.product(ratios, NODE_SPOKES_S.items()):
        for route in (ShareRoute.DIRECT, ShareRoute.NODE):
            label = f"route-R{r:g}-{where}-{route}"
            table = mission_table(
                label,
                [["c1", "c2", "c3"]],
                duration_s=duration_s,
                seed=seed,
                links=_three_console_links(r * (TAU_U_S + TAU_D_S), spoke_s),
                method={"share_route": route},
            )
            params: dict[str, float | int | str] = {
                "R_set": r,
                "node": where,
                "node_spoke_s": spoke_s,
                "route": route,
            }
            points.append(SweepPoint("route", label, params, table))
    return points

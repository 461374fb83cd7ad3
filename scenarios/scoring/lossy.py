"""Lossy copies of a scenario: the same operators, offsets and delays, with loss and
duplicates on every link and the redundancy of the method set (docs/method.md,
"Real links").

:func:`with_loss` puts ``loss`` and ``duplicate`` on the default link, on the node's
links and on every listed pair, so every link of the run loses and duplicates,
including the node's and the console-to-console links; nothing else changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mmteleop.console.agent.book import GhostBasis
from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.config import Scenario, parse_scenario
from mmteleop.scenarios.scoring.budget import audit_run
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.scoring.oracle import Fate
from mmteleop.scenarios.virtual.runner import VirtualRun


def _probability(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise ConfigError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


def with_loss(
    sc: Scenario,
    loss: float,
    duplicate: float = 0.0,
    *,
    copies: int | None = None,
    outages: list[dict[str, Any]] | None = None,
) -> Scenario:
    """``sc`` with ``loss`` and ``duplicate`` on every link.

    Args:
        sc: the scenario.
        loss: probability that a message is lost, on every link.
        duplicate: probability that a delivered message arrives twice, on every link.
        copies: the method's ``copies`` (``None``: the scenario's own).
        outages: ``[[links.outages]]`` entries to add.

    Raises:
        ConfigError: a probability out of [0, 1], or a bad ``copies`` or outage.
    """
    loss, duplicate = _probability("loss", loss), _probability("duplicate", duplicate)
    data = sc.model_dump(mode="json", exclude_unset=True)
    links = data.setdefault("links", {})
    specs = [links.setdefault("default", {})]
    if links.get("node") is not None:
        specs.append(links["node"])
    specs += list(links.get("pairs", {}).values())
    for spec in specs:
        spec["loss"], spec["duplicate"] = loss, duplicate
    if copies is not None:
        data.setdefault("method", {})["copies"] = copies
    if outages:
        links["outages"] = [*links.get("outages", []), *outages]
    suffix = f"loss {loss:g}, dup {duplicate:g}, copies {copies or sc.method.copies}"
    return parse_scenario(data, source=f"{sc.name} ({suffix})")


@dataclass(frozen=True)
class LossPoint:
    """One run on lossy links, scored (docs/method.md, "Real links").

    Attributes:
        scenario: the scenario's name.
        loss: loss probability on every link.
        duplicate: duplication probability on every link.
        copies: the method's ``copies``.
        consoles: the consoles judged (fixed by the caller, e.g. ``R <= 1`` without loss).
        e_abs_mdeg: worst console's time-mean ``|E|`` [mdeg].
        e_ma_worst_mdeg: worst period mean ``|E|`` of any judged console [mdeg].
        e_p_mdeg: worst judged console's peak ``|E|`` [mdeg].
        off_ticks: share of command ticks run otherwise than commanded (lost, refused
            or unlike the console's book), worst judged console.
        known: smallest share of samples whose ghost rests on known commands.
        msgs_per_s: messages sent per second, copies included.
        bytes_per_s: bytes (JSON text of each message) sent per second.
        r: the judged consoles' ``R``.
        known_each: each judged console's share of samples on known commands.
    """

    scenario: str
    loss: float
    duplicate: float
    copies: int
    consoles: tuple[str, ...]
    e_abs_mdeg: float
    e_ma_worst_mdeg: float
    e_p_mdeg: float
    off_ticks: float
    known: float
    msgs_per_s: float
    bytes_per_s: float
    r: tuple[float | None, ...] = ()
    known_each: tuple[float, ...] = ()

    def known_drop(self, ideal: LossPoint) -> float:
        """The largest fall of any judged console's share on known commands against
        ``ideal`` (the same run without loss, same consoles) [share, not points]."""
        mine = dict(zip(self.consoles, self.known_each, strict=True))
        return max(
            (
                k - mine[c]
                for c, k in zip(ideal.consoles, ideal.known_each, strict=True)
                if c in mine
            ),
            default=0.0,
        )


def run_point(
    sc: Scenario,
    loss: float,
    duplicate: float,
    *,
    copies: int,
    duration_s: float,
    seed: int | None = None,
    consoles: tuple[str, ...] | None = None,
    outages: list[dict[str, Any]] | None = None,
) -> LossPoint:
    """Run ``sc`` with ``loss`` and ``duplicate`` on every link and score it.

    ``consoles``: the consoles judged (default: every console).
    """
    lossy = with_loss(sc, loss, duplicate, copies=copies, outages=outages)
    return _score(sc.name, lossy, loss, duplicate, copies, duration_s, seed, consoles)


def ideal_point(sc: Scenario, *, duration_s: float, seed: int | None = None) -> LossPoint:
    """``sc`` on ideal links with ``copies = 1`` (today's protocol), judged on the
    consoles with ``R <= 1`` in this very run: the set every lossy run is judged on,
    fixed before loss is added (docs/method.md, "Real links")."""
    lossy = with_loss(sc, 0.0, 0.0, copies=1)
    return _score(sc.name, lossy, 0.0, 0.0, 1, duration_s, seed, None, r_max=1.0)


def _score(
    name: str,
    lossy: Scenario,
    loss: float,
    duplicate: float,
    copies: int,
    duration_s: float,
    seed: int | None,
    consoles: tuple[str, ...] | None,
    *,
    r_max: float | None = None,
) -> LossPoint:
    run = VirtualRun(lossy, duration_s=duration_s, seed=seed, audit=True, record_messages=True)
    trace = run.run().freeze()
    metrics = compute_metrics(trace)
    audit = audit_run(run, trace)
    judged = consoles if consoles is not None else tuple(lossy.console_ids)
    if r_max is not None:
        judged = tuple(
            c.console
            for c in metrics.consoles
            if c.console in judged and (c.r is None or c.r <= r_max)
        )
    rows = [c for c in metrics.consoles if c.console in judged]
    off, known, each = 0.0, 1.0, []
    for cid in judged:
        a = audit.console(cid)
        total = sum(a.fates.values())
        bad = sum(a.fates.get(f, 0) for f in (Fate.LOST, Fate.REFUSED, Fate.MISMATCH))
        off = max(off, bad / total if total else 0.0)
        each.append(a.basis.get(GhostBasis.KNOWN, 0.0))
        known = min(known, each[-1])
    sent = run.sent or []
    n_bytes = sum(len(msg.model_dump_json()) for _, _, _, msg in sent)
    span = run.duration_s
    return LossPoint(
        scenario=name,
        loss=loss,
        duplicate=duplicate,
        copies=copies,
        consoles=judged,
        e_abs_mdeg=max((c.e_abs_mdeg or 0.0 for c in rows), default=math.nan),
        e_ma_worst_mdeg=max(
            (x for c in rows for x in c.e_ma_abs_mdeg if x is not None), default=math.nan
        ),
        e_p_mdeg=max((c.e_p_mdeg or 0.0 for c in rows), default=math.nan),
        off_ticks=off,
        known=known,
        msgs_per_s=len(sent) / span,
        bytes_per_s=n_bytes / span,
        r=tuple(c.r for c in rows),
        known_each=tuple(each),
    )

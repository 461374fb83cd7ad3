"""Behaviour through a 60 s outage, in virtual time (issue "Real links"; docs/method.md).

Group 4's delays and operators, the method's redundancy on (``copies = 3``), 300 s so
each sub-task window lasts 100 s; the outage is [15, 75) s inside window 1, whose
primary is c1 (c2, c3 auxiliaries). Bounds come from the links' specs (their largest
delay), the lease and the spec's 1.5x, not from today's output.
"""

from __future__ import annotations

from typing import Any

import pytest

from mmteleop.console.agent.book import Basis, GhostBasis
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun

pytestmark = pytest.mark.slow

DURATION_S = 300.0
T0, T1 = 15.0, 75.0
WINDOW_END = 100.0  # [s] the outage


def _run(
    outages: list[dict[str, Any]],
) -> tuple[VirtualRun, dict[str, list[tuple[float, Basis, str]]]]:
    sc = with_loss(load_scenario(resolve_scenario("paper/group4")), 0.0, copies=3, outages=outages)
    run = VirtualRun(sc, duration_s=DURATION_S, audit=True)
    seen: dict[str, list[tuple[float, Basis, str]]] = {c: [] for c in run.consoles}
    record = run._record

    def spy(now: float) -> None:  # the ghost's basis and the permission, every sample
        record(now)
        for cid, agent in run.consoles.items():
            seen[cid].append((now, agent.basis(now), agent.permission.state.value))

    run._record = spy  # type: ignore[method-assign]
    run.run()
    return run, seen


@pytest.fixture(scope="module")
def reference() -> VirtualRun:
    return _run([])[0]


def _periods(run: VirtualRun) -> dict[str, tuple[float | None, ...]]:
    metrics = compute_metrics(run.trace.freeze())
    return {c.console: c.e_ma_abs_mdeg for c in metrics.consoles}


def _bound(run: VirtualRun, src: str, dst: str) -> float:
    return run.links.spec(src, dst).bounds_s[1]


def test_an_auxiliary_dark_for_60_s(reference: VirtualRun) -> None:
    """c3 (auxiliary) loses every link for 60 s; its messages are held (TCP-like).

    The others' per-period errors stay within 1.5x of the run without the outage; c3's
    ghost says since when it knows nothing; after the return its delay estimates are
    at the links' level (a held burst is not a delay) and it commands again, unasked.
    """
    run, seen = _run([{"party": "c3", "t0_s": T0, "t1_s": T1, "mode": "hold"}])
    ref, got = _periods(reference), _periods(run)
    for cid in ("c1", "c2"):
        for a, b in zip(got[cid], ref[cid], strict=True):
            assert a is not None and b is not None and a <= 1.5 * b, (cid, got[cid], ref[cid])
    dark = [b for t, b, _ in seen["c3"] if T0 + 15.0 <= t < T1]
    assert dark and all(b.kind is not GhostBasis.KNOWN for b in dark)
    assert all(b.since_s is not None and b.since_s <= T0 + 1.0 for b in dark)
    c3 = run.consoles["c3"].delays
    for src, dst in (("c3", "g1"), ("g1", "c3"), ("c3", "c1"), ("c3", "c2")):
        stat = c3.stat(src, dst)
        assert stat is not None and stat.estimate_s <= _bound(run, src, dst) + 1e-9, (src, dst)
    assert c3.held("c3", "g1") > 0  # the burst was there, and was not taken as delay
    assert any(t > T1 and p == "holding" for t, _, p in seen["c3"] if t < WINDOW_END)


def test_the_primarys_uplink_dark_for_60_s() -> None:
    """c1 -> g1 is dark for 60 s (held). The arm runs what it has, then holds; nothing
    planned before the outage runs late after it; the group commands again within one
    loop delay plus the lease after the link returns. The node does not hand the
    primary role on (docs/method.md, "Real links")."""
    run, _ = _run([{"link": "c1->g1", "t0_s": T0, "t1_s": T1, "mode": "hold"}])
    remote = run.remotes["g1"]
    assert remote.audit is not None
    dt = remote.plant.dt
    for tick, sp in remote.audit.applied:
        assert sp.t_r <= sp.t_e and tick * dt - sp.t_e < dt + 1e-9  # never late
    during = [sp for _, sp in remote.audit.applied if T0 + _bound(run, "c1", "g1") < sp.t_r < T1]
    assert not during  # nothing reached the arm while dark: it ran what it had, then held
    loop = _bound(run, "c1", "g1") + _bound(run, "g1", "c1")
    again = [sp.t_r for _, sp in remote.audit.applied if sp.t_r >= T1]
    assert again and min(again) <= T1 + loop + run.scenario.method.lease_s
    assert all(sp.origin == "c1" for _, sp in remote.audit.applied if sp.t_e < WINDOW_END)


def test_a_consoles_downlink_dark_for_60_s() -> None:
    """Everything to c1 (the primary, holding) is dropped for 60 s. It gives its grant
    back once the node has been silent for a lease; its ghost rests on known commands
    only where the arm ran nothing else; after the return it asks and commands again."""
    links = [f"{src}->c1" for src in ("S", "g1", "c2", "c3")]
    run, seen = _run([{"link": k, "t0_s": T0, "t1_s": T1} for k in links])
    lease = run.scenario.method.lease_s
    c1 = run.consoles["c1"]
    assert c1.dark_releases >= 1
    holding = [t for t, _, p in seen["c1"] if T0 <= t < T1 and p == "holding"]
    assert holding and max(holding) <= T0 + lease + 1.0
    # Honest: where the ghost still rests on known commands, the arm ran nothing else
    # (c1 was the group's only source of commands: after its release the arm holds).
    remote = run.remotes["g1"]
    assert remote.audit is not None
    ran = [sp.t_e for _, sp in remote.audit.applied]
    late = [(t, b) for t, b, _ in seen["c1"] if T0 + lease + 5.0 <= t < T1]
    assert late
    for t, b in late:
        if b.kind is GhostBasis.KNOWN:
            assert b.known_until_s is not None
            assert not [te for te in ran if b.known_until_s + 1e-9 < te <= t], t
        else:
            assert b.since_s is not None and b.since_s <= t
    assert any(t > T1 and p == "holding" for t, _, p in seen["c1"] if t < WINDOW_END)

"""The ghost says when its information is incomplete (issue "Real links"; docs/method.md,
"Real links"), in virtual time.

Group 4's delays and operators with the method's redundancy on (``copies = 3``),
shortened to 150 s (windows of 50 s) under loss and to 90 s for the outages:

* at 20 % loss and 1 % duplicates on every link, whenever a console's information is
  incomplete by the ground truth of the run (the arm's log of what ran and the
  console's journal of what it held, as the audit's oracle keeps them), its status
  says so;
* an auxiliary dark for 60 s: its status names the time after which it has known
  nothing of the arm, and its ghost is drawn as uncertain;
* a console's downlink dark: its ghost degrades honestly (says so, drawn uncertain).

Bounds come from the links' specs (their largest delay) and the sample period, not
from today's output.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np
import pytest

from mmteleop.console.agent import information
from mmteleop.console.agent.book import Held
from mmteleop.console.agent.information import Information
from mmteleop.console.app.scene import GHOST_STYLE, ghost_style
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.virtual.runner import VirtualRun

pytestmark = pytest.mark.slow

T0, T1 = 15.0, 75.0  # [s] the outage
DRAWN: dict[int, dict[str, list[tuple[float, Any]]]] = {}  # run -> console -> ghost style


def _run(
    loss: float, duplicate: float, duration_s: float, outages: list[dict[str, Any]] | None = None
) -> tuple[VirtualRun, dict[str, list[tuple[float, Information]]]]:
    sc = load_scenario(resolve_scenario("paper/group4")).with_duration(duration_s)
    sc = with_loss(sc, loss, duplicate, copies=3, outages=outages)
    run = VirtualRun(sc, audit=True)
    seen: dict[str, list[tuple[float, Information]]] = {c: [] for c in run.consoles}
    drawn = DRAWN[id(run)] = {c: [] for c in run.consoles}
    record = run._record

    def spy(now: float) -> None:  # what each console's status says, every sample
        record(now)
        for cid, agent in run.consoles.items():
            info = information.of_agent(agent, now)
            seen[cid].append((now, info))
            drawn[cid].append((now, ghost_style(agent.basis(now).kind.value, info.complete)))

    run._record = spy  # type: ignore[method-assign]
    run.run()
    return run, seen


def _incomplete_by_truth(run: VirtualRun, cid: str) -> list[tuple[float, int]]:
    """Recorded times at which ``cid``'s information was incomplete by the ground truth,
    with the first tick it lacked: a tick between its ghost's measurement and now at
    which the arm ran a command the console did not hold at that time (nothing, a
    stand-in, another command, or its own where a shared one won), or at which it held
    a stand-in where nothing ran."""
    period = run.scenario.method.command_period_s
    agent = run.consoles[cid]
    journal: dict[tuple[str, int], list[Any]] = defaultdict(list)
    for e in agent.book.journal or []:
        journal[(e.obj, e.tick)].append(e)
    ran: dict[str, dict[int, Any]] = {}
    for g, remote in run.remotes.items():
        assert remote.audit is not None
        dt = remote.plant.dt
        ran[g] = {round(sp.t_e / period): (tick * dt, sp) for tick, sp in remote.audit.applied}

    def held_at(obj: str, k: int, t: float) -> Any:
        last = None
        for e in journal.get((obj, k), []):
            if e.t <= t + 1e-12:
                last = e
        return None if last is None or last.held is None else last

    out = []
    for rec in run.ghost_log[cid]:
        if rec.t_m is None:
            continue
        t = rec.t
        for k in range(math.floor(rec.t_m / period + 1e-9) + 1, math.floor(t / period + 1e-9) + 1):
            r = ran[rec.obj].get(k)
            e = held_at(rec.obj, k, t)
            if r is None or r[0] > t + 1e-12:
                lacks = e is not None and e.held is Held.GUESS
            else:
                sp = r[1]
                lacks = (
                    e is None
                    or e.held is Held.GUESS
                    or (e.held is Held.OWN and sp.priority > 0)
                    or float(np.max(np.abs(np.asarray(e.q) - np.asarray(sp.q)))) > 1e-12
                )
            if lacks:
                out.append((t, k))
                break
    return out


def test_at_20_percent_loss_the_status_says_whenever_information_is_incomplete() -> None:
    run, seen = _run(0.20, 0.01, 150.0)
    assert run.stats.lost > 0
    truth_total = flagged_total = 0
    for cid in run.consoles:
        said = {t: info for t, info in seen[cid]}
        truth = _incomplete_by_truth(run, cid)
        truth_total += len(truth)
        for t, k in truth:
            info = said[t]
            assert not info.complete, (cid, t, k, info)
            assert info.since_s is not None and info.since_s <= t
            assert info.describe().startswith("**information incomplete** since"), info
        flagged_total += sum(not i.complete for _, i in seen[cid])
    assert truth_total > 0  # the loss did leave consoles without what ran
    assert flagged_total >= truth_total


def test_an_auxiliary_dark_for_60_s_says_since_when_it_knows_nothing() -> None:
    """c3 (auxiliary) loses every link for [15, 75) s. Once the sample after its newest
    one is overdue (its measurement, a sample period and its downlink estimate, which
    is at most the link's largest delay), its status says its information is incomplete
    since then, names the measurement time after which it knows nothing (before the
    outage), and its ghost is drawn as uncertain."""
    run, seen = _run(0.0, 0.0, 90.0, [{"party": "c3", "t0_s": T0, "t1_s": T1, "mode": "drop"}])
    dt_s = run.scenario.method.sample_period_s
    worst_down = run.links.spec("g1", "c3").bounds_s[1]
    late = T0 + dt_s + worst_down  # by then a sample is overdue, whatever the estimate
    dark = [(t, i) for t, i in seen["c3"] if late < t < T1]
    assert dark
    for t, info in dark:
        assert not info.complete and info.t_m is not None and info.t_m < T0, (t, info)
        assert info.overdue_since_s is not None and info.overdue_since_s <= late + 1e-9
        assert f"nothing measured of g1 after {info.t_m:.1f} s" in info.describe()
    styles = [s for t, s in DRAWN[id(run)]["c3"] if late < t < T1]
    assert styles and GHOST_STYLE["known"] not in styles  # drawn as uncertain throughout


def test_a_consoles_downlink_dark_degrades_its_ghost_honestly() -> None:
    """Everything to c1 (the primary of window 1) is dropped for [15, 75) s. Once a
    sample is overdue (as above), its status says its information is incomplete, naming
    a measurement before the outage, and its ghost is drawn as uncertain, to the end of
    the outage."""
    links = [{"link": f"{src}->c1", "t0_s": T0, "t1_s": T1} for src in ("S", "g1", "c2", "c3")]
    run, seen = _run(0.0, 0.0, 90.0, links)
    late = T0 + run.scenario.method.sample_period_s + run.links.spec("g1", "c1").bounds_s[1]
    dark = [(t, i) for t, i in seen["c1"] if late < t < T1]
    assert dark
    for t, info in dark:
        assert not info.complete and info.t_m is not None and info.t_m < T0, (t, info)
        assert info.overdue_since_s is not None and info.overdue_since_s <= late + 1e-9
        assert info.describe().startswith("**information incomplete** since"), info
    styles = [s for t, s in DRAWN[id(run)]["c1"] if late < t < T1]
    assert styles and GHOST_STYLE["known"] not in styles

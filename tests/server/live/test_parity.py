"""Live is the same method as virtual time (issue 12, item 10).

The live engine (node, arms, emulated links, session log) runs under the project's
virtual clock with the scripted console agents attached as sockets: every message
to a console leaves the engine as the JSON frame a socket would carry and is
decoded again, every message from a console enters through ``ingress`` after the
same guard a socket's frame passes. On the paper's group-4 scenario shortened to
150 s (same seed; windows of 50 s, long enough for its 15 s delays) the metrics
equal those of the virtual-time runner, for node and primary (MM/SS system mode)
arbitration.

Why equality can be exact here: both runtimes process the same events at the same
times in the same order (time, then scheduling order), each link draws from its
own seeded stream, and JSON keeps every float exactly. What differs is *when* the
arms are stepped (the engine every 10 ms as well): the plant runs in fixed 1 ms
ticks whatever the steps, so the state is the same; only an execution report
(``t'_E``) leaves up to 10 ms earlier, on a random-walk link whose delay is a
function of time (no draw consumed), and in MM/SS groups the console keeps it
only for bookkeeping, not for predicting or planning.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.scenarios.schema.config import (
    Scenario,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)
from mmteleop.scenarios.schema.trace import ConsoleSample, Trace
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.sessionlog import SessionLog
from tests.server.live.inprocess import InProcessConsoles

pytestmark = pytest.mark.slow

DURATION_S = 150.0
RECORD_S = 0.25  # the runner's default recording period


def _scenario(arbiter: str) -> Scenario:
    sc = load_scenario(resolve_scenario("paper/group4")).with_duration(DURATION_S)
    data = sc.model_dump(mode="json", exclude_unset=True)
    data.setdefault("method", {})["arbiter"] = arbiter
    return parse_scenario(data, source=f"group4 {arbiter} {DURATION_S} s")


def _live(sc: Scenario, log_path: Path) -> tuple[Trace, dict[str, dict[str, int]], int]:
    """The live engine and agents under a virtual clock; records as VirtualRun does."""
    log = SessionLog(log_path)
    eng = LiveEngine(sc, log)
    consoles = InProcessConsoles(eng, sc, checked=True)
    agents = consoles.agents
    object_ids = list(sc.object_ids)
    trace = Trace(sc.name, sc.seed, sc.duration_s, list(sc.console_ids), object_ids)
    trace.set_periods(
        [(st.t_start, st.t_end, (st.primaries or {}).get(object_ids[0])) for st in sc.subtasks],
        sorted(t for st in sc.subtasks for t in st.starts),
    )
    for a in agents.values():
        a.arrival_grid_s = RECORD_S
    next_delay = 0.0

    def record(t: float) -> None:
        nonlocal next_delay
        eng.run_arms_to(t)  # as the runner's record: run the arms to t
        truth = {g: np.array(r.plant.q) for g, r in eng.remotes.items()}
        samples = {}
        for c, a in agents.items():
            obj = a.object_id
            if obj is None:
                samples[c] = ConsoleSample(None, None, None, None)
                continue
            last = a.latest.get(obj)
            samples[c] = ConsoleSample(obj, a.predicted_now(t),
                                       None if last is None else np.asarray(last.q),
                                       a.predicted_now(t, shadow=True))  # fmt: skip
            a.arrivals.clear()
        trace.add_sample(t, truth, samples)
        if t >= next_delay:
            next_delay = t + 1.0
            for c, a in agents.items():
                _record_delays(trace, c, a, t)

    n_rec = int(sc.duration_s / RECORD_S + 1e-9) + 1
    consoles.run(sc.duration_s, at=[k * RECORD_S for k in range(n_rec)], each=record)
    counts = {
        c: {k: getattr(a.counts, k) for k in ("sent", "fused", "rejected", "late")}
        for c, a in agents.items()
    }
    for c, a in agents.items():
        for name in ("sent", "rejected", "fused", "late"):
            trace.add_count(c, name, getattr(a.counts, name))
        for aux, n in a.aux_late.items():
            trace.add_count(aux, "late", n)
    log.close()
    return trace, counts, consoles.refused


def _record_delays(trace: Trace, cid: str, c: Any, now: float) -> None:
    """What VirtualRun._record_delays records (the delay ratio R comes from it)."""
    obj, g = c.object_id, c.group
    if obj is None or g is None:
        return
    up, down = c.delays.stat(cid, obj), c.delays.stat(obj, cid)
    peers = [c.delays.stat(cid, k) for k in g.consoles if k != cid]
    if up is None or down is None or (peers and any(p is None for p in peers)):
        return
    tau_c = float(np.mean([p.mean_s for p in peers if p is not None])) if peers else 0.0
    trace.add_delay(cid, now, tau_c, up.mean_s, down.mean_s)


@pytest.mark.parametrize("arbiter", ["node", "primary"])
def test_the_live_engine_scores_like_the_virtual_runner(arbiter: str, tmp_path: Path) -> None:
    sc = _scenario(arbiter)
    run = VirtualRun(sc)
    v_trace = run.run()
    l_trace, counts, refused = _live(sc, tmp_path / "live.sqlite")
    assert refused == 0  # the guard let every message of the method through
    v = compute_metrics(v_trace.freeze())
    lv = compute_metrics(l_trace.freeze())
    for mv, ml in zip(v.consoles, lv.consoles, strict=True):
        assert asdict(ml) == asdict(mv), ml.console
    for c, agent in run.consoles.items():
        assert counts[c]["sent"] == agent.counts.sent > 0, c
        assert counts[c]["fused"] == agent.counts.fused, c
    assert sum(cnt["fused"] for cnt in counts.values()) > 0  # fusion happened
    vt, lt = v_trace.freeze(), l_trace.freeze()
    for c in sc.console_ids:
        np.testing.assert_array_equal(lt.console(c).q_hat_rad, vt.console(c).q_hat_rad)

"""Live parity with loss, duplicates and an outage (docs/method.md, "Real links").

The live engine under the virtual clock gives exactly the virtual runner's metrics
for the same seed, as ``test_parity`` shows on ideal links, here with 5 % loss and
2 % duplicates on every link, the method's redundancy on and a 30 s hold outage of
an auxiliary: both runtimes build their links from the same table, and every link
draws from its own seeded streams in the order its messages are sent.

That order is why the live engine does not resend the group table to a console
that connects while the node's own copies to it are on their way: the in-process
consoles connect at 0 s, when the node's first table is in flight, and the resend
took one more draw of the node -> console link's loss stream than the virtual
runner does, so every later loss of that link fell on another message (the delay
ratio ``R`` differed by up to 0.3 % from about 90 s on). Every metric, ``R``
included, the counts and every ghost sample are now equal bit for bit.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun
from tests.server.live.test_parity import _live, _scenario

pytestmark = pytest.mark.slow


def test_the_live_engine_scores_like_the_virtual_runner_on_lossy_links(tmp_path: Path) -> None:
    outage = [{"party": "c3", "t0_s": 20.0, "t1_s": 50.0, "mode": "hold"}]
    sc = with_loss(_scenario("node"), 0.05, 0.02, copies=3, outages=outage)
    run = VirtualRun(sc)
    v_trace = run.run()
    assert run.stats.lost > 0  # the links did lose
    l_trace, counts, refused = _live(sc, tmp_path / "live.sqlite")
    assert refused == 0
    v = compute_metrics(v_trace.freeze())
    lv = compute_metrics(l_trace.freeze())
    for mv, ml in zip(v.consoles, lv.consoles, strict=True):
        assert asdict(ml) == asdict(mv), ml.console
    for c, agent in run.consoles.items():
        assert counts[c]["sent"] == agent.counts.sent > 0, c
        assert counts[c]["fused"] == agent.counts.fused, c
    vt, lt = v_trace.freeze(), l_trace.freeze()
    for c in sc.console_ids:
        np.testing.assert_array_equal(lt.console(c).q_hat_rad, vt.console(c).q_hat_rad)

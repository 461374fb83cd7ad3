"""A primary's own ticks that its fused stream already passed do not stay in its book.

docs/method.md, "Real links". An auxiliary's tick is forwarded at its fusion deadline
(``t_e`` minus the reach to the arm and every auxiliary) even when the primary has
not yet planned its own earlier ticks, which it plans only ``tau_T`` ahead (Eq. 23).
The primary's own plan for those earlier ticks is then skipped: nothing runs at them
and the arm holds. A primary that kept them as stand-ins showed the arm moving: in
group 1 with 5 % loss and 2 % duplicates (seed 11, 150 s) three such ticks gave a
1.56 deg peak where the rest of the run stays within a few mdeg.
"""

from __future__ import annotations

import pytest

from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.budget import audit_run
from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.scoring.oracle import Fate
from mmteleop.scenarios.virtual.runner import VirtualRun

pytestmark = pytest.mark.slow

AIM_MDEG = 50.0  # the aim for E_p on lossy links: twice the paper's flat runs


def test_no_console_holds_a_stand_in_for_a_tick_that_never_runs() -> None:
    sc = with_loss(load_scenario(resolve_scenario("paper/group1")), 0.05, 0.02, copies=3)
    run = VirtualRun(sc, duration_s=150.0, seed=11, audit=True)
    trace = run.run().freeze()
    audit = audit_run(run, trace)
    for cid in sc.console_ids:
        assert audit.console(cid).fates.get(Fate.GUESSED, 0) == 0, cid
    for row in compute_metrics(trace).consoles:
        assert row.e_p_mdeg is not None and row.e_p_mdeg <= AIM_MDEG, row.console

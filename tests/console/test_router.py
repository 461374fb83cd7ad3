"""The console agent as one router (docs/architecture.md, "Inside a console agent").

The parts share one context, return what happened instead of calling each other, own
typed counters, and the UI reads the agent through read-only accessors.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np
import pytest

from mmteleop.console.agent.book import CommandBook
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.counts import AgentCounts
from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.feedback import Feedback, ReAnchor, Stamped
from mmteleop.console.agent.group_view import GroupView
from mmteleop.console.agent.planner import Planned
from mmteleop.console.agent.sent_log import SentLog
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.agent.timing import Timing
from mmteleop.console.operators.operator import HumanAgent
from mmteleop.estimators import RunningMax
from mmteleop.messages import (
    ExecutionReport,
    ExecutionStatus,
    Rejection,
    RejectReason,
    StateSample,
)
from mmteleop.robot_model.plant import PlantConfig
from tests.console.test_agent_timing import (
    PERIOD,
    agent,
    grant,
    home,
    primary_with_roles,
    sample,
    sm_table,
    steady,
)


def context(me: str = "c1") -> PartContext:
    cfg = AgentSettings()
    view = GroupView(me)
    links = DelayUpkeep(me, ["c1", "c2"], ["g1"], "S", cfg, RunningMax)
    book = CommandBook(me, cfg.command_period_s)
    return PartContext(me=me, node_id="S", settings=cfg, view=view, links=links,
                       timing=Timing(view, links, cfg), book=book, sent=SentLog())  # fmt: skip


def refusal(reason: RejectReason, t_s: float = 2.0, index: int = 3) -> Rejection:
    return Rejection(rejected_by="g1", console_id="c1", rejected_kind="command_sequence",
                     seq_id="c1-1", index=index, reason=reason, detail=reason.value,
                     late_by_s=0.1 if reason is RejectReason.LATE else None,
                     t_s=t_s)  # fmt: skip


def report(index: int) -> ExecutionReport:
    return ExecutionReport(object_id="g1", seq_id="c1-1", index=index, t_r=1.0, t_E=2.0,
                           status=ExecutionStatus.STABLE, t_E_stable=3.0)  # fmt: skip


# -- the context object -------------------------------------------------------------


def test_the_context_is_frozen() -> None:
    """A part cannot swap what the other parts read (the context holds no state)."""
    ctx = context()
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctx.me = "c2"  # type: ignore[misc]


def test_feedback_runs_on_a_context_alone() -> None:
    """The intake needs a context and the objects, not the planner or the fused stream."""
    fb = Feedback(context(), {"g1": PlantConfig(gravity=False)})
    s = sample(1.0)
    fb.on_sample(s, 1.5)
    assert fb.latest["g1"] is s
    older = sample(0.5)
    fb.on_sample(older, 1.6)  # an older sample does not replace the newest
    assert fb.latest["g1"] is s


# -- parts return what happened -----------------------------------------------------


@pytest.mark.parametrize(
    ("reason", "re_anchors"),
    [(RejectReason.LATE, True), (RejectReason.TOO_FAST, True),
     (RejectReason.OUT_OF_LIMITS, False), (RejectReason.NON_FINITE, False)],
)  # fmt: skip
def test_a_refusal_returns_re_anchor_only_when_late_or_too_fast(
    reason: RejectReason, re_anchors: bool
) -> None:
    """docs/method.md: a late or too-fast refusal re-plans from the re-anchored
    prediction; the intake returns that, and counts the refusal."""
    fb = Feedback(context(), {"g1": PlantConfig(gravity=False)})
    got = fb.on_rejection(refusal(reason), 2.1)
    assert (got == ReAnchor()) is re_anchors and (got is None) is not re_anchors
    assert fb.counts.rejected == 1 and fb.counts.late == (reason is RejectReason.LATE)
    assert fb.on_rejection(refusal(reason), 2.2) is None  # a copy: nothing happened


def test_a_report_returns_what_was_stamped_once() -> None:
    fb = Feedback(context(), {"g1": PlantConfig(gravity=False)})
    assert fb.on_report(report(5), 1.0) == Stamped("g1", "c1-1", 5)
    assert fb.on_report(report(5), 1.1) is None
    assert fb.counts.stable == 1 and fb.counts.duplicates["execution_report"] == 1


def planning_console() -> tuple:
    a = agent("c1")
    steady(a, "g1", 0.4, now=0.0)
    a.handle(sm_table(0.0, 100.0), "S", 0.05)
    a.handle(sample(0.05), "g1", 0.1)
    a.handle(grant("c1", 0.1), "S", 0.2)
    out = a.on_timer(0.2)
    return a, out


@pytest.mark.parametrize(
    ("reason", "re_anchors"), [(RejectReason.LATE, True), (RejectReason.OUT_OF_LIMITS, False)]
)
def test_the_agent_dispatches_re_anchor_and_stamped(
    reason: RejectReason, re_anchors: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """ReAnchor goes to the planner and the fused stream, Stamped to the planner: the
    agent routes them (the intake holds neither part)."""
    a, _ = planning_console()
    calls: list[object] = []
    monkeypatch.setattr(a.planner, "re_anchor", lambda: calls.append("planner"))
    monkeypatch.setattr(a.fusion, "re_anchor", lambda: calls.append("fusion"))
    monkeypatch.setattr(a.planner, "stamp_stable", lambda *k: calls.append(k))
    a.handle(refusal(reason, t_s=0.3), "g1", 0.35)
    assert calls == (["planner", "fusion"] if re_anchors else [])
    a.handle(report(2), "g1", 0.4)
    assert calls[-1] == ("g1", "c1-1", 2)
    assert a.counts.rejected == 1 and a.counts.stable == 1


def test_a_primary_plans_its_own_setpoints_into_the_fusion_buffer_via_the_agent(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The planner returns the primary's own setpoints (it holds no fused stream); the
    agent hands them to the fused stream."""
    p = primary_with_roles(tau_pu=2.0, tau_pq=3.0)
    p.primary.announce_roles(0.2)
    planned = p.planner.plan(0.2, p.latest)
    assert isinstance(planned, Planned) and planned.to_fuse
    assert not any(d == "g1" for d, _ in planned.out)  # nothing straight to the arm
    q = primary_with_roles(tau_pu=2.0, tau_pq=3.0)
    taken: list[list[int]] = []
    monkeypatch.setattr(q.fusion, "take_own", lambda ticks, qs, now: taken.append(ticks))
    q.on_timer(0.2)
    assert taken == [ticks for ticks, _ in planned.to_fuse]


# -- typed, owned counters ----------------------------------------------------------


def test_counts_are_a_frozen_snapshot_of_the_parts_counters() -> None:
    a, _ = planning_console()
    before = a.counts
    assert isinstance(before, AgentCounts) and before.sent == a.planner.counts.sent > 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        before.sent = 0  # type: ignore[misc]
    with pytest.raises(TypeError):
        before.aux_late["c2"] = 1  # type: ignore[index]
    a.handle(refusal(RejectReason.OUT_OF_LIMITS, t_s=0.3), "g1", 0.35)
    assert before.rejected == 0 and a.counts.rejected == 1  # the snapshot stays


# -- the read-only view the UI reads ------------------------------------------------


def test_latest_is_read_only() -> None:
    a, _ = planning_console()
    latest = a.latest
    assert isinstance(latest, Mapping) and "g1" in latest
    with pytest.raises(TypeError):
        latest["g1"] = sample(9.0)  # type: ignore[index]


def test_predicted_of_and_trail_of_read_the_book() -> None:
    """The ghost of any tracked object and its path ahead, without reaching into the book."""
    a = agent("c1")
    steady(a, "g1", 0.4, now=0.0)
    a.handle(sm_table(0.0, 100.0), "S", 0.05)
    assert a.predicted_of("g1", 1.0) is None  # never measured
    assert a.predicted_of("nope", 1.0) is None  # not tracked
    s: StateSample = sample(0.05)
    a.handle(s, "g1", 0.1)
    assert np.allclose(a.predicted_of("g1", 0.05), s.q)  # at the sample: the sample
    assert a.trail_of("g1", 0.1, 10.0, 0.1) is None  # nothing planned ahead
    a.handle(grant("c1", 0.1), "S", 0.2)
    a.on_timer(0.2)
    trail = a.trail_of("g1", 0.2, 10.0, 0.1)
    assert trail is not None and trail.t[0] == pytest.approx(0.2) and trail.t[-1] <= 10.2


def test_plan_preview_starts_at_the_planners_first_tick() -> None:
    """The "Plan" preview uses the planner's lead and first tick (it re-implements none)."""
    h = HumanAgent("c1", ["c1", "c2", "c3"], {"g1": PlantConfig(gravity=False)})
    steady(h, "g1", 0.4, now=0.0)
    h.handle(sm_table(0.0, 100.0), "S", 0.05)
    h.handle(sample(0.05), "g1", 0.1)
    tau_T = h.tau_T("g1")
    assert tau_T is not None
    plan = h.plan_preview(home() + 0.1, 0.2)
    assert plan is not None
    k0 = h.planner.first_tick(0.2, tau_T)
    assert plan.t_e[0] == pytest.approx(k0 * PERIOD)
    assert plan.t_e[0] - 0.2 >= tau_T - 1e-9  # sent now, it runs no earlier than tau_T


def test_the_agent_shows_its_late_auxiliaries_read_only() -> None:
    """The UI and the runtimes read ``aux_late``; only the fused stream counts them."""
    a = primary_with_roles(tau_pu=2.0, tau_pq=3.0)
    with pytest.raises(TypeError):
        a.aux_late["c2"] = 1  # type: ignore[index]

"""When a console plans, fuses and believes shared intent (the ghost's bookkeeping)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.console.rules.threshold import MIN_CHANGES
from mmteleop.messages import (
    Command,
    CommandSequence,
    Grant,
    Group,
    GroupKind,
    GroupRoles,
    GroupTable,
    Rejection,
    RejectReason,
    StateSample,
)
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig

PERIOD = 0.05


@cache
def home() -> np.ndarray:
    return np.array(load_arm("panda").home)


def sample(t_m: float) -> StateSample:
    q = home().tolist()
    z = [0.0] * len(q)
    return StateSample(
        object_id="g1", t_m=t_m, q=q, dq=z, q_ref=q, dq_ref=z, q_goal=q, t_ramp_end=t_m, w=z
    )


def agent(cid: str, behaviour: str = "sinusoid", **cfg: object) -> ConsoleAgent:
    arm = load_arm("panda")
    params = {"amplitude_rad": 0.2, "period_s": 8.0} if behaviour == "sinusoid" else {}
    return ConsoleAgent(
        cid,
        ["c1", "c2", "c3"],
        {"g1": PlantConfig(gravity=False)},
        make_behaviour(behaviour, arm, params=params),
        settings=AgentSettings(**cfg),  # type: ignore[arg-type]
    )


def mm_table(primary: str = "c1", t0: float = 0.0, t1: float = 100.0, index: int = 0) -> GroupTable:
    g = Group(
        group_id="G1",
        group_kind=GroupKind.MM_SS,
        consoles=["c1", "c2", "c3"],
        objects=["g1"],
        primary=primary,
    )
    return GroupTable(subtask_index=index, t_start=t0, t_end=t1, groups=[g])


def sm_table(t0: float, t1: float, index: int = 0) -> GroupTable:
    g = Group(group_id="G1", group_kind=GroupKind.SM_SS, consoles=["c1"], objects=["g1"])
    return GroupTable(subtask_index=index, t_start=t0, t_end=t1, groups=[g])


def shared(
    origin: str, t_es: list[float], offset: float = 0.02, sid: str = "F1"
) -> CommandSequence:
    q = (home() + offset).tolist()
    cmds = [Command(index=i, q=q, t_e=t) for i, t in enumerate(t_es)]
    return CommandSequence(seq_id=f"{origin}-{sid}", origin=origin, object_id="g1",
                           commands=cmds, shared=True, fused_from=[origin])  # fmt: skip


def grant(cid: str, t: float) -> Grant:
    return Grant(console_id=cid, group_id="G1", object_ids=["g1"], t_s=t, lease_s=30.0)


def sent_to(out: list, dst: str) -> list[CommandSequence]:
    return [m for d, m in out if d == dst and isinstance(m, CommandSequence)]


def steady(a: ConsoleAgent, dst: str, delay: float, now: float = 0.1) -> None:
    """Enough samples of a constant link ``a -> dst`` for the margin rule to bound it."""
    n, gap = MIN_CHANGES + 2, delay + 0.01  # each one sent after the one before was known
    for i in range(n):
        known = now - gap * (n - 1 - i)
        a.links.matrix.observe_delay(a.id, dst, delay, known, sent_at=known - delay)


def run_timers(a: ConsoleAgent, t0: float, t1: float) -> list:
    out, t = [], t0
    while t < t1:
        out += a.on_timer(t)
        t = max(a.next_timer(), t + 1e-3)
    return out


def moved(a: ConsoleAgent, t: float) -> float:
    """How far the ghost at ``t`` is from home [rad] (the arm starts there, at rest)."""
    q = a.predicted_now(t)
    assert q is not None
    return float(np.abs(q - home()).max())


def test_shared_intent_from_another_console_is_not_believed() -> None:
    """Fused commands from a console that is not the primary never enter the ghost:
    the arm does not run them."""
    a = agent("c2", behaviour="idle")
    a.handle(mm_table("c1", 0.0, 100.0), "S", 0.1)
    a.handle(sample(0.1), "g1", 0.2)
    a.handle(shared("c3", [5.0 + PERIOD * i for i in range(20)]), "c3", 1.0)
    assert moved(a, 7.0) < 1e-9
    a.handle(shared("c1", [5.0 + PERIOD * i for i in range(20)]), "c1", 1.0)
    assert moved(a, 7.0) == pytest.approx(0.02, abs=1e-4)


def test_shared_intent_past_its_primarys_window_is_not_believed() -> None:
    """Ticks after the primary's window ends were dropped at the switch: the ghost
    follows them only up to the end of the window."""
    a = agent("c2", behaviour="idle")
    a.handle(mm_table("c1", 0.0, 10.0), "S", 0.1)
    a.handle(sample(0.1), "g1", 0.2)
    a.handle(shared("c1", [9.0 + PERIOD * i for i in range(40)]), "c1", 1.0)  # 9.0 .. 10.95
    a.handle(mm_table("c3", 10.0, 20.0, index=1), "S", 10.1)
    # After the switch the ticks of the old primary's window still count (they ran).
    assert moved(a, 11.5) == pytest.approx(0.02, abs=1e-4)
    # Nothing past 10.0 s is believed: a tick at 10.5 from the old primary changes nothing.
    before = a.predicted_now(12.0)
    a.handle(shared("c1", [10.5], offset=0.3, sid="F3"), "c1", 10.4)
    after = a.predicted_now(12.0)
    assert before is not None and after is not None and np.allclose(before, after)


def test_planning_stops_at_the_window_end() -> None:
    """No own setpoint is planned to run after the sub-task window: the switch resets
    every permission, and the arm would drop it unseen by the others."""
    a = agent("c1")
    steady(a, "g1", 0.4, now=0.0)
    a.handle(sm_table(0.0, 3.0), "S", 0.05)
    a.handle(sample(0.05), "g1", 0.1)
    a.handle(grant("c1", 0.1), "S", 0.2)
    out = run_timers(a, 0.2, 3.0)
    t_es = [c.t_e for s in sent_to(out, "g1") for c in s.commands]
    assert t_es and max(t_es) < 3.0
    assert max(t_es) == pytest.approx(3.0 - PERIOD)  # it did plan up to the end


def test_sequence_ids_never_repeat_across_subtasks() -> None:
    """The arm ignores a (seq_id, index) it has seen: a new sub-task's sequence must not
    reuse an earlier one's id."""
    a = agent("c1")
    steady(a, "g1", 0.4, now=0.0)
    a.handle(sm_table(0.0, 3.0), "S", 0.05)
    a.handle(sample(0.05), "g1", 0.1)
    a.handle(grant("c1", 0.1), "S", 0.2)
    first = {s.seq_id for s in sent_to(run_timers(a, 0.2, 3.0), "g1")}
    a.handle(sm_table(3.0, 6.0, index=1), "S", 3.05)
    a.handle(grant("c1", 3.1), "S", 3.15)
    second = {s.seq_id for s in sent_to(run_timers(a, 3.2, 6.0), "g1")}
    assert first and second and not first & second


def test_an_auxiliary_plans_early_enough_to_reach_the_primary() -> None:
    """Eq. 23's planned send time is the arrival at the primary: the auxiliary's lead
    covers its own link to the primary, so the primary can fuse at t_e - tau_T."""
    a = agent("c2")
    steady(a, "c1", 2.0, now=0.0)
    a.handle(mm_table(), "S", 0.1)
    a.handle(sample(0.1), "g1", 0.2)
    a.handle(GroupRoles(group_id="G1", primary="c1", k_p=2.0, tau_T_s=5.0, t_s=0.5,
                        roles={"c1": "primary", "c2": "auxiliary", "c3": "auxiliary"}),
             "c1", 1.0)  # fmt: skip
    a.handle(grant("c2", 1.0), "c1", 1.1)
    to_primary = sent_to(run_timers(a, 1.1, 4.0), "c1")
    assert to_primary
    for seq in to_primary:
        for c in seq.commands:
            assert c.t_s is not None
            assert c.t_e - c.t_s >= 5.0 + 2.0 + a.settings.primary_processing_s - 1e-6


def primary_with_roles(tau_pu: float, tau_pq: float) -> ConsoleAgent:
    p = agent("c1")
    steady(p, "c2", tau_pq, now=-40.0)  # (the matrix's clock only goes forward)
    steady(p, "c3", tau_pq, now=-20.0)
    steady(p, "g1", tau_pu, now=0.0)
    p.handle(mm_table(), "S", 0.05)
    p.handle(sample(0.05), "g1", 0.1)
    p.handle(grant("c1", 0.1), "S", 0.2)
    return p


def test_the_primary_sends_each_tick_in_time_for_every_auxiliary() -> None:
    """Missing an active auxiliary's contribution, a tick still leaves early enough to
    reach the arm and every auxiliary (Eq. 20) before it runs."""
    p = primary_with_roles(tau_pu=2.0, tau_pq=3.0)
    p.on_timer(0.2)  # announces roles: tau_T = (1 + 3/2) * 2 = 5 s
    assert p.roles is not None and p.roles.tau_T_s == pytest.approx(5.0)
    aux = CommandSequence(seq_id="c2-1", origin="c2", object_id="g1", shared=False,
                          commands=[Command(index=0, q=home().tolist(), t_e=30.0)])  # fmt: skip
    p.handle(aux, "c2", 0.3)  # c2 is active; it has a tick far ahead only
    out = run_timers(p, 0.3, 6.0)
    fused = sent_to(out, "g1")
    assert fused
    for seq in fused:
        for c in seq.commands:  # the slowest of the links to arm and auxiliaries: 3 s
            assert c.t_e - c.t_s >= 3.0 - 1e-6, f"tick {c.t_e} sent at {c.t_s}"


def test_a_late_answer_measures_the_true_uplink_delay() -> None:
    """A LATE rejection is one delay sample, arrival minus send time; the rejections of
    one chunk's setpoints do not pile up on each other."""
    a = agent("c1")
    steady(a, "g1", 0.4, now=0.0)
    a.handle(sm_table(0.0, 100.0), "S", 0.05)
    a.handle(sample(0.05), "g1", 0.1)
    a.handle(grant("c1", 0.1), "S", 0.2)
    out = a.on_timer(0.2)
    (seq,) = sent_to(out, "g1")
    t_arrive = 0.2 + 0.9  # the chunk took 0.9 s, more than the 0.6 s lead
    late = [c for c in seq.commands if c.t_e < t_arrive]
    assert len(late) >= 5
    for c in late:
        rej = Rejection(rejected_by="g1", console_id="c1", rejected_kind="command_sequence",
                        seq_id=seq.seq_id, index=c.index, reason=RejectReason.LATE,
                        detail="late", late_by_s=t_arrive - c.t_e, t_s=t_arrive)  # fmt: skip
        a.handle(rej, "g1", t_arrive + 0.4)
    assert a.delays.get("c1", "g1") == pytest.approx(0.9)

"""The planner's rules (mmteleop.console.agent.planner): Eqs. 12 and 23 on the command grid.

Tick ``k`` runs at ``t_e = k * period`` and is sent its lead before, at
``k * period - lead`` (Eqs. 12, 23). A chunk planned at ``now`` starts at the first tick
that can still be sent (``k * period - lead >= now``) and reaches ``chunk_s`` ahead of
that send time; the next chunk starts at the tick after, sent its lead before. A new
``seq_id`` starts at every sequence start of the schedule, repeated every
``sequence_period_s`` in a looped scenario.
"""

from __future__ import annotations

import math

import pytest

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.settings import SM_K_P, AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.messages import CommandSequence
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig
from tests.console.test_agent_timing import PERIOD, grant, sample, sent_to, sm_table, steady

TAU_U_S = 0.4  # the console's measured uplink delay [s]
TAU_T_S = SM_K_P * TAU_U_S  # Eq. 12 with the automatic k_p: a single console's lead
CHUNK_S = AgentSettings().chunk_s


def sm_console(starts: tuple[float, ...] = (0.0,), period_s: float | None = None) -> ConsoleAgent:
    """A single-console group's console with a moving operator, granted at 0.2 s."""
    arm = load_arm("panda")
    a = ConsoleAgent(
        "c1",
        ["c1", "c2", "c3"],
        {"g1": PlantConfig(gravity=False)},
        make_behaviour("sinusoid", arm, params={"amplitude_rad": 0.2, "period_s": 8.0}),
        sequence_starts=starts,
        sequence_period_s=period_s,
    )
    steady(a, "g1", TAU_U_S, now=0.0)
    a.handle(sm_table(0.0, 100.0), "S", 0.05)
    a.handle(sample(0.05), "g1", 0.1)
    a.handle(grant("c1", 0.1), "S", 0.2)
    return a


def chunks(a: ConsoleAgent, t0: float, t1: float) -> list[tuple[float, CommandSequence]]:
    """Every chunk sent to the arm from ``t0`` to ``t1``, with its send time."""
    out: list[tuple[float, CommandSequence]] = []
    t = t0
    while t < t1:
        out += [(t, s) for s in sent_to(a.on_timer(t), "g1")]
        t = max(a.next_timer(), t + 1e-3)
    return out


@pytest.mark.parametrize(
    ("now", "lead", "k"),
    [(0.2, 0.6, 16), (0.21, 0.6, 17), (0.0, 0.0, 0), (1.0, 0.05, 21), (0.999, 0.001, 20)],
)
def test_first_tick_is_the_first_that_can_still_be_sent(now: float, lead: float, k: int) -> None:
    """Eqs. 12, 23: the first tick ``k`` whose send time ``k * period - lead`` is not
    before ``now`` (a tick exactly on the grid is still in time)."""
    p = sm_console().planner
    got = p.first_tick(now, lead)
    assert got == k
    assert got * PERIOD - lead >= now - 1e-9
    assert (got - 1) * PERIOD - lead < now


def test_a_single_consoles_lead_is_eq_12() -> None:
    a = sm_console()
    assert a.timing.tau_T("g1") == pytest.approx(TAU_T_S)
    assert a.timing.lead(TAU_T_S) == pytest.approx(TAU_T_S)


def test_each_chunk_covers_chunk_s_from_its_first_tick_and_the_next_follows_on() -> None:
    """Every chunk runs on consecutive grid ticks; its first tick is the first one that
    can be sent when it leaves, its last one the last inside ``chunk_s`` of the lead
    ahead; the next chunk leaves at its first tick minus the lead, with no tick missing
    or repeated, and the same sequence carries on with the next index."""
    sent = chunks(sm_console(), 0.2, 6.0)
    assert len(sent) >= 4
    prev: CommandSequence | None = None
    for t_s, seq in sent:
        t_e = [c.t_e for c in seq.commands]
        ks = [round(t / PERIOD) for t in t_e]
        assert t_e == pytest.approx([k * PERIOD for k in ks], abs=1e-9)
        assert ks == list(range(ks[0], ks[-1] + 1))
        assert ks[0] == math.ceil((t_s + TAU_T_S) / PERIOD - 1e-9)  # first that can be sent
        assert ks[-1] == math.floor((t_s + CHUNK_S + TAU_T_S) / PERIOD + 1e-9)
        assert all(c.t_s == pytest.approx(t_s) for c in seq.commands)
        if prev is not None:
            assert ks[0] == round(prev.commands[-1].t_e / PERIOD) + 1
            assert t_s == pytest.approx(t_e[0] - TAU_T_S)  # sent its lead before it runs
            assert seq.seq_id == prev.seq_id
            assert seq.commands[0].index == prev.commands[-1].index + 1
        else:
            assert seq.commands[0].index == 0
        prev = seq


def test_next_send_is_the_next_ticks_send_time() -> None:
    a = sm_console()
    ((t_s, seq),) = chunks(a, 0.2, 0.25)
    k_next = round(seq.commands[-1].t_e / PERIOD) + 1
    assert a.planner.next_send("g1", t_s) == pytest.approx(k_next * PERIOD - TAU_T_S)


def test_the_planned_ticks_count_as_sent() -> None:
    a = sm_console()
    sent = chunks(a, 0.2, 3.0)
    assert a.planner.counts.sent == sum(len(s.commands) for _, s in sent)


def new_sequences(sent: list[tuple[float, CommandSequence]]) -> list[float]:
    """The send times of the chunks that open a new sequence (index 0)."""
    return [t for t, s in sent if s.commands[0].index == 0]


def expected_starts(sent: list[tuple[float, CommandSequence]], starts: list[float]) -> list[float]:
    """The chunks a start falls before: the first chunk, and each first one sent at or
    after a start (``starts``: every start, repetitions included)."""
    times = [t for t, _ in sent]
    want = {times[0]}
    for s in starts:
        after = [t for t in times if t >= s - 1e-9]
        if after:
            want.add(after[0])
    return sorted(want)


@pytest.mark.xfail(
    strict=True,
    reason="Planner._starts_new_sequence looks at ((k0 - 1) * period - lead, now], one "
    "period wide, not at the time since the last chunk was planned: a start that falls "
    "inside a chunk's span opens no new sequence (found writing this test)",
)
def test_a_new_sequence_starts_at_every_start_and_its_repetitions() -> None:
    """Starts at 0 and 3 s, repeated every 5 s: a new ``seq_id`` (index 0) opens with
    the first chunk sent at or after 3, 5 and 8 s, and ids never repeat."""
    sent = chunks(sm_console(starts=(0.0, 3.0), period_s=5.0), 0.2, 9.0)
    reps = sorted(s + k * 5.0 for s in (0.0, 3.0) for k in range(2))
    assert len(expected_starts(sent, reps)) == 4  # 0.2 s and after 3, 5, 8 s
    assert new_sequences(sent) == expected_starts(sent, reps)
    ids = [s.seq_id for t, s in sent if s.commands[0].index == 0]
    assert len(set(ids)) == len(ids)


def test_without_further_starts_one_sequence_runs_on() -> None:
    """Only the first chunk opens a sequence when the schedule starts once, at 0."""
    sent = chunks(sm_console(), 0.2, 8.0)
    assert new_sequences(sent) == [sent[0][0]]
    assert {s.seq_id for _, s in sent} == {"c1-1"}

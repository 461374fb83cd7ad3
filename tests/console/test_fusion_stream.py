"""The primary's fused stream (mmteleop.console.agent.fusion_stream): Eqs. 20, 23, 24.

A tick is sent as soon as the primary's own setpoint and every active auxiliary's are
in, and at the latest ``fusion_reach`` before it runs (Eq. 20: it must reach the arm and
every auxiliary in time); ticks go in order. Copies of an auxiliary's setpoints are
ignored, auxiliary setpoints for a tick already sent are late, and the primary's own
setpoints for a tick already sent are skipped and leave its book (nothing runs there).
The stream is driven here directly, on a primary agent's real parts (group 4's shape:
c1 primary, c2 and c3 auxiliaries), with the agent's own timer never run.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.book import Held
from mmteleop.console.agent.fusion_stream import TAKEN_INDICES, TAKEN_KEEP_S
from mmteleop.messages import Command, CommandSequence
from tests.console.test_agent_timing import PERIOD, home, primary_with_roles


def primary() -> tuple[ConsoleAgent, float]:
    """The primary with its roles announced, and its fusion reach [s]."""
    p = primary_with_roles(tau_pu=2.0, tau_pq=3.0)
    p.primary.announce_roles(0.2)
    reach = p.timing.fusion_reach()
    assert reach is not None and reach >= 3.0  # at least the slowest link (Eq. 20)
    return p, reach


def aux(ticks: list[int], sid: str = "c2-1", first: int = 0, dq: float = 0.01) -> CommandSequence:
    q = (home() + dq).tolist()
    cmds = [Command(index=first + i, q=q, t_e=k * PERIOD) for i, k in enumerate(ticks)]
    return CommandSequence(seq_id=sid, origin="c2", object_id="g1", commands=cmds, shared=False)


def own(ticks: list[int], dq: float = 0.0) -> np.ndarray:
    return np.tile(home() + dq, (len(ticks), 1))


def fused(out: list) -> CommandSequence:
    (seq,) = [m for d, m in out if d == "g1"]
    assert isinstance(seq, CommandSequence)
    return seq


def ticks_of(seq: CommandSequence) -> list[int]:
    return [round(c.t_e / PERIOD) for c in seq.commands]


def test_own_ticks_alone_go_at_once_to_the_arm_and_the_group() -> None:
    """No auxiliary heard: the primary's ticks are complete and leave together, as one
    shared sequence to the arm and to the other consoles; one contributor is no fusion."""
    p, _ = primary()
    ks = list(range(200, 210))
    p.fusion.take_own(ks, own(ks), 1.0)
    out = p.fusion.send_ready(1.0)
    seq = fused(out)
    assert ticks_of(seq) == ks and seq.shared and seq.fused_from == ["c1"]
    assert [c.t_e for c in seq.commands] == pytest.approx([k * PERIOD for k in ks])
    assert all(c.t_s == 1.0 for c in seq.commands)
    others = {d for d, m in out if m is seq and d != "g1"}
    assert others  # the shared intent goes on (to the node or the consoles)
    assert p.fusion.counts.fused == 0
    assert p.fusion.send_ready(1.1) == []  # nothing is sent twice


def test_a_tick_waits_for_an_active_auxiliary_until_its_deadline() -> None:
    """c2 is active: ticks it has sent are fused and leave at once; the rest wait, and
    each leaves at ``k * period - reach`` at the latest (Eq. 20), not before."""
    p, reach = primary()
    ks = list(range(200, 210))
    now = 205 * PERIOD - reach - 0.5
    p.fusion.take_aux(aux(ks[:5]), "c2", now)
    p.fusion.take_own(ks, own(ks), now)
    seq = fused(p.fusion.send_ready(now))
    assert ticks_of(seq) == ks[:5] and seq.fused_from == ["c1", "c2"]
    assert p.fusion.counts.fused == 5  # Eq. 24 with two contributors
    deadline = p.fusion.deadline(now)
    assert deadline is not None and deadline == pytest.approx(205 * PERIOD - reach)
    assert p.fusion.send_ready(deadline - 1e-3) == []
    seq = fused(p.fusion.send_ready(deadline))
    assert ticks_of(seq) == [205]  # 206's deadline is one period later
    assert seq.fused_from == ["c1"]
    assert p.fusion.deadline(deadline) == pytest.approx(206 * PERIOD - reach)


def test_fused_ticks_lie_between_the_contributions() -> None:
    """Eq. 24 with equal weights: a tick both sent lies between the two setpoints."""
    p, _ = primary()
    ks = [200, 201]
    p.fusion.take_aux(aux(ks, dq=0.02), "c2", 1.0)
    p.fusion.take_own(ks, own(ks, dq=0.0), 1.0)
    seq = fused(p.fusion.send_ready(1.0))
    for c in seq.commands:
        d = np.asarray(c.q) - home()
        assert (d >= -1e-12).all() and (d <= 0.02 + 1e-12).all()
        assert np.abs(d).max() > 0.0


def test_a_copy_of_an_auxiliarys_chunk_is_ignored_not_late() -> None:
    p, _ = primary()
    ks = list(range(200, 205))
    p.fusion.take_aux(aux(ks), "c2", 1.0)
    p.fusion.take_aux(aux(ks), "c2", 1.1)
    assert p.fusion.counts.duplicates == len(ks)
    assert sum(p.fusion.counts.late.values()) == 0
    p.fusion.take_own(ks, own(ks), 1.2)
    assert ticks_of(fused(p.fusion.send_ready(1.2))) == ks
    p.fusion.take_aux(aux(ks), "c2", 1.3)  # a copy after the send: still not late
    assert p.fusion.counts.duplicates == 2 * len(ks)
    assert sum(p.fusion.counts.late.values()) == 0


def test_an_auxiliary_setpoint_for_a_tick_already_sent_is_late() -> None:
    p, _ = primary()
    ks = list(range(200, 205))
    p.fusion.take_own(ks, own(ks), 1.0)
    p.fusion.send_ready(1.0)
    p.fusion.take_aux(aux([203, 204, 205], sid="c2-2"), "c2", 1.1)
    assert p.fusion.counts.late == {"c2": 2}
    assert p.fusion.counts.duplicates == 0


def test_own_ticks_behind_the_stream_are_skipped_and_leave_the_book() -> None:
    """An auxiliary-only tick forwarded at its deadline passes the primary's own earlier
    ticks: planned later, they are skipped, and their stand-ins leave the book (nothing
    runs there: the arm holds); the ticks after it are buffered and wait as usual."""
    p, reach = primary()
    now = 300 * PERIOD - reach - 0.5
    p.fusion.take_aux(aux([300]), "c2", now)
    assert p.fusion.send_ready(now) == []  # no own tick yet and not at its deadline
    t_dead = 300 * PERIOD - reach
    seq = fused(p.fusion.send_ready(t_dead))
    assert ticks_of(seq) == [300] and seq.fused_from == ["c2"]  # forwarded unchanged
    ks = list(range(295, 306))
    p.book.plan("g1", ks, own(ks), t_dead, sent=False)  # the primary's stand-ins
    assert all(p.book.held("g1", k) is Held.GUESS for k in range(295, 300))
    p.fusion.take_own(ks, own(ks), t_dead)
    assert p.fusion.counts.skipped == 6  # 295 .. 300
    assert all(p.book.held("g1", k) is None for k in range(295, 300))
    assert p.book.held("g1", 300) is Held.SHARED  # what runs there: the forwarded tick
    assert all(p.book.held("g1", k) is Held.GUESS for k in range(301, 306))
    assert p.fusion.send_ready(t_dead) == []  # c2 is active: they wait for its ticks
    assert p.fusion.deadline(t_dead) == pytest.approx(301 * PERIOD - reach)


def test_a_new_table_drops_what_was_buffered() -> None:
    p, _ = primary()
    p.fusion.take_own([200], own([200]), 1.0)
    p.fusion.reset()
    assert p.fusion.deadline(1.0) is None and p.fusion.send_ready(1.0) == []


def test_a_long_auxiliary_sequence_keeps_only_its_latest_indices() -> None:
    """An auxiliary that keeps one sequence going for hours: the copies it may still
    send are of its latest setpoints, so the primary remembers only those (before: every
    index of the sequence, 20 a second for as long as it lasted); a copy of a recent
    chunk is still ignored."""
    p, _ = primary()
    n = 3 * TAKEN_INDICES
    for first in range(0, n, 20):
        p.fusion.take_aux(aux(list(range(100 + first, 120 + first)), first=first), "c2", 1.0)
    (taken,) = p.fusion._taken.values()
    assert len(taken) <= 2 * TAKEN_INDICES + 20
    before = p.fusion.counts.duplicates
    last = list(range(100 + n - 20, 100 + n))
    p.fusion.take_aux(aux(last, first=n - 20), "c2", 1.1)
    assert p.fusion.counts.duplicates == before + 20


def test_auxiliary_sequences_not_heard_of_for_a_while_are_forgotten() -> None:
    """An auxiliary that starts a new sequence every 5 s for an hour: copies of a chunk
    come within a delay spread, so the primary keeps what it took of the sequences
    heard of in the last TAKEN_KEEP_S (before: the last 256 sequences, whatever their
    age, each up to 2 x TAKEN_INDICES setpoints); a copy of the latest one is still
    ignored."""
    p, _ = primary()
    t = 0.0
    for n in range(720):
        t = 5.0 * n
        p.fusion.take_aux(aux([100 + n], sid=f"c2-{n}"), "c2", t)
    assert len(p.fusion._taken) <= TAKEN_KEEP_S / 5.0 + 1
    before = p.fusion.counts.duplicates
    p.fusion.take_aux(aux([100 + 719], sid="c2-719"), "c2", t + 1.0)
    assert p.fusion.counts.duplicates == before + 1

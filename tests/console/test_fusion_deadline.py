"""A primary's fusion deadline never stays in the past while nothing is due to be sent.

Seen in the looped demo (``scripts/up``): at the end of c1's window as primary, an
auxiliary's last tick stayed buffered after the auxiliary fell silent. ``send_ready``
waits only for active auxiliaries and left it, but ``deadline`` still counted it, so
the console's next timer was due at every wake: a busy loop that starved the event loop
every console of ``up`` runs on (they all lost their sockets and Ctrl-C went unheard).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.fusion_stream import FusionStream
from mmteleop.console.agent.settings import AgentSettings

REACH_S = 1.0  # [s] how far ahead of execution the fused stream leaves (Timing.fusion_reach)


def _stream() -> FusionStream:
    cfg = AgentSettings()
    view: Any = SimpleNamespace(object_id="g1", group=SimpleNamespace(consoles=["c1", "c2"]))
    timing: Any = SimpleNamespace(fusion_reach=lambda: REACH_S)
    book: Any = None  # not reached: nothing is fused here
    sent: Any = None
    links: Any = None
    ctx = PartContext(me="c1", node_id="S", settings=cfg, view=view, links=links,
                      timing=timing, book=book, sent=sent)  # fmt: skip
    return FusionStream(ctx, {"c1": 1.0, "c2": 1.0})


def _chunk(t_e: float) -> Any:
    cmd = SimpleNamespace(index=0, t_e=t_e, q=np.zeros(7))
    return SimpleNamespace(seq_id="c2-F1", commands=[cmd])


def test_a_silent_auxiliarys_leftover_tick_sets_no_deadline() -> None:
    fs = _stream()
    cfg = AgentSettings()
    t_e, heard = 599.75, 597.0
    fs.take_aux(_chunk(t_e), "c2", heard)
    # while c2 is active its tick is waited for, and leaves at t_e - reach at the latest
    assert fs.deadline(heard + 0.1) == t_e - REACH_S
    # c2 fell silent: send_ready waits for it no more and sends nothing ...
    late = heard + cfg.active_aux_s + 1.0
    assert late > t_e - REACH_S
    assert fs.send_ready(late) == []
    # ... so no deadline may be due now (the old one, 598.75 s, was due at every wake)
    d = fs.deadline(late)
    assert d is None or d > late

"""The group table on connect (server/live/engine.py, ``LiveEngine.connect``).

A console that connects while the node's own copy of the current table to it is on
its way gets that copy, and no second one: a resend would take a draw of the
node -> console link's seeded loss stream that the virtual runner never takes
(``test_parity_lossy``). A console whose copy was delivered before it connected (a
reconnect) is sent the table again.
"""

from __future__ import annotations

import json
from pathlib import Path

from mmteleop.server.live.app import build_state
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import settings_for


def _tables(box: list[str]) -> list[dict]:
    frames = [json.loads(f) for f in box]
    return [f for f in frames if f.get("msg", {}).get("kind") == "group_table"]


def test_a_table_on_its_way_is_not_sent_twice_and_a_reconnect_gets_it_again(
    tmp_path: Path,
) -> None:
    clock = VirtualClock()
    eng = build_state(settings_for(tmp_path), clock).engine
    first: list[str] = []
    eng.connect("c1", first.append, 0.0)  # the node's first table leaves for every console
    box: list[str] = []
    eng.connect("c2", box.append, 0.0)  # c2's copy is on its way
    clock.advance_to(1.0)
    eng.pump(1.0)
    assert len(_tables(box)) == eng.node.config.copies  # the node's copies only
    again: list[str] = []
    eng.connect("c2", again.append, 1.0)  # a reconnect: its copy was delivered already
    clock.advance_to(2.0)
    eng.pump(2.0)
    assert len(_tables(again)) == 1
    assert _tables(again)[0]["msg"] == _tables(box)[0]["msg"]

"""A primary alone in its MM/SS group plans and sends (``mmteleop scripted`` against
``mmteleop server default`` with c1 and c3 absent).

The primary announces roles and ``tau_T`` (Eqs. 20-22) from its delay estimates; a
member whose link it has not measured is an observer until it is. Before, it waited
for every member's estimate: c2 held the grant for 30 s and sent 0 setpoints.
"""

from __future__ import annotations

from pathlib import Path

from mmteleop.messages import GroupRole
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.sessionlog import SessionLog
from tests.server.live.inprocess import InProcessConsoles


def test_primary_alone_in_the_default_group_commands_the_arm(tmp_path: Path) -> None:
    sc = load_scenario(resolve_scenario("default"))
    log = SessionLog(tmp_path / "lone.sqlite")
    eng = LiveEngine(sc, log)
    consoles = InProcessConsoles(eng, sc)
    for c in ("c1", "c3"):  # only c2 (the first sub-task's primary) is connected
        eng.disconnect(c, consoles.boxes[c].append, 0.0)
        del consoles.agents[c], consoles.boxes[c]
    consoles.run(30.0)
    c2 = consoles.agents["c2"]
    log.close()
    assert c2.holding
    assert c2.roles is not None and c2.roles.primary == "c2"
    assert c2.roles.roles == {
        "c1": GroupRole.OBSERVER,
        "c2": GroupRole.PRIMARY,
        "c3": GroupRole.OBSERVER,
    }
    assert c2.counts.sent > 0
    reread = SessionLog(tmp_path / "lone.sqlite")
    n = reread.count("dir = 'in' AND src = 'c2' AND kind = 'command_sequence'")
    reread.close()
    assert n > 0  # the arm was sent commands

"""Redundant transmission: critical messages go ``copies`` times, the rest once."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.messages import Command, CommandSequence, DelayProbe, Release
from mmteleop.redundancy import CRITICAL_KINDS, check_copies, repeat
from mmteleop.robot_model.executor import Executor
from mmteleop.robot_model.plant import Plant, PlantConfig


def _chunk(q0: list[float] | None = None) -> CommandSequence:
    q = q0 if q0 is not None else np.zeros(7).tolist()
    cmds = [Command(index=i, q=q, t_e=1.0 + 0.05 * i, t_s=0.0) for i in range(4)]
    return CommandSequence(seq_id="c1-1", origin="c1", object_id="g1", commands=cmds, shared=False)


def test_critical_messages_are_repeated_and_the_rest_go_once() -> None:
    probe = DelayProbe(sender="c1", receiver="g1", probe_id=0, t_send=0.0)
    rel = Release(console_id="c1", group_id="G1", t_s=0.0)
    out = repeat([("g1", _chunk()), ("g1", probe), ("S", rel)], 3)
    assert [getattr(m, "kind", None) for _, m in out] == ["command_sequence"] * 3 + [
        "delay_probe"
    ] + ["release"] * 3
    assert repeat(out, 1) is out
    assert {"command_sequence", "permission", "group_table", "rejection"} <= CRITICAL_KINDS


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_bad_copies_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="copies must be an integer >= 1"):
        check_copies(bad)


def test_the_arm_runs_a_repeated_chunk_once() -> None:
    """Three copies of a chunk queue its setpoints once; the copies are counted."""
    plant = Plant(PlantConfig(gravity=False))
    ex = Executor(plant)
    seq = _chunk(np.asarray(plant.q).tolist())
    items = [(c.t_e, c.q) for c in seq.commands]
    first = ex.submit(seq.seq_id, "c1", items, 0.5)
    again = [ex.submit(seq.seq_id, "c1", items, 0.6) for _ in range(2)]
    assert len(first.accepted) == 4 and ex.queued == 4
    assert all(r.accepted == () and r.rejected == () and r.duplicates == 4 for r in again)

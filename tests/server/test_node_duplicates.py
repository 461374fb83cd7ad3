"""Copies of requests and releases change nothing at the node (docs/method.md, "Real links")."""

from __future__ import annotations

from mmteleop.messages import Command, CommandSequence, Grant, OperationRequest, Release
from mmteleop.server.node import MediationNode, NodeConfig
from tests.server.test_node import CONSOLES, OBJECTS, fig2_schedule


def _node() -> MediationNode:
    node = MediationNode(CONSOLES, OBJECTS, fig2_schedule(), NodeConfig(lease_s=5.0))
    node.on_timer(0.0)
    return node


def _request(t: float) -> OperationRequest:
    return OperationRequest(console_id="c1", group_id="G1", object_ids=["g1", "g2"], t_s=t)


def _release(t: float) -> Release:
    return Release(console_id="c1", group_id="G1", t_s=t)


def _group_of_c1(node: MediationNode) -> str:
    assert node.table is not None
    grp = node.table.group_of_console("c1")
    assert grp is not None
    return grp.group_id


def test_a_late_copy_of_a_request_does_not_grant_again_after_the_release() -> None:
    """Request, release; the request's copy arrives after: no grant, nothing held."""
    node = _node()
    assert _group_of_c1(node) == "G1"
    assert any(isinstance(m, Grant) for _, m in node.handle(_request(1.0), "c1", 1.1))
    node.handle(_release(2.0), "c1", 2.1)
    out = node.handle(_request(1.0), "c1", 2.5)  # the copy
    assert not any(isinstance(m, Grant) for _, m in out)
    assert node.zeta()["o"]["c1"] == 0 and node.duplicates == 1


def test_a_late_copy_of_a_release_does_not_end_a_newer_grant() -> None:
    """Request, release, request again (granted); the release's copy arrives: still held."""
    node = _node()
    node.handle(_request(1.0), "c1", 1.1)
    node.handle(_release(2.0), "c1", 2.1)
    node.handle(_request(3.0), "c1", 3.1)
    out = node.handle(_release(2.0), "c1", 3.5)
    assert out == [] and node.zeta()["o"]["c1"] == 1


def test_a_copy_of_a_shared_chunk_is_relayed_once() -> None:
    """Shared intent routed via the node: a copy of a chunk is not relayed again (each
    relay already goes ``copies`` times; relaying copies multiplied them)."""
    node = _node()
    q = [0.0] * 7
    cmds = [Command(index=0, q=q, t_e=5.0, t_s=1.0)]
    seq = CommandSequence(seq_id="c2-F1", origin="c2", object_id="g3", commands=cmds, shared=True)
    assert node.handle(seq, "c2", 1.2) == [("c3", seq)]
    assert node.handle(seq, "c2", 1.3) == []

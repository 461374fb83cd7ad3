"""``method.copies = "auto"`` (the default): redundancy where the links need it."""

from __future__ import annotations

from mmteleop.scenarios.schema.agents import build_node, build_remote
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.schema.config_tables import LOSSY_COPIES
from mmteleop.scenarios.scoring.lossy import with_loss


def _group4():  # type: ignore[no-untyped-def]
    return load_scenario(resolve_scenario("paper/group4"))


def test_ideal_links_send_each_message_once() -> None:
    """The paper's scenarios lose nothing: one copy, so their traces stay as they were."""
    sc = _group4()
    assert sc.method.copies == "auto" and sc.copies == 1
    assert build_node(sc).config.copies == 1


def test_lossy_or_duplicating_links_get_the_lossy_copies() -> None:
    """Loss or duplicates on the links: every party sends LOSSY_COPIES copies."""
    for loss, dup in ((0.03, 0.0), (0.0, 0.01)):
        sc = with_loss(_group4(), loss, dup)
        assert sc.copies == LOSSY_COPIES, (loss, dup)
        assert build_node(sc).config.copies == LOSSY_COPIES
        assert build_remote(sc, sc.object_ids[0]).copies == LOSSY_COPIES


def test_an_outage_alone_gets_the_lossy_copies() -> None:
    """A link that goes dark, even without random loss, is an imperfect link."""
    outage = [{"party": "c2", "t0_s": 10.0, "t1_s": 20.0, "mode": "drop"}]
    assert with_loss(_group4(), 0.0, outages=outage).copies == LOSSY_COPIES


def test_an_explicit_count_is_kept() -> None:
    """``copies = 1`` on a lossy link is the protocol without the mechanism (the report's
    baseline)."""
    assert with_loss(_group4(), 0.05, 0.02, copies=1).copies == 1

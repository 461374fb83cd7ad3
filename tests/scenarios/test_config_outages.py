"""The scenario schema of outages: ``[[links.outages]]`` and a pair spec's ``outages``."""

from __future__ import annotations

import copy
import re
from typing import Any

import pytest

from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.config import parse_scenario


def _scenario(links: dict[str, Any]) -> dict[str, Any]:
    return copy.deepcopy(
        {
            "name": "tiny",
            "duration_s": 100.0,
            "objects": [{"id": "g1", "arm": "panda"}],
            "consoles": [{"id": "c1"}, {"id": "c2"}],
            "links": links,
            "subtasks": [{"t_start": 0.0, "t_end": 100.0, "needs": {"c1": ["g1"], "c2": ["g1"]}}],
        }
    )


def test_party_outage_darkens_every_link_of_the_party() -> None:
    """party = "c1" darkens c1's links to and from every party, S included, and no other."""
    links = {"node": {"base_s": 0.5}, "outages": [{"party": "c1", "t0_s": 10, "t1_s": 70}]}
    table = parse_scenario(_scenario(links)).link_table()
    for other in ("c2", "g1", "S"):
        assert table.link("c1", other).is_dark(10.0) and table.link(other, "c1").is_dark(69.9)
        assert not table.link("c1", other).is_dark(70.0)
    assert not table.link("c2", "g1").is_dark(30.0) and not table.link("g1", "S").is_dark(30.0)
    assert table.spec("c1", "S").base_s == 0.5  # the node default is kept under the window


def test_link_outage_keeps_the_pair_spec_and_adds_its_window() -> None:
    """link = "c1<->S" adds the window to both directions of the pair's own spec."""
    links = {
        "pairs": {"c1->S": {"base_s": 2.0, "outages": [{"t0_s": 1, "t1_s": 2}]}},
        "outages": [{"link": "c1<->S", "t0_s": 5, "t1_s": 6, "mode": "hold"}],
    }
    table = parse_scenario(_scenario(links)).link_table()
    assert [(o.t0_s, o.mode.value) for o in table.spec("c1", "S").outages] == [
        (1.0, "drop"),
        (5.0, "hold"),
    ]
    assert table.spec("c1", "S").base_s == 2.0
    assert [o.t0_s for o in table.spec("S", "c1").outages] == [5.0]


@pytest.mark.parametrize(
    ("links", "message"),
    [
        (
            {"outages": [{"party": "c1", "t0_s": 10, "t1_s": 10}]},
            "links.outages[0].t1_s: must be after",
        ),
        ({"outages": [{"party": "c1", "t0_s": -1, "t1_s": 10}]}, "links.outages[0].t0_s: "),
        (
            {"outages": [{"party": "c9", "t0_s": 1, "t1_s": 10}]},
            "links.outages[0].party: unknown party",
        ),
        (
            {"outages": [{"link": "c1->g7", "t0_s": 1, "t1_s": 2}]},
            "links.outages[0].link: unknown party",
        ),
        ({"outages": [{"link": "c1=>S", "t0_s": 1, "t1_s": 2}]}, "links.outages[0].link: link key"),
        ({"outages": [{"t0_s": 1, "t1_s": 2}]}, "links.outages[0]: give exactly one of link"),
        (
            {"outages": [{"party": "c1", "t0_s": 1, "t1_s": 2, "mode": "lose"}]},
            "links.outages[0].mode: unknown value",
        ),
        (
            {"outages": [{"party": "c1", "t0_s": 1, "t1_s": 2, "until": 3}]},
            "links.outages[0].until: unknown key; valid keys are link, party, t0_s, t1_s, mode",
        ),
        (
            {
                "outages": [
                    {"party": "c1", "t0_s": 10, "t1_s": 20},
                    {"link": "S->c1", "t0_s": 15, "t1_s": 30, "mode": "hold"},
                ]
            },
            "links.outages[1]: on link S->c1: [15.0, 30.0) overlaps outages[0]",
        ),
        (
            {"pairs": {"c1->S": {"outages": [{"t0_s": 1, "t1_s": 3}, {"t0_s": 2, "t1_s": 4}]}}},
            'links.pairs."c1->S".outages[1]: [2.0, 4.0) overlaps outages[0]',
        ),
        (
            {"pairs": {"c1->S": {"outages": [{"t0_s": 1, "t1_s": "3"}]}}},
            'links.pairs."c1->S".outages[0].t1_s: must be a finite number',
        ),
        (
            {"pairs": {"c1->S": {"outages": [{"t0_s": 1, "t1_s": 3, "x": 0}]}}},
            'links.pairs."c1->S".outages[0].x: unknown key',
        ),
        (
            {"pairs": {"c1->S": {"outages": {"t0_s": 1, "t1_s": 3}}}},
            'links.pairs."c1->S".outages: must be a list',
        ),
    ],
)
def test_bad_outage_is_refused_with_its_key_path(links: dict[str, Any], message: str) -> None:
    """Every bad window is refused, naming the key path as the rest of the schema does."""
    with pytest.raises(ConfigError, match=re.escape(f"<dict>: {message}")):
        parse_scenario(_scenario(links))

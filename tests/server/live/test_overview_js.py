"""The overview page's delay heat map (server/live/static/overview.js) under node.

The node's matrices come from :meth:`mmteleop.delays.DelayMatrix.to_dict`; the page
merges them into one map of directed pairs. ``T_d`` is indexed ``[console][object]``
but is the object -> console direction: its value belongs in the ``object>console``
cell, not on top of the uplink's ``console>object`` one.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from mmteleop.delays import DelayMatrix

JS = Path(__file__).resolve().parents[3] / "server" / "live" / "static" / "overview.js"


def _cells(delays: dict[str, object], node: str) -> dict[str, float]:
    exe = shutil.which("node")
    if exe is None:
        pytest.skip("node (JavaScript) not installed")
    call = f"delayCells({json.dumps(delays)}, {json.dumps(node)})"
    script = (
        f"const {{ delayCells }} = require({json.dumps(str(JS))});"
        f"process.stdout.write(JSON.stringify({call}));"
    )
    out = subprocess.run(
        [exe, "-e", script], capture_output=True, text=True, timeout=30, check=True
    )
    return dict(json.loads(out.stdout))


def test_every_direction_lands_in_its_own_cell() -> None:
    """c1's uplink (1.95 s) and downlink (3.27 s) to g1 are two cells; the node's
    vectors go to the node's row and column."""
    m = DelayMatrix(["c1", "c2"], ["g1"], "S")
    m.observe_delay("c1", "g1", 1.95, now=10.0)
    m.observe_delay("g1", "c1", 3.27, now=10.0)
    m.observe_delay("c1", "c2", 0.3, now=10.0)
    m.observe_delay("c1", "S", 0.2, now=10.0)
    m.observe_delay("S", "c1", 0.25, now=10.0)
    m.observe_delay("g1", "S", 0.11, now=10.0)
    m.observe_delay("S", "g1", 0.12, now=10.0)
    cells = _cells(m.to_dict(), "S")
    assert cells == {
        "c1>g1": pytest.approx(1.95),
        "g1>c1": pytest.approx(3.27),
        "c1>c2": pytest.approx(0.3),
        "c1>S": pytest.approx(0.2),
        "S>c1": pytest.approx(0.25),
        "g1>S": pytest.approx(0.11),
        "S>g1": pytest.approx(0.12),
    }

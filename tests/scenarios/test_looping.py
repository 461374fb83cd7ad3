"""``up --loop`` (scripts/up) runs until Ctrl-C: a repeating scenario has no horizon.

The old loop unrolled the sub-tasks for a day (144 cycles of the default scenario's
600 s) and then ended. Here the schedule, the node, the consoles' planners and the
scripted tours repeat without unrolling anything, and a compressed session runs past
144 cycles with the arm still commanded in its last cycle.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.messages import Assignment, SubtaskSchedule
from mmteleop.robot_model.model import load_arm
from mmteleop.scenarios.schema.config import load_scenario, parse_scenario, resolve_scenario
from mmteleop.scenarios.schema.looping import repeating, unrolled, write_looped
from mmteleop.scenarios.virtual.runner import VirtualRun

OLD_CYCLES = 144  # the old loop's horizon: 24 h of the default scenario's 600 s cycles
TEN_YEARS_S = 10 * 365 * 86400.0


def test_the_looped_default_repeats_its_windows_without_a_horizon(tmp_path: Path) -> None:
    sc = load_scenario(resolve_scenario("default"))
    lp = load_scenario(write_looped(sc, tmp_path / "loop.toml"))
    assert lp.repeat and lp.name == "default-looped"
    assert lp.subtasks == sc.subtasks  # nothing unrolled: the state is one cycle
    assert lp.end_s == math.inf  # the session never ends
    sched = lp.schedule()
    assert sched.period_s == sc.duration_s and len(sched.assignments) == len(sc.subtasks)
    n = len(sc.subtasks)
    for t in (650.0, OLD_CYCLES * 600.0 + 10.0, TEN_YEARS_S + 450.0):
        i = sched.index_at(t)
        assert i is not None
        a = sched.assignment(i)
        cycle, pos = divmod(i, n)
        assert a.t_start <= t < a.t_end
        assert a.t_start == sc.subtasks[pos].t_start + cycle * 600.0
        assert a.primaries == sc.subtasks[pos].primaries  # c2 -> c3 -> c1 every cycle
    # the window edges go on one after the other, also across the cycle's end
    assert sched.next_boundary(400.0) == 600.0 and sched.next_boundary(600.0) == 800.0
    assert sched.next_boundary(TEN_YEARS_S + 399.0) == TEN_YEARS_S + 400.0


def test_a_schedule_that_does_not_repeat_still_ends() -> None:
    a = Assignment(t_start=0.0, t_end=10.0, needs={"c1": ["g1"]})
    sched = SubtaskSchedule(assignments=[a])
    assert sched.index_at(5.0) == 0 and sched.index_at(15.0) is None
    assert sched.next_boundary(-math.inf) == 0.0 and sched.next_boundary(10.0) == math.inf
    with pytest.raises(ValueError, match="period_s"):
        SubtaskSchedule(assignments=[a], period_s=5.0)  # a window longer than the cycle


def test_a_repeating_tour_returns_home_and_starts_over() -> None:
    arm = load_arm("panda")
    tour = make_behaviour("waypoints", arm, seed=1, horizon_s=60.0, repeat=True)
    cycle = getattr(tour, "cycle_s", None)
    assert cycle is not None and cycle > 60.0
    far = math.floor(TEN_YEARS_S / cycle) * cycle
    t = np.linspace(0.0, cycle, 4001)
    np.testing.assert_allclose(tour.targets(t + far), tour.targets(t), atol=1e-6)
    # no jump where the cycle starts over: consecutive targets 1 ms apart stay close
    # (min-jerk moves at 10 % of the velocity limit move less than 1e-2 rad in 1 ms)
    edge = far + cycle + np.array([-1e-3, 0.0, 1e-3])
    q = tour.targets(edge)
    assert np.abs(np.diff(q, axis=0)).max() < 1e-2
    # it still moves ten years on (the old tour held its last waypoint after the horizon)
    moving = tour.targets(far + np.linspace(0.0, cycle, 200))
    assert np.ptp(moving, axis=0).max() > 0.1
    held = make_behaviour("waypoints", arm, seed=1, horizon_s=60.0)
    late = held.targets(np.linspace(200.0, 400.0, 50))
    assert np.ptp(late, axis=0).max() == 0.0  # (what a tour without repeat does)


def _tiny(period_s: float) -> dict[str, Any]:
    """Two consoles take turns on one arm (SM/SS windows: no primary to wait for)."""
    half = period_s / 2
    return {
        "name": "tiny-loop",
        "duration_s": period_s,
        "repeat": True,
        "objects": [{"id": "g1", "arm": "panda"}],
        "consoles": [{"id": "c1", "behaviour": "sinusoid"}, {"id": "c2", "behaviour": "sinusoid"}],
        "links": {"default": {"base_s": 0.02}},
        "subtasks": [
            {"t_start": 0.0, "t_end": half, "needs": {"c1": ["g1"]}},
            {"t_start": half, "t_end": period_s, "needs": {"c2": ["g1"]}},
        ],
    }


def test_a_compressed_looped_session_runs_past_the_old_horizon() -> None:
    period = 2.0
    sc = parse_scenario(_tiny(period), source="tiny loop")
    run = VirtualRun(sc)
    for pid in run.parties:
        run.events.arm(pid)
    cycles = OLD_CYCLES + 6
    end = cycles * period
    t = 0.0
    while t < end - period:
        t = min(end - period, t + 10.0)
        run.events.run_due(t, run._handle)
    accepted_before_last = run.remotes["g1"].accepted
    run.events.run_due(end - 1e-6, run._handle)
    node = run.node
    assert len(node.schedule.assignments) == 2  # one cycle, never unrolled
    assert node.subtask == 2 * cycles - 1  # the last window of the last cycle
    assert node.table is not None
    assert (node.table.t_start, node.table.t_end) == (end - period / 2, end)
    switches = [t for t, what, _ in node.log if what == "subtask"]
    assert len(switches) == 2 * cycles and switches[-1] == end - period / 2
    # the arm is still commanded in the last cycle, by each console in its own window
    g1 = run.remotes["g1"]
    assert g1.accepted > accepted_before_last
    for c in ("c1", "c2"):
        assert g1.accepted_from[c][1] >= end - period, c


def test_unrolled_covers_a_log_in_whole_cycles() -> None:
    sc = repeating(load_scenario(resolve_scenario("default")))
    fin = unrolled(sc, 1300.0)
    assert not fin.repeat and fin.duration_s == 1800.0 and len(fin.subtasks) == 9
    assert fin.name == sc.name
    assert [s.t_start for s in fin.subtasks[:4]] == [0.0, 200.0, 400.0, 600.0]
    assert unrolled(load_scenario(resolve_scenario("default")), 1e9).duration_s == 600.0
    with pytest.raises(ValueError, match="until_s"):
        unrolled(sc, math.inf)


OVERVIEW_JS = Path(__file__).resolve().parents[2] / "server" / "live" / "static" / "overview.js"


def test_the_overview_timeline_goes_on_with_the_cycles() -> None:
    """The overview page's timeline (``timelineWindows``) of a looped session shows the
    current cycle's windows, shifted; the schedule it gets holds one cycle only."""
    exe = shutil.which("node")
    if exe is None:
        pytest.skip("node (JavaScript) not installed")
    sc = repeating(load_scenario(resolve_scenario("default")))
    sched = sc.schedule()
    t = TEN_YEARS_S + 950.0
    index = sched.index_at(t)
    script = (
        f"const {{ timelineWindows }} = require({json.dumps(str(OVERVIEW_JS))});"
        f"const s = {sched.model_dump_json()};"
        f"process.stdout.write(JSON.stringify(timelineWindows(s, {index}, {t})));"
    )
    out = json.loads(subprocess.run([exe, "-e", script], capture_output=True, text=True,
                                    check=True).stdout)  # fmt: skip
    assert index is not None and out["first"] == index - 1
    shown = [sched.assignment(out["first"] + i) for i in range(len(out["windows"]))]
    assert len(shown) == 6
    assert [(w["t_start"], w["t_end"], w["primaries"]) for w in out["windows"]] == [
        (a.t_start, a.t_end, a.primaries) for a in shown
    ]
    assert shown[1].t_start <= t < shown[1].t_end  # the current window, second shown


def test_a_node_woken_late_switches_once_to_the_current_window() -> None:
    """A resumed looped session's time went on through the downtime (server/live/app.py):
    the node's first timer, a week of edges later, makes one switch to the window of
    now, not one per edge passed (3,026 of them, each a table to every console)."""
    from mmteleop.scenarios.schema.agents import build_node

    sc = repeating(load_scenario(resolve_scenario("default")))
    node = build_node(sc)
    week = 7 * 86400.0 + 250.0
    out = node.on_timer(week)
    switches = [d for _, what, d in node.log if what == "subtask"]
    assert len(switches) == 1
    assert node.table is not None and node.table.t_start <= week < node.table.t_end
    assert node.table.subtask_index == sc.schedule().index_at(week)
    tables = [m for _, m in out if getattr(m, "kind", "") == "group_table"]
    assert len(tables) == len(sc.consoles) * sc.copies
    assert node.next_timer() > week

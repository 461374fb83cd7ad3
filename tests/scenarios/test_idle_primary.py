"""A person at the primary's console who has not asked for control does not stop the
group (docs/method.md, "Requests and permission"): the default scenario with c1 a
person who never acts and c2, c3 scripted, as in the demo (``mmteleop up --scripted
c2,c3``), in virtual time."""

from __future__ import annotations

from functools import cache

import numpy as np

from mmteleop.console.agent.permission import PermState
from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.status_view import panel_view
from mmteleop.console.operators.operator import HumanAgent
from mmteleop.messages import CommandSequence
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.virtual.runner import VirtualRun

DURATION_S = 150.0  # the default's windows scaled: c2 0-50 s, c3 50-100 s, c1 100-150 s


@cache
def idle_c1_run() -> tuple[VirtualRun, np.ndarray, np.ndarray]:
    """The run, and the arm's true joint angles on the recording grid."""
    sc = load_scenario(resolve_scenario("default")).with_duration(DURATION_S)
    run = VirtualRun(sc, record_messages=True)
    person = human_agent(run.scenario, "c1")  # no operator input at all
    person.arrival_grid_s = run.consoles["c1"].arrival_grid_s
    run.consoles["c1"] = run.parties["c1"] = person
    trace = run.run().freeze()
    return run, np.asarray(trace.t_s), np.asarray(trace.q_true_rad["g1"])


def test_the_auxiliaries_move_the_arm_while_an_idle_person_is_primary() -> None:
    run, t, q = idle_c1_run()
    assert [st.primaries for st in run.scenario.subtasks][-1] == {"g1": "c1"}
    t0 = run.scenario.subtasks[-1].t_start
    path = {
        name: float(np.abs(np.diff(q[(t >= a + 5.0) & (t < b)], axis=0)).sum())
        for name, (a, b) in {
            "c2": (0.0, t0 / 2),
            "c3": (t0 / 2, t0),
            "c1": (t0, DURATION_S),
        }.items()
    }
    # The arm moves about as much under the idle person as under the scripted primaries.
    assert path["c1"] > 0.5 * min(path["c2"], path["c3"]), path
    person = run.consoles["c1"]
    assert isinstance(person, HumanAgent) and not person.want_control
    assert person.permission.state is PermState.RELAYING  # holds for the group only
    assert person.counts.sent == 0  # it planned nothing of its own
    assert person.counts.fused > 0  # Eq. 24 of the auxiliaries' commands
    assert all(run.consoles[c].holding for c in ("c2", "c3"))
    # The arm ran the primary's fused stream from shortly after the switch.
    first, last, n = run.remotes["g1"].accepted_from["c1"]
    assert t0 < first < t0 + 10.0 and last > DURATION_S - 5.0 and n > 0
    # Late auxiliary setpoints only as an auxiliary joins (its first chunk overlaps
    # ticks already sent, as under a scripted primary); nothing refused.
    chunk = round(run.scenario.method.chunk_s / run.scenario.method.command_period_s)
    assert all(n <= chunk for n in person.aux_late.values()), person.aux_late
    assert all(run.consoles[c].counts.rejected == 0 for c in run.consoles)


def test_the_relayed_stream_follows_the_auxiliaries_fused_intent() -> None:
    """What c1 relays to the arm is Eq. 24 of c2's and c3's commands without a primary
    term: their mean (equal weights), not a hold."""
    run, _, _ = idle_c1_run()
    assert run.sent is not None
    period = run.scenario.method.command_period_s
    aux: dict[str, dict[int, np.ndarray]] = {"c2": {}, "c3": {}}
    relayed: dict[int, np.ndarray] = {}
    froms: set[str] = set()
    for _, src, dst, msg in run.sent:
        if not isinstance(msg, CommandSequence):
            continue
        ticks = {round(c.t_e / period): np.asarray(c.q) for c in msg.commands}
        if dst == "c1" and src in aux and not msg.shared:
            aux[src].update(ticks)
        elif src == "c1" and dst == "g1" and msg.shared:
            relayed.update(ticks)
            froms.update(msg.fused_from or ())
    assert relayed and froms == {"c2", "c3"}
    both = sorted(set(relayed) & set(aux["c2"]) & set(aux["c3"]))
    assert len(both) > 0.8 * len(relayed)
    err = [np.abs(relayed[k] - (aux["c2"][k] + aux["c3"][k]) / 2).max() for k in both]
    assert np.median(err) < 1e-9 and np.percentile(err, 95) < 1e-3


def test_the_person_is_told_the_console_relays_and_may_join() -> None:
    run, _, _ = idle_c1_run()
    person = run.consoles["c1"]
    assert isinstance(person, HumanAgent)
    v = panel_view(person, DURATION_S, ClientStats(), estop=None, loop_hz=30.0)
    assert not v.holding and v.may_request and not v.may_send and not v.may_release
    assert "relaying the auxiliaries' commands" in v.answer

"""Floor control survives loss and duplicates (docs/method.md, "Real links").

With 5 % loss and 2 % duplicates on every link (node's and console-to-console links
included) and the method's redundancy (``copies = "auto"``, three copies):

* every operation request is answered (granted, queued or denied) within two loop
  delays of its route (console -> node -> console, or console -> primary -> node ->
  primary -> console for an auxiliary), each link at its largest delay;
* no console is left holding or waiting: the node and the console never disagree on
  who holds for longer than the lease plus two loop delays (the node ends a silent
  holder's grant after its lease; the console gives back a grant it cannot renew),
  and no request waits past its sub-task window by more than two loop delays (every
  permission ends with the window);
* a copy of a request or release (at the node), or of a grant, queue notice, deny or
  released (at a console), changes nothing: each party replayed with the inputs it
  received in the run, once as they came and once with every such message delivered
  again at once, 3, 10 and 30 s later and just after the next one from the same
  sender, sends exactly the same messages. In these runs the node's copy rule is
  what the check rests on (without it the node answers the copies); the consoles'
  answers are grants and sub-task switches only, so their rules for overtaken
  answers are checked in tests/console/test_duplicates.py. A repeated e-stop reset
  is a REST call (tests/server/live/test_estop_latch.py).

Without the copies (``copies = 1``) requests go unanswered for several loop delays
(group 4: 22 s against a 3.8 s bound), so the first check needs the mechanism.
"""

from __future__ import annotations

import heapq
import math
from collections import defaultdict
from typing import Any

import pytest

from mmteleop.messages import BaseMessage, Deny, Grant, OperationRequest, Queued, Release, Released
from mmteleop.parties import Party
from mmteleop.scenarios.schema.agents import build_agent, build_node
from mmteleop.scenarios.schema.config import Scenario, load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.lossy import with_loss
from mmteleop.scenarios.virtual.runner import VirtualRun, _Deliver

pytestmark = pytest.mark.slow

LOSS, DUP = 0.05, 0.02
DURATION_S = 150.0
SEED = 11
HOLDS = ("holding", "relaying")
WAITS = ("asked", "relay_asked")
LATE_COPIES_S = (0.0, 3.0, 10.0, 30.0)  # copies: at once, and after newer messages


class _Recorded(VirtualRun):
    """A run that keeps every delivery and, per recorded sample, who holds."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.delivered: list[tuple[float, str, str, BaseMessage]] = []
        self.holds: list[tuple[float, dict[str, str], dict[str, int]]] = []

    def _handle(self, t_due: float, now: float, ev: Any) -> None:
        if type(ev) is _Deliver:
            self.delivered.append((now, ev.src, ev.dst, ev.msg))
        super()._handle(t_due, now, ev)

    def _record(self, now: float) -> None:
        super()._record(now)
        states = {c: a.permission.state.value for c, a in self.consoles.items()}
        self.holds.append((now, states, dict(self.node.zeta()["o"])))


def _run(name: str) -> tuple[Scenario, _Recorded]:
    sc = with_loss(load_scenario(resolve_scenario(name)), LOSS, DUP)
    assert sc.copies > 1  # "auto": the redundancy is on for lossy links
    run = _Recorded(sc, duration_s=DURATION_S, seed=SEED, record_messages=True)
    run.run()
    return sc, run


@pytest.fixture(scope="module", params=["paper/group4", "default"])
def lossy_run(request: pytest.FixtureRequest) -> tuple[Scenario, _Recorded]:
    return _run(request.param)


def _hi(run: VirtualRun, src: str, dst: str) -> float:
    return run.links.link(src, dst).spec.bounds_s[1]


def _loop(run: VirtualRun, c: str, via: str) -> float:
    """The largest round trip of a request from ``c`` sent to ``via`` and its answer."""
    node = run.node.id
    if via == node:
        return _hi(run, c, node) + _hi(run, node, c)
    return _hi(run, c, via) + _hi(run, via, node) + _hi(run, node, via) + _hi(run, via, c)


def _worst_loop(run: VirtualRun, c: str) -> float:
    return max(_loop(run, c, via) for via in [run.node.id, *run.consoles] if via != c)


def test_every_request_is_answered_within_two_loop_delays(
    lossy_run: tuple[Scenario, _Recorded],
) -> None:
    sc, run = lossy_run
    requests: dict[tuple[str, float], tuple[float, str]] = {}
    for t, src, dst, msg in run.sent or []:
        if isinstance(msg, OperationRequest) and src == msg.console_id:
            requests.setdefault((src, msg.t_s), (t, dst))  # the first of its copies
    answers: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for t, _, dst, msg in run.delivered:
        if isinstance(msg, Grant | Queued | Deny) and dst == msg.console_id:
            answers[dst].append((t, msg.t_s))
    judged = 0
    for (c, t_s), (t, via) in requests.items():
        bound = 2 * _loop(run, c, via)
        if t + bound > run.duration_s:
            continue  # the run ends before the bound: nothing to judge
        judged += 1
        first = min((ta for ta, ts in answers[c] if ta >= t and ts >= t_s), default=math.inf)
        assert first - t <= bound, f"{sc.name}: {c}'s request at {t:.2f} s via {via}"
    assert judged >= len(sc.console_ids)  # every console asked at least once


def test_no_console_is_left_holding_or_waiting(lossy_run: tuple[Scenario, _Recorded]) -> None:
    sc, run = lossy_run
    lease = run.node.config.lease_s
    ends = sorted(st.t_end for st in sc.subtasks)
    for c in sc.console_ids:
        loops = _worst_loop(run, c)
        since: dict[str, float] = {}
        for t, states, o in run.holds:
            for what, now_true in (
                ("the console holds, the node does not", states[c] in HOLDS and not o.get(c)),
                ("the node holds, the console does not", bool(o.get(c)) and states[c] not in HOLDS),
            ):
                if not now_true:
                    since.pop(what, None)
                    continue
                t0 = since.setdefault(what, t)
                assert t - t0 <= lease + 2 * loops, f"{sc.name}: {c}: {what} from {t0} to {t}"
            if states[c] not in WAITS:
                since.pop("waits", None)
                continue
            t0 = since.setdefault("waits", t)
            past = [e for e in ends if t0 < e <= t]
            assert not past or t - past[0] <= 2 * loops, f"{sc.name}: {c} waits from {t0} to {t}"


def _replay(
    party: Party, inputs: list[tuple[float, str, BaseMessage]], until: float
) -> list[tuple[float, str, str]]:
    """What ``party`` sends up to ``until`` when it receives ``inputs`` (time, sender,
    message) and its timers run in between, as in the virtual runtime."""
    out: list[tuple[float, str, str]] = []
    heap = [(t, i, src, msg) for i, (t, src, msg) in enumerate(inputs) if t <= until]
    heapq.heapify(heap)

    def timers_until(t: float) -> None:
        while (due := party.next_timer()) <= t:
            out.extend((due, dst, m.model_dump_json()) for dst, m in party.on_timer(due))

    while heap:
        t, _, src, msg = heapq.heappop(heap)
        timers_until(t)
        out.extend((t, dst, m.model_dump_json()) for dst, m in party.handle(msg, src, t))
    timers_until(until)
    return out


def _with_copies(
    inputs: list[tuple[float, str, BaseMessage]],
    kinds: tuple[type[BaseMessage], ...],
    about: str | None = None,
) -> list[tuple[float, str, BaseMessage]]:
    """``inputs`` with each message of ``kinds`` (about console ``about``, if given)
    delivered again after each delay of :data:`LATE_COPIES_S`, and once more just
    after the next such message from the same sender (a copy overtaken by a newer
    request, release or answer)."""
    mine = [
        (t, src, msg)
        for t, src, msg in inputs
        if isinstance(msg, kinds) and about in (None, getattr(msg, "console_id", None))
    ]
    extra = [(t + dt, src, msg) for t, src, msg in mine for dt in LATE_COPIES_S]
    last: dict[str, BaseMessage] = {}
    for t, src, msg in mine:
        if src in last and last[src] != msg:
            extra.append((t, src, last[src]))  # sorted after the newer one (stable)
        last[src] = msg
    return sorted([*inputs, *extra], key=lambda x: x[0])


def test_copies_of_floor_messages_change_nothing(lossy_run: tuple[Scenario, _Recorded]) -> None:
    sc, run = lossy_run
    node_id, end = run.node.id, run.duration_s
    to_node = [(t, s, m) for t, s, d, m in run.delivered if d == node_id]
    assert any(isinstance(m, OperationRequest) for _, _, m in to_node)
    as_came = _replay(build_node(sc), sorted(to_node, key=lambda x: x[0]), end)
    copied = _replay(build_node(sc), _with_copies(to_node, (OperationRequest, Release)), end)
    assert copied == as_came, f"{sc.name}: the node"
    for c in sc.console_ids:
        to_c = sorted(((t, s, m) for t, s, d, m in run.delivered if d == c), key=lambda x: x[0])
        kinds = (Grant, Queued, Deny, Released)
        assert any(isinstance(m, Grant) and m.console_id == c for _, _, m in to_c), c
        as_came = _replay(build_agent(sc, c), to_c, end)
        # its own answers (one meant for an auxiliary the primary relays, copies too)
        copied = _replay(build_agent(sc, c), _with_copies(to_c, kinds, about=c), end)
        assert copied == as_came, f"{sc.name}: console {c}"

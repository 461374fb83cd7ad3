"""The live engine with the scenario's console agents attached in-process, on one virtual clock.

No network and no wall clock: each console's socket is an in-memory queue of the
frames the engine hands it, and each agent's answers go back through
:meth:`LiveEngine.ingress`. Exact and fast, so tests can hold a live session to the
virtual runner (parity), or write a real session log to score or export.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from mmteleop.messages import BaseMessage, decode
from mmteleop.scenarios.schema.agents import build_agent
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.server.live import guard
from mmteleop.server.live.engine import LiveEngine
from tests.server.live.conftest import SCENARIO


class InProcessConsoles:
    """Console agents wired to ``engine`` through in-memory sockets.

    Args:
        engine: the live engine (its clock is whatever times the caller passes).
        scenario: builds one scripted agent per console
        (:func:`mmteleop.scenarios.schema.agents.build_agent`). checked: pass every outgoing message
        through the ingress guard first, as the
            server's sockets do; refusals are counted in ``refused``.
    """

    def __init__(self, engine: LiveEngine, scenario: Scenario, *, checked: bool = False) -> None:
        self.engine = engine
        self.agents = {c: build_agent(scenario, c) for c in scenario.console_ids}
        self.boxes: dict[str, deque[str]] = {c: deque() for c in scenario.console_ids}
        self.checked = checked
        self.refused = 0
        for c in scenario.console_ids:
            engine.connect(c, self.boxes[c].append, 0.0)

    def next_time(self) -> float:
        """The earliest of the engine's next item and every agent's timer [s]."""
        return min(self.engine.next_due(), *(a.next_timer() for a in self.agents.values()))

    def send(self, console: str, outs: Iterable[tuple[str, BaseMessage]], t: float) -> None:
        for dst, m in outs:
            if self.checked:
                try:
                    guard.check(self.engine, console, dst, m, t)
                except guard.IngressError:
                    self.refused += 1
                    continue
            self.engine.ingress(console, dst, m, t)

    def settle(self, t: float) -> None:
        """Hand every queued frame to its agent and run due timers until all is quiet."""
        busy = True
        while busy:
            busy = False
            for c, a in self.agents.items():
                while self.boxes[c]:
                    busy = True
                    frame: dict[str, Any] = json.loads(self.boxes[c].popleft())
                    if "msg" not in frame:
                        continue  # a notice (an e-stop's) for the operator
                    self.send(c, a.handle(decode(json.dumps(frame["msg"])), frame["src"], t), t)
                if a.next_timer() <= t:
                    busy = True
                    self.send(c, a.on_timer(t), t)

    def step(self, t: float) -> None:
        """Run the engine to ``t``, then the agents."""
        self.engine.pump(t)
        self.settle(t)

    def run(
        self,
        until_s: float,
        *,
        at: Iterable[float] = (),
        each: Callable[[float], object] | None = None,
    ) -> None:
        """Step to ``until_s``, stopping also at every time of ``at`` (ascending), where
        ``each(t)`` is called after the step."""
        stops = deque(sorted(at))
        t = 0.0
        while t < until_s:
            t = min(self.next_time(), *stops) if stops else self.next_time()
            self.step(t)
            while stops and t >= stops[0]:
                stops.popleft()
                if each is not None:
                    each(t)


def short_mmss_scenario(folder: Path) -> Path:
    """The live tests' MM/SS scenario shortened to 10 s (a sub-task switch at 5 s)."""
    text = SCENARIO.read_text()
    # Probes five times a second, so the margin rule has its few changes of each link
    # (mmteleop.console.rules.threshold.MIN_CHANGES) early in the shortened 5 s windows.
    edits = [("duration_s = 20.0", "duration_s = 10.0"), ("t_end = 10.0", "t_end = 5.0"),
             ("t_start = 10.0", "t_start = 5.0"), ("t_end = 20.0", "t_end = 10.0"),
             ("[method]", "[method]\nprobe_period_s = 0.2")]  # fmt: skip
    for old, new in edits:
        text = text.replace(old, new)
    path = folder / "live_short.toml"
    path.write_text(text)
    return path

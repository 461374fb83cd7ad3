"""A human operator's console: the GUI's joint target as the operator's intent.

:class:`HumanBehaviour` is the target as a step function of time: the joint target
the operator last *sent* (sliders or the IK gizmo), from the moment of "Send" on.
Before the first "Send" it holds the arm's goal as first measured, so taking
control does not move the arm.

:class:`HumanIntent` plugs the GUI into the agent as its
:class:`~mmteleop.console.agent.intent.IntentSource`: it asks for permission only while the
operator wants control ("Request control"), also with the arm at rest, and never
releases by itself ("Release"). :class:`HumanAgent` is the
:class:`~mmteleop.console.agent.agent.ConsoleAgent` with that intent; it adds the operator's
actions and records, for the GUI, the shared intent (fused sequences) it sees and
the paper-style error of every measurement as it arrives (the prediction it held
for ``t_m`` against the measured ``q(t_m)``; a live console has no ground truth).
A monitor (no group this sub-task) may still ask: the node answers why not.

A console can also be *watched* rather than operated (``mmteleop up --scripted``):
a :class:`HumanAgent` given a ``script`` (the scenario's
:class:`~mmteleop.console.agent.intent.ScriptedIntent`) runs that script as its intent, exactly
as the scripted client's agent would, and keeps the GUI's records; the operator's
actions are then off (:attr:`HumanAgent.may_request`, :attr:`HumanAgent.may_send`).

Everything else (``t_e`` by Eq. 12 / 23, chunking, fusion, prediction) is the
agent's normal path: "Send" only changes the target.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.intent import ScriptedIntent
from mmteleop.errors import ConfigError
from mmteleop.messages import BaseMessage, CommandSequence, GroupRole, StateSample
from mmteleop.parties import Outgoing
from mmteleop.robot_model.model import ArmModel, load_arm
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.robot_model.predictor import FastPredictor

_MARGIN = 0.05  # [rad] the GUI keeps targets this far inside the joint limits
PLAN_HORIZON_S = 30.0  # [s] longest previewed plan
PLAN_TOL_RAD = 1e-4  # [rad] a previewed plan ends when every joint is this close


class HumanBehaviour:
    """Operator intent from the GUI: the sent target from its send time on."""

    def __init__(self, arm: ArmModel) -> None:
        self.arm = arm
        self.lower = np.asarray(arm.limits.lower) + _MARGIN
        self.upper = np.asarray(arm.limits.upper) - _MARGIN
        self._t: list[float] = [-math.inf]
        self._q: list[FloatArray] = [np.clip(np.array(arm.home), self.lower, self.upper)]
        self.seeded = False
        # Bumped whenever the target changes (seed, send, request, grant): the GUI shows
        # the target again when it changed by other means than its own "Send".
        self.revision = 0

    def clip(self, q: Sequence[float] | FloatArray) -> FloatArray:
        """``q`` inside the joint limits (with margin); refuses wrong sizes / NaN."""
        qa = self.arm.check_q(q, "target")
        return np.clip(qa, self.lower, self.upper)

    def seed(self, q: FloatArray) -> None:
        """Hold ``q`` (the first measured goal) until the operator sends a target."""
        if not self.seeded:
            self._q[0] = self.clip(q)
            self.seeded = True
            self.revision += 1

    def set_target(self, q: Sequence[float] | FloatArray, t_from: float) -> FloatArray:
        """Aim at ``q`` from time ``t_from`` [s] on; returns the clipped target."""
        qa = self.clip(q)
        while len(self._t) > 1 and self._t[-1] >= t_from:  # a newer send replaces later steps
            self._t.pop()
            self._q.pop()
        self._t.append(t_from)
        self._q.append(qa)
        if len(self._t) > 64:  # old steps are never asked for again
            del self._t[1:-32], self._q[1:-32]
        self.seeded = True
        self.revision += 1
        return qa

    @property
    def current(self) -> FloatArray:
        """The latest sent (or seeded) target."""
        return self._q[-1]

    def target(self, t: float) -> FloatArray:
        return self.targets(np.array([t]))[0]

    def targets(self, t: FloatArray) -> FloatArray:
        idx = np.searchsorted(np.asarray(self._t), np.asarray(t, dtype=np.float64), side="right")
        return np.stack(self._q)[np.maximum(idx - 1, 0)]


@dataclass(frozen=True)
class Plan:
    """A previewed plan: setpoints and the predicted trajectory through them."""

    t_e: FloatArray  # (n,) execution times [s]
    setpoints: FloatArray  # (n, nq) [rad]
    t: FloatArray  # (m,) times of the predicted trajectory [s]
    q: FloatArray  # (m, nq) predicted joint angles [rad]


@dataclass(frozen=True)
class SharedIntent:
    """A shared (fused) command sequence seen by this console."""

    origin: str
    fused_from: tuple[str, ...]
    t_e: FloatArray  # (n,) [s]
    q: FloatArray  # (n, nq) [rad]


class HumanIntent:
    """A person's intent (an :class:`~mmteleop.console.agent.intent.IntentSource`): the GUI's sent
    target per object; asks only while the operator wants control, never releases
    by itself."""

    releases_at_rest = False

    def __init__(self, behaviours: Mapping[str, HumanBehaviour]) -> None:
        self.behaviours = dict(behaviours)
        self.want_control = False

    def targets(self, obj: str, times: FloatArray) -> FloatArray:
        return self.behaviours[obj].targets(times)

    def wants_control(self) -> bool | None:
        return self.want_control


class HumanAgent(ConsoleAgent):
    """A :class:`ConsoleAgent` driven by a person through the GUI (see module doc)."""

    def __init__(
        self,
        console_id: str,
        consoles: Sequence[str],
        objects: Mapping[str, PlantConfig],
        *,
        script: ScriptedIntent | None = None,
        **kwargs: Any,
    ) -> None:
        self.human = HumanIntent(
            {o: HumanBehaviour(load_arm(cfg.arm)) for o, cfg in objects.items()}
        )
        self.script = script
        intent = self.human if script is None else script
        super().__init__(console_id, consoles, objects, intent, **kwargs)
        self.shared: dict[str, SharedIntent] = {}
        self.errors: deque[tuple[float, float, float]] = deque(maxlen=4000)  # t_m, signed, abs
        self.answers: deque[tuple[float, BaseMessage]] = deque(maxlen=50)
        self._sent_since_request = False

    @property
    def want_control(self) -> bool:
        """Whether the operator pressed "Request control" (and not "Release" since)."""
        return self.human.want_control

    @property
    def behaviours(self) -> dict[str, HumanBehaviour]:
        """The GUI target of every object."""
        return self.human.behaviours

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        n_before = len(self.arrivals)
        answer_before = self.last_answer
        held_before = self.holding
        out = super().handle(msg, src, now)
        if self.holding and not held_before and self.want_control:
            self._hold_where_it_is(now)
        if isinstance(msg, StateSample):
            b = self.behaviours.get(msg.object_id)
            if b is not None:
                b.seed(np.asarray(msg.q_goal))
            for obj, t_m, q_pred in self.arrivals[n_before:]:
                if obj == msg.object_id:
                    e = np.degrees(q_pred - np.asarray(msg.q)) * 1e3  # [mdeg]
                    self.errors.append((t_m, float(e.mean()), float(np.abs(e).mean())))
            del self.arrivals[:]  # scored here; nothing else reads them in a live console
        elif isinstance(msg, CommandSequence) and msg.shared:
            self._record_shared(msg)
        if self.last_answer is not answer_before and self.last_answer is not None:
            self.answers.append((now, self.last_answer))
        return out

    def on_timer(self, now: float) -> list[Outgoing]:
        out = super().on_timer(now)
        for _, m in out:
            if isinstance(m, CommandSequence) and m.shared and m.origin == self.id:
                self._record_shared(m)
        return out

    def _record_shared(self, seq: CommandSequence) -> None:
        if not seq.commands:
            return
        self.shared[seq.object_id] = SharedIntent(
            origin=seq.origin,
            fused_from=tuple(seq.fused_from or ()),
            t_e=np.array([c.t_e for c in seq.commands]),
            q=np.array([c.q for c in seq.commands]),
        )

    # -- operator actions --------------------------------------------------------------
    @property
    def may_request(self) -> bool:
        """Whether "Request control" makes sense now (observers may not command, Eq. 20;
        a scripted console asks by itself)."""
        return self.script is None and not self.holding and self.role is not GroupRole.OBSERVER

    @property
    def may_send(self) -> bool:
        """Whether "Send" would reach the arm (permission and a commanding role; a
        scripted console's intent is its script)."""
        return (
            self.script is None
            and self.holding
            and self.role in (GroupRole.PRIMARY, GroupRole.AUXILIARY)
        )

    def request_control(self, now: float) -> list[Outgoing]:
        """The operator asks to operate its group (or, as a monitor, to operate at all).

        Asking moves nothing: the operator's target becomes the arm as the ghost shows
        it now, so joining a group that is moving (or was moved since this console's
        first sample) does not pull the arm back toward an old goal.
        """
        self.human.want_control = True
        self._sent_since_request = False
        self._hold_where_it_is(now)
        return self.ask(now)

    def _hold_where_it_is(self, now: float) -> None:
        """The operator's target becomes the arm as the ghost shows it ``now`` (on
        "Request control", and again on the grant unless the operator sent since: the
        previous holder may have moved the arm while the request waited)."""
        if self.script is not None or self._sent_since_request:
            return
        q_now = self.predicted_now(now)
        obj = self.object_id
        if q_now is not None and obj in self.behaviours:
            self.behaviours[obj].set_target(q_now, now)

    def release(self, now: float) -> list[Outgoing]:
        """The operator gives the permission back (or withdraws its request)."""
        self.human.want_control = False
        return super().release(now)

    def send_target(
        self, q: Sequence[float] | FloatArray, now: float, obj: str | None = None
    ) -> FloatArray:
        """ "Send": the planner aims at ``q`` from now on (chunks follow Eq. 12 / 23)."""
        obj = obj or self.object_id
        if obj is None or obj not in self.behaviours:
            raise ConfigError(f"{self.id} has no object to command (role {self.role.value})")
        qa = self.behaviours[obj].set_target(q, now)
        self._sent_since_request = True
        self.wake(now)
        return qa

    def plan_preview(
        self, q: Sequence[float] | FloatArray, now: float, obj: str | None = None
    ) -> Plan | None:
        """ "Plan": the setpoints "Send" would produce now and their predicted trajectory."""
        obj = obj or self.object_id
        if obj is None or obj not in self.book:
            return None
        p = self.book.predictor(obj)
        m = p.last_measurement
        if m is None:
            return None
        target = self.behaviours[obj].clip(q)
        period = self.settings.command_period_s
        n = round(PLAN_HORIZON_S / period)
        k0, qs = self.planner.preview(obj, target, now, n)  # the planner's lead, tick, tracker
        t0 = k0 * period
        done = np.nonzero(np.abs(qs - target).max(axis=1) < PLAN_TOL_RAD)[0]
        n_used = int(done[0]) + 1 if done.size else n
        t_e = (t0 + period * np.arange(n_used)).astype(np.float64)
        qs = qs[:n_used]
        preview = FastPredictor(p.config, check_limits=False)
        preview.update(m)
        known = [
            (i, float(k) * p.dt, g)
            for i, (k, g) in enumerate(zip(p.schedule.ticks, p.schedule.goals, strict=True))
            if float(k) * p.dt < t0 - 1e-9
        ]
        preview.add_setpoints(
            [
                *known,
                *(
                    (("plan", i), float(t), sp)
                    for i, (t, sp) in enumerate(zip(t_e, qs, strict=True))
                ),
            ]
        )
        t_start = max(now, m.t_m)
        traj = preview.trajectory(t_start, float(t_e[-1]) + 1.0, 0.1)
        return Plan(t_e=t_e, setpoints=qs, t=traj.t, q=traj.q)

"""One operator console: a viser server in the browser, a client of the mediation server.

Theory of operation
-------------------
:class:`ConsoleApp` owns three things and runs them on one asyncio loop:

* an :class:`~mmteleop.console.app.client_ui.OperatorClient` (the scripted client's session
  with a :class:`~mmteleop.console.operators.operator.HumanAgent`): it joins the server with the
  operator's token and follows the group table and roles the server sends;
* a :class:`viser.ViserServer` on its own port (default 8081; viser takes the next
  free port when that one is busy, :attr:`ConsoleApp.url` is the real one) with
  the scene (:mod:`mmteleop.console.app.scene`) and the panel
  (:mod:`mmteleop.console.app.controls`);
* the update loop (``rate_hz``, 32 by default, so that scheduling jitter on a busy
  machine still leaves >= 30 frames per second): it reads the agent and poses the
  drawings. The panel (texts, enabled controls) refreshes at 4 Hz, the trails
  and plots at 2 Hz, the e-stop state (``GET /health``) at 1 Hz.

In an SM/MS group (several objects, one console) the "Command object" dropdown
picks the object the sliders, gizmo, target ghost, "Plan" and "Send" act on
(:attr:`ConsoleApp.selected`); it falls back to the group's first object when the
group table no longer lists the chosen one.

GUI actions are handed to the client's loop (:meth:`OperatorClient.act`) and go
through the agent's normal paths; the answer of the node is shown as it comes.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from mmteleop.checks import FloatArray
from mmteleop.console.agent import information
from mmteleop.console.agent.book import GhostBasis
from mmteleop.console.app.client_ui import OperatorClient
from mmteleop.console.app.controls import ConsolePanel
from mmteleop.console.app.page_gate import PageGate, env_allowed, gated_viser_server
from mmteleop.console.app.scene import (
    LOW_POLY_DPR,
    MEASURED,
    MONITOR,
    PREDICTED,
    SHARED,
    TARGET,
    ArmDrawing,
    SceneLabel,
    Trail,
    add_marker,
    base_of,
    ghost_style,
    setup_stage,
)
from mmteleop.console.app.status_view import arm_label, known_ahead, panel_view
from mmteleop.console.operators.operator import HumanAgent, HumanBehaviour, Plan
from mmteleop.errors import ConfigError
from mmteleop.hosts import is_loopback_name
from mmteleop.messages import GroupRole
from mmteleop.robot_model.model import load_arm

PANEL_PERIOD_S = 0.25
SLOW_PERIOD_S = 0.5
HEALTH_PERIOD_S = 1.0
TRAIL_STEP_S = 0.1  # [s] sampling of the predicted trajectory drawn as a trail
TRAIL_MAX_S = 30.0  # [s] longest trail drawn


@dataclass
class LoopStats:
    """What the update loop did (for the benchmark and the status panel)."""

    frames: int = 0
    scene_s: float = 0.0  # [s] Python time spent posing drawings, in total
    started: float = field(default_factory=time.perf_counter)
    periods: deque[float] = field(default_factory=lambda: deque(maxlen=300))

    @property
    def rate_hz(self) -> float:
        """Mean rate over the last periods [Hz]."""
        p = list(self.periods)
        return len(p) / sum(p) if p and sum(p) > 0 else 0.0


@dataclass
class _ObjectView:
    measured: ArmDrawing
    predicted: ArmDrawing
    target: ArmDrawing
    shared: ArmDrawing
    trail: Trail
    plan_trail: Trail
    shared_trail: Trail
    label: SceneLabel
    monitor: bool = False


def check_bind(host: str, allow_remote: bool) -> None:
    """Refuse to serve a console page beyond loopback unless explicitly allowed.

    The page holds the operator's authority (its token). Only a browser that opened
    the printed URL (its session key, :mod:`mmteleop.console.app.page_gate`) may drive it, but over
    plain HTTP beyond this machine the key can be read on the way. The normal
    multi-site set-up runs
    ``mmteleop console`` on each operator's own machine, on loopback, joining the
    server over the network. ``allow_remote`` binds anyway, with a warning.
    """
    if is_loopback_name(host):
        return
    if not allow_remote:
        raise ConfigError(
            f"the console would serve on {host!r}, beyond this machine: its page holds the "
            "operator's authority and its key would travel in clear. Run `mmteleop console` on the "
            "operator's own machine (loopback), or pass --allow-remote to bind anyway"
        )
    print(
        f"WARNING: console bound to {host}: its page's key travels in clear over HTTP, and "
        "whoever reads it operates with the console's token; keep it on a trusted network",
        file=sys.stderr,
        flush=True,
    )


def estop_text(health: dict[str, Any]) -> str | None:
    """Who holds the e-stop, from ``GET /health`` (``"pressed by c1, c3"``; None: released)."""
    if not health.get("estop"):
        return None
    pressers = [str(p) for p in health.get("estop_by") or ()]
    return f"pressed by {', '.join(pressers)}" if pressers else "pressed"


class ConsoleApp:
    """One operator's browser console (see module doc).

    Args:
        server_url: the mediation server, ``http://127.0.0.1:8000``.
        console_id: the operator's console id.
        token: its operator token.
        host, port: where the console serves (``port=0``: any free port).
        allow_remote: allow a non-loopback ``host`` (see :func:`check_bind`).
        low_poly: collision meshes, no shadows (headless browsers, slow machines).
        rate_hz: update loop rate [Hz].
        scripted: the scenario's scripted behaviour operates the console; the page
            only watches it (``mmteleop up --scripted``).
        allowed_origins: origins / hosts the page may also be used from (a proxy's),
            besides the bind address and ``MMTELEOP_CONSOLE_ORIGINS``
            (:class:`mmteleop.console.app.page_gate.PageGate`, docs/security.md "Console pages").
    """

    def __init__(
        self,
        server_url: str,
        console_id: str,
        token: str,
        *,
        host: str = "127.0.0.1",
        port: int = 8081,
        low_poly: bool = False,
        rate_hz: float = 32.0,
        allow_remote: bool = False,
        scripted: bool = False,
        allowed_origins: tuple[str, ...] = (),
    ) -> None:
        check_bind(host, allow_remote)
        # Only the operator's browser may drive the page: Host, Origin, session key.
        self.gate = PageGate(host, (*env_allowed(), *allowed_origins))
        self.client = OperatorClient(server_url, console_id, token, scripted=scripted)
        self.console_id = console_id
        self.host = host
        self.port = port
        self.low_poly = low_poly
        self.rate_hz = rate_hz
        self.viser: viser.ViserServer | None = None
        self.panel: ConsolePanel | None = None
        self.stats = LoopStats()
        self.started = asyncio.Event()
        self._views: dict[str, _ObjectView] = {}
        self._plan: Plan | None = None
        self._plan_obj: str | None = None
        self.gui_sends = 0  # "Send" presses that reached the agent (the UI's own count)
        self.selected: str | None = None  # the object the panel commands (None: group's first)
        self._estop: str | None = None
        self._delays: deque[tuple[float, float, float, float, float]] = deque(maxlen=1200)
        self._basis: deque[tuple[float, float]] = deque(maxlen=1200)
        self._next_panel = self._next_slow = self._next_health = 0.0
        self._health_task: asyncio.Task[None] | None = None
        self._stop = asyncio.Event()
        self._target_seen = -1
        self._behaviour_seen: tuple[str | None, int] = (None, -1)  # object, its revision shown

    @property
    def url(self) -> str:
        """The console's real URL (after :meth:`run` started it), with its session key
        (``/k/<key>/``, docs/security.md "Console pages");
        in low-poly mode it asks the page to draw at
        :data:`~mmteleop.console.app.scene.LOW_POLY_DPR`."""
        return self._url(with_key=True)

    @property
    def public_url(self) -> str:
        """The console's URL without the key (what the overview page may list)."""
        return self._url(with_key=False)

    def _url(self, *, with_key: bool) -> str:
        port = self.port if self.viser is None else self.viser.get_port()
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"?fixedDpr={LOW_POLY_DPR:g}" if self.low_poly else ""
        path = self.gate.url_path() if with_key else "/"
        return f"http://{host}:{port}{path}{query}"

    def drawing(self, obj: str, kind: str) -> ArmDrawing:
        """Object ``obj``'s drawing of ``kind``: measured, predicted, target or shared."""
        return getattr(self._views[obj], kind)

    def label(self, obj: str) -> str:
        """The text of object ``obj``'s label in the scene."""
        return str(self._views[obj].label.text)

    def stop(self) -> None:
        self._stop.set()
        self.client.stop()

    # -- running ---------------------------------------------------------------------------
    async def run(self) -> None:
        """Join the server, serve the console, update it until :meth:`stop`."""
        client_task = asyncio.create_task(self.client.run(), name=f"client-{self.console_id}")
        try:
            await self.client.ready.wait()
            if self.client.failure is not None:
                await client_task  # raises the client's error
            self._build()
            self.started.set()
            with contextlib.suppress(Exception):
                await self.client.post(
                    "/overview/consoles", {"console_id": self.console_id, "url": self.public_url}
                )
            await self._loop()
        finally:
            self.client.stop()
            client_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await client_task
            if self.viser is not None:
                self.viser.stop()

    def _build(self) -> None:
        agent = self.client.human
        sc = self.client.scenario
        assert agent is not None and sc is not None
        srv: viser.ViserServer = gated_viser_server(
            self.gate,
            host=self.host,
            port=self.port,
            label=f"mmteleop {self.console_id}",
            verbose=False,
        )
        self.viser = srv
        setup_stage(srv, len(sc.object_ids), low_poly=self.low_poly)
        for i, obj in enumerate(sc.object_ids):
            arm = agent.objects[obj].arm
            base = base_of(i)
            lp = self.low_poly
            self._views[obj] = _ObjectView(
                measured=ArmDrawing(
                    srv, f"{obj}/measured", arm, base=base, color=MEASURED, low_poly=lp
                ),
                predicted=ArmDrawing(
                    srv,
                    f"{obj}/predicted",
                    arm,
                    base=base,
                    color=PREDICTED,
                    opacity=0.35,
                    low_poly=lp,
                ),
                target=ArmDrawing(
                    srv, f"{obj}/target", arm, base=base, color=TARGET, opacity=0.3, low_poly=lp
                ),
                shared=ArmDrawing(
                    srv, f"{obj}/shared", arm, base=base, color=SHARED, opacity=0.25, low_poly=lp
                ),
                trail=Trail(srv, f"/{obj}_trail_pred", PREDICTED),
                plan_trail=Trail(srv, f"/{obj}_trail_plan", TARGET),
                shared_trail=Trail(srv, f"/{obj}_trail_shared", SHARED),
                label=SceneLabel(srv, f"/{obj}_label", f"{obj}", position=base),
            )
            v = self._views[obj]
            for d in (v.predicted, v.target, v.shared):
                d.visible = False
        first = sc.object_ids[0]
        main = self._views[first]
        self.ee_marker = add_marker(srv, "/ee_measured", length=0.1, low_poly=self.low_poly)
        self.panel = ConsolePanel(
            srv,
            self.console_id,
            main.measured.arm,
            self._on_action,
            ee_world=main.measured.ee_world,
            base=main.measured.base,
            object_id=first,
            on_select=self._on_select,
        )

    def _on_select(self, obj: str) -> None:
        """The "Command object" dropdown changed (viser worker thread)."""
        self.client.act(lambda a, now: self._select(a, obj))

    def commanded_object(self, a: HumanAgent) -> str | None:
        """The object the panel commands: the chosen one while the group lists it."""
        objs = a.commanded()
        if self.selected in objs:
            return self.selected
        return a.object_id

    def _select(self, a: HumanAgent, obj: str) -> None:
        """Command ``obj``: sliders of its arm, gizmo at its end effector, its target."""
        panel = self.panel
        if panel is None or obj not in a.commanded() or obj not in self._views:
            return
        self.selected = obj
        self._panel_object(a, obj)

    def _panel_object(self, a: HumanAgent, obj: str) -> None:
        panel, v = self.panel, self._views[obj]
        assert panel is not None
        arm = load_arm(a.objects[obj].arm)
        b = a.behaviours[obj]
        q = b.current if isinstance(b, HumanBehaviour) else np.asarray(arm.home)
        if old := self._views.get(panel.object_id or ""):
            old.target.visible = False
            for trail in (old.trail, old.plan_trail, old.shared_trail):
                trail.set(None)
        panel.select(obj, arm, q, ee_world=v.measured.ee_world, base=v.measured.base)
        self._behaviour_seen = (obj, b.revision)
        self._plan = None
        self._target_seen = -1

    def _on_action(self, name: str) -> None:
        """A button was pressed (viser worker thread)."""
        panel = self.panel
        assert panel is not None
        if name == "request":
            self.client.act(lambda a, now: a.request_control(now))
        elif name == "release":
            self.client.act(lambda a, now: a.release(now))
        elif name == "send":
            obj, q = panel.command()
            self.client.act(lambda a, now: self._send(a, q, now, obj))
        elif name == "plan":
            obj, q = panel.command()
            self.client.act(lambda a, now: self._preview(a, q, now, obj))
        elif name == "reset_target":
            self.client.act(lambda a, now: self._reset_target(a))
        elif name in ("estop", "reset_estop"):
            path = "/safety/estop" if name == "estop" else "/safety/reset"
            loop = self.client.loop
            if loop is not None:
                asyncio.run_coroutine_threadsafe(self._safety(path), loop)

    def _send(self, a: HumanAgent, q: FloatArray, now: float, obj: str | None = None) -> None:
        obj = obj or a.object_id
        if not a.may_send or obj not in a.commanded():
            return
        a.send_target(q, now, obj)
        self._plan, self._plan_obj = a.plan_preview(q, now, obj), obj
        self.gui_sends += 1

    def _preview(self, a: HumanAgent, q: FloatArray, now: float, obj: str | None = None) -> None:
        obj = obj or a.object_id
        if obj is not None and obj not in a.commanded():
            return
        self._plan, self._plan_obj = a.plan_preview(q, now, obj), obj

    def _reset_target(self, a: HumanAgent) -> None:
        obj = self.commanded_object(a) or next(iter(a.objects))
        s = a.latest.get(obj)
        if s is not None and self.panel is not None:
            # Clipped as "Send" clips (mmteleop.console.operators.operator.HumanBehaviour.clip): the
            # sliders
            # show exactly what "Send" would send.
            self.panel.set_target(a.behaviours[obj].clip(np.asarray(s.q)))

    async def _safety(self, path: str) -> None:
        body = {"reason": "pressed in the console"} if path.endswith("estop") else None
        ans = await self.client.post(path, body)
        if "status" in ans and self.panel is not None:
            self.panel.estop_md.content = f"e-stop: {ans.get('detail')}"
        self._next_health = 0.0

    async def _poll_health(self) -> None:
        try:
            h = await self.client.health()
            if h is not None:
                self._estop = estop_text(h)
        finally:
            self._health_task = None

    async def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.perf_counter()
        deadline = last
        while not self._stop.is_set():
            t0 = time.perf_counter()
            self.stats.periods.append(t0 - last)
            last = t0
            self.update()
            self.stats.frames += 1
            if time.monotonic() >= self._next_health and self._health_task is None:
                # In the background: an HTTP round trip must not stall a frame.
                self._next_health = time.monotonic() + HEALTH_PERIOD_S
                self._health_task = asyncio.create_task(self._poll_health())
            # Fixed-rate schedule: a late frame shortens the next wait (no drift).
            deadline = max(deadline + period, time.perf_counter() - period)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), max(0.0, deadline - time.perf_counter()))

    # -- one frame -------------------------------------------------------------------------
    def update(self) -> None:
        """Pose every drawing from the agent's state now; refresh panel, trails, plots.

        The frame's messages go out as one atomic batch (viser's ``atomic``): the browser
        applies them in one frame, and the socket's sender is woken once per frame
        instead of once per message (a pose is one message per joint and drawing).
        """
        agent, panel = self.client.human, self.panel
        if agent is None or panel is None or not self.client.connected:
            return
        assert self.viser is not None
        with self.viser.atomic():
            self._update(agent, panel)

    def _update(self, agent: HumanAgent, panel: ConsolePanel) -> None:
        now = self.client.now()
        t0 = time.perf_counter()
        obj = self.commanded_object(agent)
        if obj is not None and obj != panel.object_id and obj in self._views:
            self._panel_object(agent, obj)  # the group changed: back to its first object
        group_objs = set(agent.group.objects) if agent.group else set()
        basis = agent.basis(now)
        # Labels change with the panel (4 Hz): a label's text is re-laid out in the
        # browser on every change, and "measured 2.1 s ago" would change 10 times a second.
        labels = time.monotonic() >= self._next_panel
        for o, v in self._views.items():
            s = agent.latest.get(o)
            if s is None:
                continue
            monitor = o not in group_objs
            if monitor != v.monitor:
                v.monitor = monitor
                for m in v.measured.meshes:
                    m.color = MONITOR if monitor else MEASURED
            v.measured.set_q(np.asarray(s.q))
            q_pred = agent.predicted_now(now) if o == agent.object_id else None
            if q_pred is None:
                q_pred = agent.predicted_of(o, max(now, s.t_m))
            v.predicted.visible = q_pred is not None
            if q_pred is not None:
                v.predicted.set_q(q_pred)
                # The group's object: the ghost says what it rests on; another one
                # (an SM/MS group's second arm, a monitored one) by its own book.
                if o == agent.object_id:  # drawn as uncertain while information is missing
                    complete = information.of_agent(agent, now, basis).complete
                    v.predicted.set_style(*ghost_style(basis.kind.value, complete))
                else:
                    b = agent.basis_of(o, now)
                    v.predicted.set_style(*ghost_style(b.kind.value))
            shared = agent.shared.get(o)
            show_shared = shared is not None and shared.t_e[0] - 1.0 <= now <= shared.t_e[-1] + 2.0
            v.shared.visible = show_shared
            if show_shared and shared is not None:
                k = int(np.clip(np.searchsorted(shared.t_e, now), 0, len(shared.t_e) - 1))
                v.shared.set_q(shared.q[k])
            if labels:
                text = arm_label(o, now - s.t_m, monitor, basis, now, own=o == agent.object_id)
                if v.label.text != text:
                    v.label.text = text
            if o == obj:
                m = v.measured.ee_world(np.asarray(s.q))
                self.ee_marker.position = np.array(m.translation)
        if obj is not None:
            v = self._views[obj]
            held = agent.behaviours.get(obj)
            if held is not None and self._behaviour_seen != (obj, held.revision):
                # The target changed outside the panel (first sample, "Request control",
                # the grant, a send clipped to the limits): show the target it holds.
                self._behaviour_seen = (obj, held.revision)
                panel.set_target(held.current)
            if panel.target_version != self._target_seen:
                self._target_seen = panel.target_version
                v.target.set_q(panel.target)
            v.target.visible = agent.role in (GroupRole.PRIMARY, GroupRole.AUXILIARY)
        self.stats.scene_s += time.perf_counter() - t0
        mono = time.monotonic()
        if mono >= self._next_panel:
            self._next_panel = mono + PANEL_PERIOD_S
            panel.set_objects(agent.commanded())
            panel.show(
                panel_view(
                    agent,
                    now,
                    self.client.stats,
                    estop=self._estop,
                    loop_hz=self.stats.rate_hz,
                    scripted=self.client.scripted_behaviour,
                    ended_at=self.client.scenario.end_s if self.client.scenario else None,
                )
            )
        if mono >= self._next_slow:
            self._next_slow = mono + SLOW_PERIOD_S
            self._slow(agent, now)

    def _slow(self, agent: HumanAgent, now: float) -> None:
        obj = self.commanded_object(agent)
        panel = self.panel
        assert panel is not None
        if obj is not None:
            v = self._views[obj]
            traj = agent.trail_of(obj, now, TRAIL_MAX_S, TRAIL_STEP_S)
            v.trail.set(v.predicted.ee_path(traj.q) if traj is not None else None)
            plan = self._plan if self._plan_obj == obj else None
            v.plan_trail.set(v.target.ee_path(plan.q) if plan is not None else None)
            sh = agent.shared.get(obj)
            if sh is not None and sh.t_e[-1] > now:
                future = sh.q[sh.t_e >= now][::2]
                v.shared_trail.set(v.shared.ee_path(future))
            else:
                v.shared_trail.set(None)
            tau_u = agent.delays.get(agent.id, obj)
            tau_d = agent.delays.get(obj, agent.id)
            node = agent.delays.get(agent.id, agent.node_id)
            tau_T = agent.tau_T()
            nan = float("nan")
            self._delays.append((now, tau_u or nan, tau_d or nan, node or nan, tau_T or nan))
            b = agent.basis(now)
            if b.kind is not GhostBasis.NONE:
                self._basis.append((now, known_ahead(b, now)))
        errs = np.array(agent.errors, dtype=np.float64).reshape(-1, 3)[-600:]
        panel.plot(
            errs,
            np.array(self._delays, dtype=np.float64).reshape(-1, 5)[-600:],
            np.array(self._basis, dtype=np.float64).reshape(-1, 2)[-600:],
        )

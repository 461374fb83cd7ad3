"""Session-log rows as Foxglove topics (the live stream and the MCAP export share it).

:class:`LogChannels` turns one row of the session log (:mod:`mmteleop.server.live.sessionlog`)
at a time into messages on :class:`~mmteleop.recording.Channels` (topics listed in
:mod:`mmteleop.recording`; docs/architecture.md, "Recordings"). It keeps only what
it needs to join rows (each setpoint's ``t_e`` and ``t_s`` until the arm reports its
``t_r``, ``t_E`` and ``t'_E``; the role announcements seen), so it can follow a live
log row by row as well as read a finished one:

=====================================  ===================================================
row (``dir``, ``kind``)                 topic
=====================================  ===================================================
``sample``                              ``/<arm>/joint_states``, the arm's link frames on
                                        ``/tf`` (``<arm>/arm/<link>``) and ``/scene``,
                                        at the sample stamp ``t_m``
``in`` command sequence to an arm       ``/commands`` (one message per sequence)
``emit`` execution report               ``/<arm>/stamps``: the five stamps of the setpoint
                                        (``t_e``, ``t_s``, ``t_r``, ``t_E``, ``t'_E``)
``in`` / ``emit`` request, grant,       ``/permission`` (with ``from`` and ``to``)
deny, queued, release, released,
permission
``in`` group roles                      ``/roles`` (one per announcement)
``in`` delay row                        ``/<console>/delay_row``
``emit`` rejection, ``reject``          ``/rejections``
``event`` e-stop, reset                 ``/estop``
other ``event``                         ``/events``
=====================================  ===================================================

Probes, echoes and the copies delivered to consoles (``out``) are left out: they
repeat what the rows above carry.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mmteleop.recording import ARM_SPACING_M, MEASURED_RGBA, Channels, LinkPose
from mmteleop.robot_model.model import ArmModel, load_arm
from mmteleop.scenarios.schema.config import Scenario

__all__ = ["PERMISSION_KINDS", "ArmDrawing", "LogChannels"]

PERMISSION_KINDS = frozenset(
    {"operation_request", "grant", "deny", "queued", "release", "released", "permission"}
)
"""Message kinds that go to ``/permission``."""


class ArmDrawing:
    """The scenario's arms, placed side by side along y as the consoles draw them."""

    def __init__(self, scenario: Scenario) -> None:
        self.arms: dict[str, ArmModel] = {o.id: load_arm(o.arm) for o in scenario.objects}
        self.base_y = {g: ARM_SPACING_M * i for i, g in enumerate(scenario.object_ids)}

    def links(self, obj: str, q: Sequence[float]) -> list[LinkPose]:
        """Every link of ``obj`` at angles ``q`` [rad], in the world frame."""
        y0 = self.base_y[obj]
        return [
            (p.name, (float(p.position[0]), float(p.position[1]) + y0, float(p.position[2])),
             tuple(float(v) for v in p.wxyz))
            for p in self.arms[obj].fk(np.asarray(q, dtype=np.float64))
        ]  # fmt: skip

    def draw(self, ch: Channels, t: float, obj: str, prefix: str, q: Sequence[float],
             rgba: tuple[float, float, float, float], dq: Sequence[float] | None = None,
             topic: str | None = None) -> None:  # fmt: skip
        """Joint states of ``obj`` on ``topic`` (if given) and its frames under ``prefix``."""
        arm = self.arms[obj]
        q = list(q)[: arm.nq]
        if topic is not None:
            ch.joint_states(
                t, topic, arm.joint_names, q, None if dq is None else list(dq)[: arm.nq]
            )
        ch.arm(t, prefix, self.links(obj, q), rgba)


def _finite(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


class LogChannels:
    """Session-log rows to topics, one row at a time, in log order.

    Args:
        scenario: The session's scenario (its arms and party ids).
        channels: Where the messages go.
    """

    def __init__(self, scenario: Scenario, channels: Channels) -> None:
        self.channels = channels
        self.drawing = ArmDrawing(scenario)
        self.objects = set(scenario.object_ids)
        self.consoles = set(scenario.console_ids)
        self._sent: dict[tuple[str, str, str, int], tuple[float, float | None]] = {}
        self._roles: set[tuple[str, float]] = set()

    def row(self, t: float, dir: str, src: str | None, dst: str | None, kind: str | None,
            body: str | None) -> None:  # fmt: skip
        """One row (the ``events`` columns that matter); rows with no topic are skipped."""
        if kind is None or dir in ("out", "deliver", "drop"):
            return
        if dir == "sample":
            self._sample(body)
        elif dir == "event":
            self._event(t, src, dst, kind, body)
        elif dir == "reject":
            data = _decode(body)
            self._log(t, "/rejections", {"from": src, "to": dst, "kind": "refused_input",
                                         "reason": data.get("code", kind),
                                         "detail": data.get("detail")})  # fmt: skip
        elif dir not in ("in", "emit"):
            return
        elif kind == "command_sequence" and dst in self.objects:
            self._commands(t, dst, _decode(body))
        elif kind == "execution_report":
            self._report(t, src, dst, _decode(body))
        elif kind in PERMISSION_KINDS:
            data = _decode(body)
            data.pop("version", None)
            states = data.pop("states", None)
            if isinstance(states, list):
                data["n_states"] = len(states)
            self._log(t, "/permission", {"kind": kind, "from": src, "to": dst, **data})
        elif kind == "group_roles":
            data = _decode(body)
            key = (str(src), float(data.get("t_s", t)))
            if key not in self._roles:  # one announcement goes to every console
                self._roles.add(key)
                data.pop("version", None)
                self._log(t, "/roles", {"from": src, **data})
        elif kind == "delay_row" and src in self.consoles:
            data = _decode(body)
            data.pop("version", None)
            data.pop("kind", None)
            self._log(t, f"/{src}/delay_row", data)
        elif kind == "rejection":
            data = _decode(body)
            data.pop("version", None)
            self._log(t, "/rejections", {"from": src, "to": dst, **data})

    # -- rows -------------------------------------------------------------------------
    def _log(self, t: float, topic: str, payload: dict[str, Any]) -> None:
        self.channels.event(max(0.0, t), topic, payload)

    def _sample(self, body: str | None) -> None:
        s = _decode(body)
        obj, t_m = s.get("object_id"), _finite(s.get("t_m"))
        q = s.get("q")
        if obj not in self.drawing.arms or t_m is None or not isinstance(q, list):
            return
        dq = s.get("dq")
        dq = dq if isinstance(dq, list) and len(dq) == len(q) else None
        self.drawing.draw(self.channels, max(0.0, t_m), obj, f"{obj}/arm", q, MEASURED_RGBA,
                          dq, topic=f"/{obj}/joint_states")  # fmt: skip

    def _commands(self, t: float, obj: str, seq: dict[str, Any]) -> None:
        origin, seq_id = str(seq.get("origin")), str(seq.get("seq_id"))
        cmds = []
        for c in seq.get("commands") or ():
            index, t_e, t_s = int(c.get("index", -1)), _finite(c.get("t_e")), _finite(c.get("t_s"))
            cmds.append({"index": index, "t_e": t_e, "t_s": t_s})
            if t_e is not None:
                self._sent[(obj, origin, seq_id, index)] = (t_e, t_s)
        self._log(t, "/commands", {"seq_id": seq_id, "origin": origin, "object": obj,
                                   "shared": bool(seq.get("shared", False)),
                                   "fused_from": list(seq.get("fused_from") or ()),
                                   "commands": cmds})  # fmt: skip

    def _report(self, t: float, arm: str | None, origin: str | None, rep: dict[str, Any]) -> None:
        if arm not in self.objects:
            return
        key = (arm, str(origin), str(rep.get("seq_id")), int(rep.get("index", -1)))
        t_e, t_s = self._sent.get(key, (None, None))
        t_r, t_E, t_stable = (_finite(rep.get(k)) for k in ("t_r", "t_E", "t_E_stable"))
        self._log(t, f"/{arm}/stamps", {
            "seq_id": key[2], "index": key[3], "origin": origin, "status": rep.get("status"),
            "t_e": t_e, "t_s": t_s, "t_r": t_r, "t_E": t_E, "t_E_stable": t_stable,
            "uplink_s": _diff(t_r, t_s), "margin_s": _diff(t_e, t_r), "late_s": _diff(t_E, t_e),
            "settle_s": _diff(t_stable, t_E),
        })  # fmt: skip

    def _event(self, t: float, src: str | None, dst: str | None, kind: str,
               body: str | None) -> None:  # fmt: skip
        data = _decode(body)
        if kind in ("estop", "reset"):
            self._log(
                t,
                "/estop",
                {
                    "event": kind,
                    "by": src,
                    "latched": kind == "estop",
                    "reason": data.get("reason"),
                    "latched_by": data.get("latched_by") or data.get("estop_by"),
                },
            )
        else:  # fmt: skip
            self._log(t, "/events", {"event": kind, "src": src, "dst": dst,
                                     "detail": json.dumps(data, sort_keys=True)})  # fmt: skip


def _decode(body: str | None) -> dict[str, Any]:
    if not body:
        return {}
    try:
        data = json.loads(body)
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}

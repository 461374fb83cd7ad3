"""A session as a Foxglove-readable MCAP recording (joint states, frames, events).

One :class:`Recording` writes one ``.mcap`` file through the Foxglove SDK
(``foxglove-sdk``), with Foxglove's well-known schemas where they exist and JSON
with a JSON schema elsewhere, so Foxglove's panels read it without set-up (the plot
panel takes any numeric field, e.g. ``/c1/error.e_abs_mdeg``). Log times are the
session time in nanoseconds. The topics the project writes (the callers choose the
data; see docs/architecture.md, "Recordings"):

==============================  ====================  =====================================
topic                           schema                what
==============================  ====================  =====================================
``/<arm>/joint_states``         foxglove.JointStates  the arm as measured (or true, virtual)
``/<console>/ghost/joint_states`` foxglove.JointStates  the console's predicted-now ghost
``/<console>/ghost/basis``      JSON                  what the ghost rests on
``/<console>/error``            JSON                  prediction error [mdeg]
``/<console>/delays``           JSON                  the console's delay estimates [s]
``/commands``                   JSON                  command sequences with their stamps
``/permission``                 JSON                  requests, grants, denies, releases
``/roles``                      JSON                  role announcements of the primaries
``/estop``                      JSON                  e-stops and resets
``/tf``                         foxglove.FrameTransforms  every link of every drawn arm
``/scene``                      foxglove.SceneUpdate  each drawn arm as a line skeleton
==============================  ====================  =====================================

Nothing here knows the robot: callers pass link poses (``robot_model`` computes
them) and plain dictionaries.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import foxglove
from foxglove.channels import (
    FrameTransformsChannel,
    JointStatesChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    JointState,
    JointStates,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from mmteleop.errors import ConfigError

__all__ = ["WORLD_FRAME", "LinkPose", "Recording"]

WORLD_FRAME = "world"

LinkPose = tuple[str, Sequence[float], Sequence[float]]
"""One link: ``(name, position xyz [m], orientation wxyz)`` in the world frame."""


def _stamp(t_s: float) -> tuple[Timestamp, int]:
    if not math.isfinite(t_s) or t_s < 0:
        raise ConfigError(f"recording times must be finite session times >= 0 s, got {t_s!r}")
    ns = round(t_s * 1e9)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000), ns


class Recording:
    """An open ``.mcap`` file (use as a context manager, or call :meth:`close`).

    Args:
        path: The file to write (replaced if it exists).
        metadata: Key/value strings stored in the file's ``mmteleop`` metadata record
            (scenario, seed, source, ...).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._context = foxglove.Context()
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=self._context)
        if metadata:
            self._writer.write_metadata("mmteleop", {k: str(v) for k, v in metadata.items()})
        self._joints: dict[str, JointStatesChannel] = {}
        self._json: dict[str, foxglove.Channel] = {}
        self._tf = FrameTransformsChannel("/tf", context=self._context)
        self._scene = SceneUpdateChannel("/scene", context=self._context)
        self.counts: dict[str, int] = {}

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Finish the file (its index and summary)."""
        self._writer.close()

    def _count(self, topic: str) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # -- messages --------------------------------------------------------------------
    def joint_states(
        self, t_s: float, topic: str, names: Sequence[str], q: Sequence[float]
    ) -> None:
        """Joint angles [rad] at session time ``t_s`` on ``topic`` (JointStates)."""
        ch = self._joints.get(topic)
        if ch is None:
            ch = self._joints[topic] = JointStatesChannel(topic, context=self._context)
        stamp, ns = _stamp(t_s)
        joints = [JointState(name=n, position=float(v)) for n, v in zip(names, q, strict=True)]
        ch.log(JointStates(timestamp=stamp, joints=joints), log_time=ns)
        self._count(topic)

    def event(self, t_s: float, topic: str, payload: Mapping[str, Any]) -> None:
        """A JSON message at ``t_s`` on ``topic`` (its schema: the first payload's keys)."""
        ch = self._json.get(topic)
        if ch is None:
            schema = {
                "type": "object",
                "title": topic.strip("/").replace("/", "."),
                "properties": {k: _json_type(v) for k, v in payload.items()},
            }
            ch = self._json[topic] = foxglove.Channel(topic, schema=schema, context=self._context)
        _, ns = _stamp(t_s)
        ch.log(json.loads(json.dumps(payload, default=str)), log_time=ns)
        self._count(topic)

    def arm(
        self,
        t_s: float,
        prefix: str,
        links: Sequence[LinkPose],
        rgba: tuple[float, float, float, float],
    ) -> None:
        """One drawn arm: a frame per link under ``prefix`` (``/tf``) and a line skeleton
        through the link origins (``/scene``, entity ``prefix``)."""
        stamp, ns = _stamp(t_s)
        tfs = [
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=f"{prefix}/{name}",
                translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=Quaternion(x=float(r[1]), y=float(r[2]), z=float(r[3]), w=float(r[0])),
            )
            for name, p, r in links
        ]
        self._tf.log(FrameTransforms(transforms=tfs), log_time=ns)
        self._count("/tf")
        line = LinePrimitive(
            type=LinePrimitiveLineType.LineStrip,
            pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1)),
            thickness=0.02,
            scale_invariant=False,
            points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for _, p, _ in links],
            color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        )
        entity = SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id=prefix, lines=[line])
        self._scene.log(SceneUpdate(entities=[entity]), log_time=ns)
        self._count("/scene")


def _json_type(v: object) -> dict[str, str]:
    if isinstance(v, bool):
        return {"type": "boolean"}
    if isinstance(v, int | float):
        return {"type": "number"}
    if isinstance(v, str):
        return {"type": "string"}
    if isinstance(v, list | tuple):
        return {"type": "array"}
    if v is None:
        return {}
    return {"type": "object"}

"""A session as a Foxglove-readable MCAP recording (joint states, frames, events).

:class:`Channels` logs the topics below into a Foxglove SDK context (whatever sinks
it has: a file, a live WebSocket server); one :class:`Recording` writes them to one
``.mcap`` file through the Foxglove SDK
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
``/<console>/delay_row``        JSON                  the delay row a console reported [s]
``/commands``                   JSON                  command sequences with their stamps
``/<arm>/stamps``               JSON                  each setpoint's five stamps [s]
``/permission``                 JSON                  requests, grants, denies, releases
``/roles``                      JSON                  role announcements of the primaries
``/estop``                      JSON                  e-stops and resets
``/events``                     JSON                  other session events (live logs)
``/tf``                         foxglove.FrameTransforms  every link of every drawn arm
``/scene``                      foxglove.SceneUpdate  each drawn arm as a line skeleton
==============================  ====================  =====================================

Nothing here knows the robot: callers pass link poses (``robot_model`` computes
them) and plain dictionaries.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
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

__all__ = [
    "ARM_SPACING_M",
    "GHOST_RGBA",
    "MEASURED_RGBA",
    "WORLD_FRAME",
    "Channels",
    "LinkPose",
    "Recording",
    "read_frame_ids",
    "read_joint_states",
]

WORLD_FRAME = "world"
ARM_SPACING_M = 1.2  # [m] arms stand side by side along y (as the consoles draw them)
MEASURED_RGBA = (0.8, 0.8, 0.82, 1.0)
GHOST_RGBA = (0.16, 0.47, 1.0, 0.6)

LinkPose = tuple[str, Sequence[float], Sequence[float]]
"""One link: ``(name, position xyz [m], orientation wxyz)`` in the world frame."""


def _stamp(t_s: float) -> tuple[Timestamp, int]:
    if not math.isfinite(t_s) or t_s < 0:
        raise ConfigError(f"recording times must be finite session times >= 0 s, got {t_s!r}")
    ns = round(t_s * 1e9)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000), ns


class Channels:
    """The topics, logged into ``context`` (its sinks get them: an MCAP file, a live
    WebSocket server). Thread-safe as the SDK's channels are, but one writer at a time.

    Attributes:
        counts: Messages logged per topic.
    """

    def __init__(self, context: foxglove.Context) -> None:
        self._context = context
        self._joints: dict[str, JointStatesChannel] = {}
        self._json: dict[str, foxglove.Channel] = {}
        self._tf = FrameTransformsChannel("/tf", context=self._context)
        self._scene = SceneUpdateChannel("/scene", context=self._context)
        self.counts: dict[str, int] = {}

    def _count(self, topic: str) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # -- messages --------------------------------------------------------------------
    def joint_states(
        self,
        t_s: float,
        topic: str,
        names: Sequence[str],
        q: Sequence[float],
        dq: Sequence[float] | None = None,
    ) -> None:
        """Joint angles [rad] (and velocities [rad/s]) at session time ``t_s`` on
        ``topic`` (JointStates)."""
        ch = self._joints.get(topic)
        if ch is None:
            ch = self._joints[topic] = JointStatesChannel(topic, context=self._context)
        stamp, ns = _stamp(t_s)
        if dq is None:
            joints = [JointState(name=n, position=float(v)) for n, v in zip(names, q, strict=True)]
        else:
            joints = [JointState(name=n, position=float(v), velocity=float(w))
                      for n, v, w in zip(names, q, dq, strict=True)]  # fmt: skip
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


class Recording(Channels):
    """An open ``.mcap`` file (use as a context manager, or call :meth:`close`).

    Args:
        path: The file to write (replaced if it exists).
        metadata: Key/value strings stored in the file's ``mmteleop`` metadata record
            (scenario, seed, source, ...).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        context = foxglove.Context()
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=context)
        if metadata:
            self._writer.write_metadata("mmteleop", {k: str(v) for k, v in metadata.items()})
        super().__init__(context)

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Finish the file (its index and summary)."""
        self._writer.close()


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


# -- reading back (tests, figures) without a protobuf runtime ----------------------------
def _fields(data: bytes) -> Iterator[tuple[int, int | bytes]]:
    """The (field number, value) pairs of one protobuf message: varints as ints,
    length-delimited and fixed-width fields as bytes."""
    pos, n = 0, len(data)

    def varint() -> int:
        nonlocal pos
        shift = value = 0
        while True:
            b = data[pos]
            pos += 1
            value |= (b & 0x7F) << shift
            if b < 0x80:
                return value
            shift += 7

    while pos < n:
        key = varint()
        field, wire = key >> 3, key & 7
        if wire == 0:
            yield field, varint()
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            yield field, data[pos : pos + size]
            pos += size
        elif wire == 2:
            size = varint()
            yield field, data[pos : pos + size]
            pos += size
        else:
            raise ConfigError(f"unsupported protobuf wire type {wire} (field {field})")


def read_joint_states(data: bytes) -> tuple[int, list[str], list[float]]:
    """One ``foxglove.JointStates`` message as :meth:`Channels.joint_states` writes it:
    its timestamp [ns], joint names and positions [rad] (NaN where absent)."""
    t_ns, names, q = 0, [], []
    for field, value in _fields(data):
        if field == 1 and isinstance(value, bytes):
            parts = dict(_fields(value))
            t_ns = int(parts.get(1, 0)) * 1_000_000_000 + int(parts.get(2, 0))
        elif field == 2 and isinstance(value, bytes):
            joint = dict(_fields(value))
            name, pos = joint.get(1, b""), joint.get(2)
            names.append(name.decode() if isinstance(name, bytes) else "")
            q.append(struct.unpack("<d", pos)[0] if isinstance(pos, bytes) else math.nan)
    return t_ns, names, q


def read_frame_ids(data: bytes) -> list[str]:
    """The child frame ids of one ``foxglove.FrameTransforms`` message."""
    out = []
    for field, value in _fields(data):
        if field == 1 and isinstance(value, bytes):
            child = dict(_fields(value)).get(3, b"")
            out.append(child.decode() if isinstance(child, bytes) else "")
    return out

"""A virtual run as a Foxglove recording (``mmteleop simulate ... --mcap FILE``).

Written after the run from what the runner kept (:mod:`mmteleop.recording` lists the
topics): on the recorder grid, every arm's true joint angles (the virtual run's
"measured" arm: its ground truth) and each console's predicted-now ghost, both also
as link frames and line skeletons for the 3D panel (arms stand 1.2 m apart along y,
as in the consoles); each console's prediction error, what its ghost rested on (with
``audit=True``) and its delay estimates; every command sequence sent to an arm with
``t_e`` and ``t_s``, every setpoint the arm applied with ``t_r`` and ``t_E`` (audit),
every completed-and-stable report with ``t'_E``; requests, grants, denies, releases,
permissions and role announcements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    Deny,
    ExecutionReport,
    Grant,
    GroupRoles,
    OperationRequest,
    Permission,
    Queued,
    Release,
    Released,
)
from mmteleop.recording import (
    ARM_SPACING_M,
    GHOST_RGBA,
    MEASURED_RGBA,
    LinkPose,
    Recording,
)
from mmteleop.robot_model.model import ArmModel, load_arm
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace
from mmteleop.scenarios.virtual.runner import VirtualRun

__all__ = ["RecordingSummary", "write_run_mcap"]

_PERMISSION = (OperationRequest, Grant, Deny, Queued, Release, Released, Permission)


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording holds: its file and the messages per topic."""

    path: Path
    counts: dict[str, int]


def _links(arm: ArmModel, q: np.ndarray, base_y: float) -> list[LinkPose]:
    return [
        (p.name, (float(p.position[0]), float(p.position[1]) + base_y, float(p.position[2])),
         tuple(float(v) for v in p.wxyz))
        for p in arm.fk(q)
    ]  # fmt: skip


def _payload(msg: BaseMessage) -> dict[str, Any]:
    return msg.model_dump(mode="json")


def write_run_mcap(run: VirtualRun, trace: FrozenTrace, path: str | Path) -> RecordingSummary:
    """Write ``run`` (finished; made with ``record_messages=True`` for the message
    topics) as an ``.mcap`` file at ``path``."""
    sc = run.scenario
    arms = {o.id: load_arm(o.arm) for o in sc.objects}
    base_y = {g: ARM_SPACING_M * i for i, g in enumerate(sc.object_ids)}
    meta = {"source": "virtual run", "scenario": sc.name, "seed": str(run.seed),
            "duration_s": f"{run.duration_s:g}"}  # fmt: skip
    with Recording(path, meta) as rec:
        t_s = np.asarray(trace.t_s)
        basis = {c: {round(r.t, 6): r for r in rows} for c, rows in run.ghost_log.items()}
        for i, t in enumerate(t_s.tolist()):
            for g, arm in arms.items():
                q = np.asarray(trace.q_true_rad[g][i])[: arm.nq]
                if not np.isfinite(q).all():
                    continue
                rec.joint_states(t, f"/{g}/joint_states", arm.joint_names, q.tolist())
                rec.arm(t, f"{g}/arm", _links(arm, q, base_y[g]), MEASURED_RGBA)
            for c in trace.consoles:
                ct = trace.console(c)
                k = int(ct.object_idx[i])
                if k < 0:
                    continue
                g = trace.objects[k]
                arm = arms[g]
                q_hat = np.asarray(ct.q_hat_rad[i])[: arm.nq]
                if not np.isfinite(q_hat).all():
                    continue
                rec.joint_states(t, f"/{c}/ghost/joint_states", arm.joint_names, q_hat.tolist())
                rec.arm(t, f"{c}/ghost", _links(arm, q_hat, base_y[g]), GHOST_RGBA)
                err = {"object": g, "e_signed_mdeg": float(ct.err_rad[i] * RAD_TO_MDEG),
                       "e_abs_mdeg": float(ct.err_abs_rad[i] * RAD_TO_MDEG)}  # fmt: skip
                rec.event(t, f"/{c}/error", err)
                b = basis[c].get(round(t, 6))
                if b is not None:
                    ahead = (b.known_until_s - t) if b.known_until_s is not None else None
                    rec.event(t, f"/{c}/ghost/basis", {"basis": b.basis.value,
                                                       "known_ahead_s": ahead})  # fmt: skip
        for c in trace.consoles:
            ct = trace.console(c)
            for j, t in enumerate(np.asarray(ct.delay_t_s).tolist()):
                tc = float(ct.tau_c_mean_s[j])
                d: dict[str, float | None] = {
                    "tau_u_s": float(ct.tau_u_s[j]),
                    "tau_d_s": float(ct.tau_d_s[j]),
                    "tau_c_mean_s": tc if math.isfinite(tc) else None,
                }
                rec.event(t, f"/{c}/delays", d)
        _messages(rec, run)
        _executions(rec, run)
        counts = dict(rec.counts)
    return RecordingSummary(Path(path), counts)


def _messages(rec: Recording, run: VirtualRun) -> None:
    objects = set(run.remotes)
    seen_roles: set[tuple[str, float]] = set()
    for t, src, dst, msg in run.sent or ():
        if isinstance(msg, CommandSequence) and dst in objects:
            cmds = [{"index": c.index, "t_e": c.t_e, "t_s": c.t_s} for c in msg.commands]
            head = {"seq_id": msg.seq_id, "origin": msg.origin, "object": msg.object_id}
            more = {"shared": msg.shared, "fused_from": list(msg.fused_from), "commands": cmds}
            rec.event(t, "/commands", head | more)
        elif isinstance(msg, ExecutionReport):
            rec.event(t, "/executions", {**_payload(msg), "to": dst})
        elif isinstance(msg, _PERMISSION):
            rec.event(t, "/permission", {**_payload(msg), "from": src, "to": dst})
        elif isinstance(msg, GroupRoles) and (src, msg.t_s) not in seen_roles:
            seen_roles.add((src, msg.t_s))  # one announcement goes to every console
            rec.event(t, "/roles", _payload(msg))


def _executions(rec: Recording, run: VirtualRun) -> None:
    """Every setpoint each arm applied, with its receipt and execution stamps (audit)."""
    for g, remote in run.remotes.items():
        audit = remote.audit
        if audit is None:
            continue
        dt = remote.plant.dt
        for tick, sp in audit.applied:
            rec.event(tick * dt, f"/{g}/applied", {"seq_id": sp.seq_id, "index": sp.index,
                                                  "origin": sp.origin, "t_e": sp.t_e,
                                                  "t_r": sp.t_r, "t_E": tick * dt})  # fmt: skip
        for r in audit.refused:
            rec.event(r.t, f"/{g}/refused", {"origin": r.origin, "t_e": r.t_e,
                                            "reason": r.reason.value})  # fmt: skip

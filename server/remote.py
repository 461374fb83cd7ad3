"""The remote site of one object g_j: the simulated arm, its executor, its downlink.

Theory of operation
-------------------
A sans-IO party like the node. Before handling anything at ``now`` it runs the arm
up to ``now``. It

* accepts :class:`CommandSequence` messages only from consoles the node currently
  permits (:class:`Permission`) and only for sequences whose ``origin`` is the
  sender (a console cannot act for another); everything else is refused with a
  :class:`Rejection` naming the reason, the arm unaffected;
* passes accepted sequences to the :class:`~mmteleop.robot_model.executor.Executor`
  (which refuses late, non-finite, out-of-limit, too-fast setpoints);
* drops the queued setpoints of a console whose permission ends (the arm holds);
* samples the arm every ``sample_period_s`` and sends the :class:`StateSample` to
  the node and every console (downlink), and reports each command that became
  completed-and-stable (``t'_E``) to its origin;
* answers delay probes; latches an e-stop until reset.

The arm is any :class:`~mmteleop.robot_model.arm_plant.ArmPlant`: the scenario's engine
(``plant = "pinocchio"`` or ``"mujoco"``, built by
:func:`~mmteleop.robot_model.arm_plant.make_plant`) or a real arm's driver passed in as ``plant``
(docs/real_arm.md). Either way its joints must be the console's model's (names, order, limits): the
site refuses another arm at construction, naming the joints
(:func:`~mmteleop.robot_model.joint_check.check_joints`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    ExecutionReport,
    ExecutionStatus,
    Permission,
    Rejection,
    RejectReason,
    StateSample,
)
from mmteleop.parties import NODE_ID, Outgoing
from mmteleop.redundancy import check_copies, repeat
from mmteleop.robot_model.arm_plant import ArmPlant, make_plant
from mmteleop.robot_model.executor import ExecKind, Executor, Setpoint
from mmteleop.robot_model.executor import SetpointRefusal as ExecRejection
from mmteleop.robot_model.joint_check import check_joints
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.robot_model.samples import sample_of


class Refusal(NamedTuple):
    """A setpoint the arm did not run (audit): when, which, from whom and why."""

    t: float  # [s] when it was refused or dropped
    t_e: float  # [s] its desired execution time
    origin: str
    reason: RejectReason


@dataclass
class ArmAudit:
    """What an arm ran and refused, kept for the consistency oracle of a virtual run."""

    applied: list[tuple[int, Setpoint]] = field(default_factory=list)
    """Every setpoint applied, with the plant tick (several at one tick: the last wins)."""
    refused: list[Refusal] = field(default_factory=list)


class RemoteSite:
    """Object ``g_j``: plant + executor + downlink (sans-IO)."""

    def __init__(
        self,
        object_id: str,
        plant_config: PlantConfig,
        consoles: Sequence[str],
        *,
        sample_period_s: float = 0.05,
        node_id: str = NODE_ID,
        q0: npt.ArrayLike | None = None,
        t0: float = 0.0,
        audit: bool = False,
        plant: ArmPlant | None = None,
        copies: int = 1,
    ) -> None:
        self.id = object_id
        self.copies = check_copies(copies)  # critical messages go this many times
        self.plant: ArmPlant = (
            make_plant(plant_config, q0, tick0=round(t0 / plant_config.dt))
            if plant is None
            else plant
        )
        check_joints(self.plant.arm, self.plant.joint_table(), where=f"the arm of {object_id}")
        self.executor = Executor(self.plant)
        self.consoles = tuple(consoles)
        self.node_id = node_id
        self.sample_period_s = sample_period_s
        self.permitted: set[str] = set()
        self._perm_stamp: tuple[float, int] = (-math.inf, -1)
        self._next_sample = t0
        self.estop_by: str | None = None
        self.rejections: list[Rejection] = []
        self.accepted = 0
        self.accepted_from: dict[str, list[float]] = {}  # origin -> [first t_r, last t_r, count]
        self.audit: ArmAudit | None = ArmAudit() if audit else None
        if self.audit is not None:
            self.executor.applied = self.audit.applied

    def next_timer(self) -> float:
        return self._next_sample

    @property
    def queued(self) -> int:
        """Setpoints queued at the arm (not yet applied), without sorting the queue."""
        return self.executor.queued

    # -- time -----------------------------------------------------------------
    def run_to(self, now: float) -> list[Outgoing]:
        """Step the arm to ``now``: the reports of the setpoints that became stable."""
        out: list[Outgoing] = []
        for ev in self.executor.advance_to(now):
            if ev.kind is ExecKind.STABLE:
                rep = ExecutionReport(
                    object_id=self.id,
                    seq_id=ev.seq_id,
                    index=ev.index,
                    status=ExecutionStatus.STABLE,
                    t_r=ev.t_r,
                    t_E=ev.t_E,
                    t_E_stable=ev.t,
                )
                out.append((ev.origin, rep))
        return repeat(out, self.copies)

    def on_timer(self, now: float) -> list[Outgoing]:
        out = self.run_to(now)
        if now + 1e-9 >= self._next_sample:
            sample = self.sample()
            out += [(self.node_id, sample)] + [(c, sample) for c in self.consoles]
            n = math.floor((now - self._next_sample) / self.sample_period_s + 1e-9) + 1
            self._next_sample += n * self.sample_period_s
        return out

    def sample(self) -> StateSample:
        """The measured state now (noisy q, dq; exact controller state)."""
        last = self.executor.active
        return sample_of(
            self.id,
            self.plant.measure(),
            last.seq_id if last else None,
            last.index if last else None,
        )

    # -- messages -----------------------------------------------------------------
    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        out = self.run_to(now)
        if isinstance(msg, CommandSequence):
            return out + repeat(self._on_commands(msg, src, now), self.copies)
        if isinstance(msg, Permission):
            return out + repeat(self._on_permission(msg, now), self.copies)
        if isinstance(msg, DelayProbe):
            return [*out, (src, DelayEcho.answer(msg, t_recv=now, t_reply=now))]
        return out  # anything else is not for the arm; ignore

    def _reject(
        self,
        src: str,
        seq: CommandSequence,
        index: int | None,
        reason: RejectReason,
        detail: str,
        now: float,
        late_by: float | None = None,
    ) -> Outgoing:
        rej = Rejection(
            rejected_by=self.id,
            console_id=src,
            rejected_kind="command_sequence",
            seq_id=seq.seq_id,
            index=index,
            reason=reason,
            detail=detail,
            late_by_s=late_by,
            t_s=now,
        )
        self.rejections.append(rej)
        if self.audit is not None:
            t_es = [c.t_e for c in seq.commands] if seq.commands else []
            if index is None:
                picked = t_es
            else:
                picked = [c.t_e for c in seq.commands if c.index == index] if seq.commands else []
            self.audit.refused += [Refusal(now, t, src, reason) for t in picked]
        return (src, rej)

    def _on_commands(self, seq: CommandSequence, src: str, now: float) -> list[Outgoing]:
        if self.estop_by is not None:
            why = f"e-stop latched by {self.estop_by}; reset first"
            return [self._reject(src, seq, None, RejectReason.ESTOPPED, why, now)]
        if seq.object_id != self.id:
            why = f"sequence is for {seq.object_id}, this is {self.id}"
            return [self._reject(src, seq, None, RejectReason.MALFORMED, why, now)]
        if seq.origin != src:
            why = f"{src} sent a sequence whose origin is {seq.origin}"
            why += "; a console acts only for itself"
            return [self._reject(src, seq, None, RejectReason.NO_PERMISSION, why, now)]
        if src not in self.permitted:
            why = f"{src} has no permission for {self.id}; permitted: {sorted(self.permitted)}"
            return [self._reject(src, seq, None, RejectReason.NO_PERMISSION, why, now)]
        items = [(c.t_e, np.asarray(c.q)) for c in seq.commands]
        res = self.executor.submit(
            seq.seq_id,
            src,
            items,
            now,
            indices=[c.index for c in seq.commands],
            priority=1 if seq.shared else 0,
        )
        self.accepted += len(res.accepted)
        if res.accepted:
            span = self.accepted_from.setdefault(src, [now, now, 0])
            span[1] = now
            span[2] += len(res.accepted)
        return [self._from_exec(src, seq, r, now) for r in res.rejected]

    def _from_exec(self, src: str, seq: CommandSequence, r: ExecRejection, now: float) -> Outgoing:
        # Only LATE refuses one setpoint; every other reason refuses the whole sequence
        # (the detail names the setpoint at fault): the message says so with no index.
        index = r.index if r.reason is RejectReason.LATE else None
        return self._reject(src, seq, index, r.reason, r.detail, now, r.late_by_s)

    def _on_permission(self, perm: Permission, now: float) -> list[Outgoing]:
        # The node, or in MM/SS system mode the group's primary, issues permissions;
        # the newest by issue time wins (then by serial), whoever sent it.
        stamp = (perm.t_s, perm.serial)
        if perm.object_id != self.id or stamp <= self._perm_stamp:
            return []
        self._perm_stamp = stamp
        gone = self.permitted - set(perm.consoles)
        self.permitted = set(perm.consoles)
        out: list[Outgoing] = []
        for r in self.executor.drop(lambda sp: sp.origin in gone, RejectReason.NO_PERMISSION, now):
            out.append(self._dropped(r, now))
        return out

    def revoke(self, console: str, now: float) -> list[Outgoing]:
        """``console`` may no longer command (it vanished): drop its queued setpoints now.

        The permission stamp is kept, so the node's next :class:`Permission` still
        applies; the arm holds whatever it was last commanded by the others.
        """
        out = self.run_to(now)
        if console not in self.permitted:
            return out
        self.permitted.discard(console)
        drop = self.executor.drop(lambda sp: sp.origin == console, RejectReason.NO_PERMISSION, now)
        return out + repeat([self._dropped(r, now) for r in drop], self.copies)

    def _dropped(self, r: ExecRejection, now: float) -> Outgoing:
        """A queued setpoint dropped (permission ended, e-stop): tell its origin."""
        dummy = CommandSequence.model_construct(seq_id=r.seq_id, commands=[])
        if self.audit is not None and r.t_e is not None:
            self.audit.refused.append(Refusal(now, r.t_e, r.origin, r.reason))
        return self._reject(r.origin, dummy, r.index, r.reason, r.detail, now)

    # -- safety -----------------------------------------------------------------
    def estop(self, by: str, now: float) -> list[Outgoing]:
        """Latch an e-stop: drop the queue, hold the arm, refuse commands until reset."""
        out = self.run_to(now)
        self.estop_by = by
        dropped = [self._dropped(r, now) for r in self.executor.hold(now)]
        return out + repeat(dropped, self.copies)

    def reset(self) -> None:
        """Clear a latched e-stop."""
        self.estop_by = None

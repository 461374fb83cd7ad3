"""Timestamped execution of command sequences at the remote site (Eqs. 10-11).

Theory of operation
-------------------
A command sequence is a list of joint setpoints, each with the time ``t_e`` at which
it must execute. :meth:`Executor.submit` receives a sequence at ``t_r = now`` and
either queues its setpoints or rejects them, with a machine-readable reason, without
touching the arm:

* the whole sequence is rejected when any setpoint has the wrong joint count
  (``WRONG_LENGTH``), a non-finite value (``NON_FINITE``), a joint outside its limits
  (``OUT_OF_LIMITS``), ``t_e`` not strictly increasing (``MALFORMED``), or a step that
  implies a speed above a joint's velocity limit (``TOO_FAST``; implied speed = step
  between consecutive setpoints / the time between their ``t_e``, at least one
  command period; the first setpoint is compared with the setpoint that will precede
  it, or with the goal the arm holds, from when the arm reaches it);
* a setpoint that arrives after its ``t_e`` is rejected alone (``LATE``, with how
  late); the rest of its sequence still executes.

Queued setpoints execute in ``t_e`` order, whatever order they arrived in, at the
first plant tick at or after ``t_e`` (``t_E``). Each executed setpoint is either
superseded by the next one or becomes *completed and stable* (``t'_E``: every joint
within ``tol_q`` of the target and slower than ``tol_v``). With no more commands the
arm holds the last accepted setpoint. A duplicate (same sequence id and index) is
ignored.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray, readonly
from mmteleop.messages import RejectReason
from mmteleop.robot_model.arm_plant import ArmPlant


class ExecKind(StrEnum):
    """What happened to one setpoint."""

    RECEIVED = "received"  #: accepted and queued (stamp t_r)
    EXECUTED = "executed"  #: applied to the controller (stamp t_E)
    STABLE = "stable"  #: completed and stable (stamp t'_E)
    SUPERSEDED = "superseded"  #: replaced by the next setpoint before it was stable


@dataclass(frozen=True)
class Setpoint:
    """One queued setpoint."""

    seq_id: str
    index: int
    origin: str
    t_e: float  # [s] desired execution time
    q: FloatArray  # [rad]
    t_r: float  # [s] receipt time
    priority: int = 0  # of two at one tick the higher wins (shared intent: 1)


@dataclass(frozen=True)
class ExecEvent:
    """A stamp for one setpoint (t_r, t_E or t'_E)."""

    kind: ExecKind
    seq_id: str
    index: int
    origin: str
    t: float  # [s] time of this stamp
    t_r: float  # [s] receipt time of the setpoint
    t_E: float | None = None  # [s] execution time (for STABLE and SUPERSEDED)


@dataclass(frozen=True)
class SetpointRefusal:
    """Why a setpoint (``index``) or a whole sequence (``index=None``) was refused."""

    seq_id: str
    index: int | None
    reason: RejectReason
    detail: str
    late_by_s: float | None = None
    origin: str = ""
    t_e: float | None = None  # [s] execution time of a dropped queued setpoint


@dataclass(frozen=True)
class SubmitResult:
    """Outcome of one :meth:`Executor.submit`."""

    accepted: tuple[int, ...]  # indices queued
    rejected: tuple[SetpointRefusal, ...]
    duplicates: int = 0
    events: tuple[ExecEvent, ...] = ()


class SeenIndices:
    """The setpoint indices received per sequence, as sorted disjoint ranges ``[lo, hi)``.

    A set of every ``(seq_id, index)`` grew by about 100 B a setpoint for as long as an
    arm ran (3-4 MB an hour of the default demo's server); a sequence's indices arrive
    as a few runs of consecutive numbers, so a sequence costs a few ranges here.
    """

    def __init__(self) -> None:
        self._runs: dict[str, list[list[int]]] = {}

    def __contains__(self, key: tuple[str, int]) -> bool:
        runs = self._runs.get(key[0])
        if not runs:
            return False
        idx = key[1]
        i = bisect.bisect_right(runs, idx, key=lambda r: r[0]) - 1
        return i >= 0 and idx < runs[i][1]

    def add(self, key: tuple[str, int]) -> None:
        seq_id, idx = key
        runs = self._runs.setdefault(seq_id, [])
        if runs and runs[-1][1] == idx:  # the common case: the next index of the last run
            runs[-1][1] = idx + 1
            return
        if key in self:
            return
        i = bisect.bisect_right(runs, idx, key=lambda r: r[0])
        runs.insert(i, [idx, idx + 1])
        # Merge with the neighbours the new run touches.
        if i + 1 < len(runs) and runs[i][1] == runs[i + 1][0]:
            runs[i][1] = runs[i + 1][1]
            del runs[i + 1]
        if i > 0 and runs[i - 1][1] == runs[i][0]:
            runs[i - 1][1] = runs[i][1]
            del runs[i]


class Executor:
    """Queues timestamped setpoints and applies them to an arm (:class:`ArmPlant`) on time."""

    def __init__(self, plant: ArmPlant) -> None:
        self.plant = plant
        self.arm = plant.arm
        self._heap: list[tuple[int, int, float, int, Setpoint]] = []
        self._order = itertools.count()
        self._seen = SeenIndices()  # every (seq_id, index) received
        self.active: Setpoint | None = None
        self._active_stable = True
        self._t_E: float | None = None
        self.stretched = 0  # ramps slowed down by the velocity guard
        # Every applied setpoint with its plant tick, when asked for (an audit).
        self.applied: list[tuple[int, Setpoint]] | None = None

    @property
    def pending(self) -> list[Setpoint]:
        """Queued setpoints in execution order."""
        return [item[-1] for item in sorted(self._heap)]

    @property
    def queued(self) -> int:
        """How many setpoints are queued (cheaper than ``len(pending)``: no sort)."""
        return len(self._heap)

    @property
    def goal(self) -> FloatArray:
        """The setpoint the arm is tracking or holding."""
        return self.plant.controller_state().q_goal

    # -- receiving -----------------------------------------------------------
    def submit(
        self,
        seq_id: str,
        origin: str,
        items: Sequence[tuple[float, npt.ArrayLike]],
        now: float,
        *,
        first_index: int = 0,
        indices: Sequence[int] | None = None,
        priority: int = 0,
    ) -> SubmitResult:
        """Receive a sequence ``[(t_e, q), ...]`` at ``now``; queue or reject it.

        Setpoints are numbered ``first_index, first_index + 1, ...`` unless
        ``indices`` gives their numbers (a chunk of a longer sequence). Of two
        setpoints due at the same tick the one with the higher ``priority`` wins
        (shared, fused intent over a console's private stream), then the later one.
        """
        if indices is not None and len(indices) == len(items) and items:
            if any(b - a != 1 for a, b in itertools.pairwise(indices)):
                raise ValueError("indices of one submission must be consecutive")
            first_index = int(indices[0])
        if not items:
            return SubmitResult(
                (), (SetpointRefusal(seq_id, None, RejectReason.MALFORMED, "empty sequence"),)
            )
        qs: list[FloatArray] = []
        valid = self._all_valid(items)
        if valid:
            qs = list(np.array([q for _, q in items], dtype=np.float64))
        else:  # find and name the first problem
            for k, (t_e, q) in enumerate(items):
                idx = first_index + k
                bad = self._check_one(seq_id, idx, t_e, q)
                if bad is not None:
                    return SubmitResult((), (bad,))
                qs.append(np.asarray(q, dtype=np.float64))
        t_es = [float(t) for t, _ in items]
        # _all_valid already checked increasing t_e and every step's speed.
        for k in range(1, 1 if valid else len(items)):
            if not t_es[k] > t_es[k - 1]:
                idx = first_index + k
                detail = f"t_e must increase: index {idx} has t_e={t_es[k]} after {t_es[k - 1]}"
                return SubmitResult(
                    (), (SetpointRefusal(seq_id, first_index + k, RejectReason.MALFORMED, detail),)
                )
            fast = self._too_fast(qs[k - 1], qs[k])
            if fast:
                detail = f"step from index {first_index + k - 1} to {first_index + k}: {fast}"
                return SubmitResult(
                    (), (SetpointRefusal(seq_id, first_index + k, RejectReason.TOO_FAST, detail),)
                )

        rejected: list[SetpointRefusal] = []
        fresh: list[int] = []
        duplicates = 0
        for k, t_e in enumerate(t_es):
            idx = first_index + k
            if (seq_id, idx) in self._seen:
                duplicates += 1
            elif t_e < now:
                late = now - t_e
                why = f"arrived at t_r={now:.6f} s, {late:.6f} s after its t_e={t_e:.6f} s"
                rejected.append(SetpointRefusal(seq_id, idx, RejectReason.LATE, why, late))
            else:
                fresh.append(k)
        if fresh:
            k0 = fresh[0]
            prev, t_prev = self._predecessor(t_es[k0], now)
            fast = self._too_fast(prev, qs[k0], t_es[k0] - t_prev)
            if fast:
                detail = (
                    f"first setpoint (index {first_index + k0}) from the preceding setpoint: {fast}"
                )
                return SubmitResult(
                    (), (SetpointRefusal(seq_id, first_index + k0, RejectReason.TOO_FAST, detail),)
                )
        events = []
        dt = self.plant.dt
        for k in fresh:
            sp = Setpoint(seq_id, first_index + k, origin, t_es[k], readonly(qs[k]), now, priority)
            tick = int(np.ceil(sp.t_e / dt - 1e-9))
            heapq.heappush(self._heap, (tick, priority, now, next(self._order), sp))
            self._seen.add((seq_id, sp.index))
            events.append(ExecEvent(ExecKind.RECEIVED, seq_id, sp.index, origin, now, now))
        return SubmitResult(
            tuple(first_index + k for k in fresh), tuple(rejected), duplicates, tuple(events)
        )

    def submit_trusted(self, seq_id: str, origin: str, t_e: float, q: npt.ArrayLike) -> None:
        """Queue one setpoint without checks (a predictor replaying what it expects to run)."""
        sp = Setpoint(seq_id, 0, origin, float(t_e), readonly(np.asarray(q, dtype=np.float64)), t_e)
        tick = int(np.ceil(sp.t_e / self.plant.dt - 1e-9))
        heapq.heappush(self._heap, (tick, 0, sp.t_r, next(self._order), sp))

    def _all_valid(self, items: Sequence[tuple[float, npt.ArrayLike]]) -> bool:
        """Vectorised check of the common case: every setpoint well-formed and in limits."""
        try:
            arr = np.array([q for _, q in items], dtype=np.float64)
            t = np.array([t for t, _ in items], dtype=np.float64)
        except (TypeError, ValueError):
            return False
        lim = self.arm.limits
        return bool(
            arr.shape == (len(items), self.arm.nq)
            and np.isfinite(arr).all()
            and np.isfinite(t).all()
            and ((arr >= lim.lower) & (arr <= lim.upper)).all()
            and (np.diff(t) > 0).all()
            and (
                np.abs(np.diff(arr, axis=0))
                <= lim.velocity * self.plant.config.period_s * (1 + 1e-9)
            ).all()
        )

    def _check_one(
        self, seq_id: str, idx: int, t_e: float, q: npt.ArrayLike
    ) -> SetpointRefusal | None:
        try:
            arr = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError):
            return SetpointRefusal(
                seq_id, idx, RejectReason.MALFORMED, f"index {idx}: q is not a number vector"
            )
        n = self.arm.nq
        if arr.shape != (n,):
            why = f"index {idx}: expected {n} joint values, got shape {arr.shape}"
            return SetpointRefusal(seq_id, idx, RejectReason.WRONG_LENGTH, why)
        if not np.all(np.isfinite(arr)) or not np.isfinite(t_e):
            why = f"index {idx}: non-finite value in t_e={t_e!r} or q={arr.tolist()}"
            return SetpointRefusal(seq_id, idx, RejectReason.NON_FINITE, why)
        lim = self.arm.limits
        out = np.flatnonzero((arr < lim.lower) | (arr > lim.upper))
        if out.size:
            j = int(out[0])
            return SetpointRefusal(
                seq_id,
                idx,
                RejectReason.OUT_OF_LIMITS,
                f"index {idx}: {self.arm.joint_names[j]} = {arr[j]:.6f} rad is outside "
                f"[{lim.lower[j]:.4f}, {lim.upper[j]:.4f}]",
            )
        return None

    def _too_fast(self, q_from: FloatArray, q_to: FloatArray, dt_s: float = 0.0) -> str:
        # Implied speed: the step over the time between the two setpoints, at least
        # one command period (the ramp time; longer ramps are stretched to vmax).
        speed = np.abs(q_to - q_from) / max(self.plant.config.period_s, dt_s)
        over = np.flatnonzero(speed > self.arm.limits.velocity * (1 + 1e-9))
        if not over.size:
            return ""
        j = int(over[0])
        return (
            f"{self.arm.joint_names[j]} would move at {speed[j]:.4f} rad/s, "
            f"limit {self.arm.limits.velocity[j]:.4f} rad/s"
        )

    def _predecessor(self, t_e: float, now: float) -> tuple[FloatArray, float]:
        """The setpoint that will precede one due at ``t_e``, and when it is due.

        Without a queued predecessor it is the goal the arm holds, reached (at the
        latest) at the end of its ramp or now, whichever is later.
        """
        best: Setpoint | None = None
        for item in self._heap:
            sp = item[4]
            if sp.t_e < t_e and (best is None or sp.t_e > best.t_e):
                best = sp
        if best is not None:
            return best.q, best.t_e
        return self.goal, max(now, self.plant.ramp_end_tick * self.plant.dt)

    # -- executing -----------------------------------------------------------
    def advance_to(self, t: float) -> list[ExecEvent]:
        """Run the arm to time ``t``, applying due setpoints; returns the stamps made."""
        plant = self.plant
        end = plant.tick_of(t)
        events: list[ExecEvent] = []
        while True:
            while self._heap and self._heap[0][0] <= plant.tick:
                self._apply(heapq.heappop(self._heap)[-1], events)
            if plant.tick >= end:
                return events
            stop = min(end, self._heap[0][0]) if self._heap else end
            monitoring = self.active is not None and not self._active_stable
            if plant.run(stop - plant.tick, stop_when_stable=monitoring) and self.active:
                self._active_stable = True
                a = self.active
                events.append(
                    ExecEvent(
                        ExecKind.STABLE, a.seq_id, a.index, a.origin, plant.t, a.t_r, self._t_E
                    )
                )

    def _apply(self, sp: Setpoint, events: list[ExecEvent]) -> None:
        plant = self.plant
        prev = self.active
        if prev is not None and not self._active_stable:
            events.append(
                ExecEvent(
                    ExecKind.SUPERSEDED,
                    prev.seq_id,
                    prev.index,
                    prev.origin,
                    plant.t,
                    prev.t_r,
                    self._t_E,
                )
            )
        if self.applied is not None:
            self.applied.append((plant.tick, sp))
        ramp_end = plant.apply_setpoint(sp.q)
        if ramp_end - plant.tick > plant.config.period_ticks:
            self.stretched += 1
        self.active = sp
        self._active_stable = False
        self._t_E = plant.t
        events.append(ExecEvent(ExecKind.EXECUTED, sp.seq_id, sp.index, sp.origin, plant.t, sp.t_r))

    def drop(
        self, which: Callable[[Setpoint], bool], reason: RejectReason, now: float
    ) -> list[SetpointRefusal]:
        """Remove queued setpoints selected by ``which``; returns their rejections."""
        keep: list[tuple[int, int, float, int, Setpoint]] = []
        dropped: list[tuple[int, int, float, int, Setpoint]] = []
        for item in self._heap:
            (dropped if which(item[-1]) else keep).append(item)
        if not dropped:
            return []
        heapq.heapify(keep)
        self._heap = keep
        why = f"dropped at t={now:.6f} s ({reason.value})"
        return [
            SetpointRefusal(sp.seq_id, sp.index, reason, why, origin=sp.origin, t_e=sp.t_e)
            for *_, sp in sorted(dropped)
        ]

    def hold(self, now: float) -> list[SetpointRefusal]:
        """Drop every queued setpoint and hold the arm where it is (e-stop)."""
        dropped = self.drop(lambda sp: True, RejectReason.ESTOPPED, now)
        self.plant.hold()
        self.active = None
        self._active_stable = True
        return dropped

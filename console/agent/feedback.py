"""What comes back to a console about its arms: state samples, shared commands,
refusals and stability reports, and what the console's bookkeeping does with them.

* A state sample is the newest measurement of an object: the predictors anchor on
  it (lazily, when next asked), the downlink gets a passive delay sample, and the
  prediction the console held for its time is kept as an *arrival* (the paper-style
  error, scored by the runtime).
* Shared commands (a primary's fused stream) replace the console's own stand-ins,
  but only the primary's commands for its own window count (docs/method.md,
  "Shared prediction and the ghost").
* A refusal makes the console forget the refused ticks; a late one is also a sample
  of the uplink delay, and a late or too-fast one returns :class:`ReAnchor` (the
  agent re-anchors the next own and fused chunks).
* A stability report (``t'_E``) returns :class:`Stamped` (the agent tells the
  planner its sequence is done).

Feedback calls no other part: what the planner or the fused stream must act on it
returns, and the agent dispatches it (docs/architecture.md).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.settings import SENT_KEEP_S
from mmteleop.messages import CommandSequence, ExecutionReport, Rejection, RejectReason, StateSample
from mmteleop.method import ShareRoute
from mmteleop.recent import Recent
from mmteleop.robot_model.plant import PlantConfig

ARRIVAL_GRID_TOL = 1e-6  # [grid steps] a sample time this close to the grid is on it
SEEN_MEMORY = 4096  # refusals and reports remembered to ignore their copies


@dataclass(slots=True)
class FeedbackCounts:
    """What the intake counted (owned by it; the agent shows them read-only)."""

    rejected: int = 0  # refusals of this console's setpoints
    late: int = 0  # of them, refused as late
    stable: int = 0  # setpoints stamped complete and stable (t'_E)
    duplicates: Counter[str] = field(default_factory=Counter)  # copies ignored, by kind


@dataclass(frozen=True, slots=True)
class ReAnchor:
    """A late or too-fast refusal: the next own and fused chunks start from the
    re-anchored prediction (the agent tells the planner and the fused stream)."""


@dataclass(frozen=True, slots=True)
class Stamped:
    """The arm stamped ``(seq_id, index)`` of ``object_id`` complete and stable."""

    object_id: str
    seq_id: str
    index: int


class Feedback:
    """A console's intake of what its arms report (module docstring)."""

    def __init__(self, ctx: PartContext, objects: Mapping[str, PlantConfig]) -> None:
        self.me = ctx.me
        self._node_id = ctx.node_id
        self._objects = objects
        self._settings = ctx.settings
        self._view = ctx.view
        self._links = ctx.links
        self._book = ctx.book
        self._sent = ctx.sent
        self.counts = FeedbackCounts()
        self._latest: dict[str, StateSample] = {}
        self.latest: Mapping[str, StateSample] = MappingProxyType(self._latest)
        """The newest sample of every object (read-only; only :meth:`on_sample` writes)."""
        self.arrivals: list[tuple[str, float, FloatArray]] = []  # (object, t_m, predicted q)
        # Keep arrivals only for samples taken on this grid [s] (None: every sample);
        # a scorer that reads a coarser grid spares the predictions it would drop.
        self.arrival_grid_s: float | None = None
        # Refusals and reports taken, to ignore their copies (the last SENT_KEEP_S of
        # them, at most SEEN_MEMORY: copies come within a delay spread).
        self._seen: Recent[tuple[object, ...], None] = Recent(SENT_KEEP_S, SEEN_MEMORY)

    def _copy(self, key: tuple[object, ...], kind: str, now: float) -> bool:
        """Whether ``key`` was taken already (a duplicate); else remember it at ``now``."""
        if key in self._seen:
            self.counts.duplicates[kind] += 1
            return True
        self._seen.touch(key, now, lambda: None)
        return False

    def on_sample(self, s: StateSample, now: float, *, record: bool = True) -> None:
        """A state sample (``record=False``: a grant's snapshot of another group's
        object: no delay sample, no arrival)."""
        old = self.latest.get(s.object_id)
        if old is not None and old.t_m >= s.t_m:
            return
        self._latest[s.object_id] = s
        if record:
            self._links.on_sample(s, now)
        book = self._book
        if s.object_id in book:
            p = book.predictor(s.object_id)
            if (
                record
                and p.last_measurement is not None
                and s.t_m > p.last_measurement.t_m
                and self._on_arrival_grid(s.t_m)
            ):
                self.arrivals.append((s.object_id, s.t_m, p.state_at(s.t_m)[0]))
            book.measured(s)  # both predictors anchor lazily, when next asked

    def _on_arrival_grid(self, t_m: float) -> bool:
        grid = self.arrival_grid_s
        if grid is None:
            return True
        k = t_m / grid
        return abs(k - round(k)) < ARRIVAL_GRID_TOL

    def on_shared(self, seq: CommandSequence, src: str, now: float) -> None:
        """Shared intent: the fused commands replace this console's own stand-ins.

        Only the primary's commands for its own window count: the arm dropped, at the
        sub-task switch, whatever an earlier primary had queued for later, and it
        never took another console's "shared" commands at all.
        """
        via_node = self._settings.share_route is ShareRoute.NODE and src == self._node_id
        sender = seq.origin if via_node else src
        if sender != seq.origin or seq.object_id not in self._book:
            return
        period = self._settings.command_period_s
        obj = seq.object_id
        ticks: list[int] = []
        qs: list[list[float]] = []
        for c in seq.commands:
            if self._view.window_primary(obj, c.t_e) == sender:
                ticks.append(round(c.t_e / period))
                qs.append(c.q)
        if ticks:
            self._book.share(obj, ticks, np.asarray(qs, dtype=np.float64), now, sender)

    def on_rejection(self, rej: Rejection, now: float) -> ReAnchor | None:
        """A refusal of one of this console's setpoints (or of a whole sequence); a
        late or too-fast one returns :class:`ReAnchor`.

        A copy (same refuser, sequence, index, reason and time) changes nothing: it
        would count twice and re-anchor the next chunk again."""
        key = ("rej", rej.rejected_by, rej.seq_id, rej.index, rej.reason, rej.t_s)
        if self._copy(key, "rejection", now):
            return None
        self.counts.rejected += 1
        late = rej.reason is RejectReason.LATE
        if late:
            self.counts.late += 1
            sent = self._sent.sent_time(rej.seq_id, rej.index)
            if sent is not None and rej.rejected_by in self._objects:
                self._links.on_late(rej.rejected_by, rej.t_s, sent, now)
        obj = rej.rejected_by if rej.rejected_by in self._book else self._view.object_id
        if rej.seq_id is not None and obj is not None:
            self._book.forget(obj, self._sent.ticks_of(rej.seq_id, rej.index), now)
        return ReAnchor() if late or rej.reason is RejectReason.TOO_FAST else None

    def on_report(self, rep: ExecutionReport, now: float) -> Stamped | None:
        """The arm stamped a setpoint complete and stable (``t'_E``): returned as
        :class:`Stamped`, for the planner; a copy is ignored (``None``)."""
        if self._copy(("rep", rep.object_id, rep.seq_id, rep.index), "execution_report", now):
            return None
        self.counts.stable += 1
        return Stamped(rep.object_id, rep.seq_id, rep.index)

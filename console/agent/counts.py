"""What a console agent counted, as one read-only snapshot (docs/architecture.md).

Each part owns its counters and is the only one to write them: the planner's
:class:`~mmteleop.console.agent.planner.PlannerCounts`, the fused stream's
:class:`~mmteleop.console.agent.fusion_stream.FusionCounts` and the intake's
:class:`~mmteleop.console.agent.feedback.FeedbackCounts`. :class:`AgentCounts` is what the runtimes,
the scoring and the UI read: a frozen copy taken when asked.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mmteleop.console.agent.feedback import FeedbackCounts
    from mmteleop.console.agent.fusion_stream import FusionCounts
    from mmteleop.console.agent.planner import PlannerCounts

__all__ = ["AgentCounts"]


@dataclass(frozen=True, slots=True)
class AgentCounts:
    """A snapshot of a console's counters."""

    sent: int  # own setpoints planned (planner)
    rejected: int  # refusals of this console's setpoints (intake)
    late: int  # of them, refused as late (intake)
    stable: int  # setpoints stamped complete and stable, t'_E (intake)
    fused: int  # fused setpoints with more than one contributor, Eq. 24 (fused stream)
    skipped: int  # own setpoints planned for a tick already sent (fused stream)
    aux_late: Mapping[str, int]  # primary: late auxiliary setpoints, by origin

    @classmethod
    def of(
        cls, planner: PlannerCounts, fusion: FusionCounts, feedback: FeedbackCounts
    ) -> AgentCounts:
        """The snapshot of the three parts' counters now."""
        return cls(
            sent=planner.sent,
            rejected=feedback.rejected,
            late=feedback.late,
            stable=feedback.stable,
            fused=fusion.fused,
            skipped=fusion.skipped,
            aux_late=MappingProxyType(dict(fusion.late)),
        )

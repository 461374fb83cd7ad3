"""What the parts of a console agent share: who the console is and the views they
read (docs/architecture.md, "From a person's intent to the ghost").

The agent builds one :class:`PartContext` and hands it to each part instead of a
long list of arguments. It holds no state of its own: the group view, the delay
upkeep, the timing rules, the command book and the sent log are the agent's, and a
part reads them through the context. A part never holds another part: what one part
learns that another must act on, it returns, and the agent dispatches it.
"""

from __future__ import annotations

from dataclasses import dataclass

from mmteleop.console.agent.book import CommandBook
from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.group_view import GroupView
from mmteleop.console.agent.sent_log import SentLog
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.agent.timing import Timing

__all__ = ["PartContext"]


@dataclass(frozen=True, slots=True)
class PartContext:
    """The console's id, the node's, its settings and the shared bookkeeping."""

    me: str  # this console's id
    node_id: str  # the mediation node's id
    settings: AgentSettings
    view: GroupView  # the group table, the console's group and role
    links: DelayUpkeep  # the delay matrix and the bounds drawn from it
    timing: Timing  # tau_T, the lead and the reach (Eqs. 12, 23)
    book: CommandBook  # what each object is expected to run, and the ghost's predictors
    sent: SentLog  # which ticks each sent (seq_id, index) carries, and when it left

"""Where a console's operator intent comes from: a script or a person.

The console agent samples an :class:`IntentSource` on its command grid and asks
it whether the operator wants control. A scripted operator
(:class:`ScriptedIntent`) asks whenever its intent moves the arm and gives the
permission back at rest; a person at the GUI
(:class:`mmteleop.console.operators.operator.HumanIntent`) asks when they press "Request control"
and releases when they press "Release".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

from mmteleop.checks import FloatArray
from mmteleop.console.operators.behaviours import Behaviour


@runtime_checkable
class IntentSource(Protocol):
    """What the console agent asks of its operator."""

    releases_at_rest: bool
    """Whether the agent gives the permission back once the intent is at rest and
    the last sequence is stable (an SM group's step 5, docs/method.md)."""

    def targets(self, obj: str, times: FloatArray) -> FloatArray:
        """The operator's joint targets for ``obj`` at ``times``: ``(n,) -> (n, nq)``."""
        ...

    def wants_control(self) -> bool | None:
        """``True``: ask for permission now, also with the arm at rest; ``False``: do
        not ask; ``None``: ask when the intent moves the arm (a scripted operator)."""
        ...


class ScriptedIntent:
    """A headless operator: one scripted :class:`~mmteleop.console.operators.behaviours.Behaviour`
    per object."""

    releases_at_rest = True

    def __init__(self, behaviours: Mapping[str, Behaviour]) -> None:
        self.behaviours = dict(behaviours)

    def targets(self, obj: str, times: FloatArray) -> FloatArray:
        return self.behaviours[obj].targets(times)

    def wants_control(self) -> bool | None:
        return None

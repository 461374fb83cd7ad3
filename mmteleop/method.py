"""The method's shared choices: who arbitrates, how shared commands travel, how
``tau_T`` is chosen (docs/method.md; Eqs. 17-22, 25-27).

They are settings of a scenario that the node, the live server and the console all
read, so they live on layer 1 (docs/architecture.md, "Layers"): the server need not
import the console to know them.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["ArbiterMode", "ShareRoute", "ThresholdRule"]


class ArbiterMode(StrEnum):
    """Who arbitrates the requests of an MM/SS group (Eqs. 17-19, 25-27)."""

    NODE = "node"
    """The mediation node (the paper's Sec. 4-5)."""
    PRIMARY = "primary"
    """The group's primary: the MM/SS system mode (Sec. 6, Eqs. 25-27)."""


class ShareRoute(StrEnum):
    """How a primary's shared (fused) commands reach the other group consoles."""

    DIRECT = "direct"
    """Over the console-to-console links (the paper's ``tau_c``)."""
    NODE = "node"
    """Through the mediation node, which relays them to the group."""
    FASTEST = "fastest"
    """Whichever the delay matrix says is faster (the virtual runner takes it as direct;
    the report's routing sweep chooses per scenario)."""


class ThresholdRule(StrEnum):
    """How ``tau_T`` is chosen from ``k_p`` and the measured delays."""

    PAPER = "paper"
    """``tau_T = k_p * tau_u`` (Eq. 21; Eq. 12 in single-console groups)."""
    MARGIN = "margin"
    """``max(k_p * tau_u, delay bound)``: never below an honest upper bound of the
    uplink (module docstring)."""

"""Redundant transmission of the messages whose loss the protocol cannot ride out.

docs/method.md, "Real links". A party with ``copies = n > 1`` sends every message of
:data:`CRITICAL_KINDS` ``n`` times, at once, over the same link. On a link that loses
a message with probability ``p`` independently, all ``n`` copies are lost with
probability ``p**n`` (5 % loss, three copies: 1.25e-4). Everything else is either
periodic (state samples, probes, delay rows, role announcements: the next one
replaces a lost one) or advisory (predicted trajectories), and goes once.

Every receiver treats a copy as a duplicate, which must change nothing: the arm
ignores a ``(seq_id, index)`` it has seen, the node and the consoles ignore a
request, release or answer that is not newer than the last one they took from that
party, and the consoles ignore a repeated table, refusal or report.
"""

from __future__ import annotations

from mmteleop.parties import Outgoing

CRITICAL_KINDS = frozenset(
    {
        "command_sequence",  # a lost chunk leaves the arm holding while every ghost moves
        "operation_request",
        "release",
        "grant",
        "queued",
        "deny",
        "released",
        "permission",  # a lost one leaves the arm refusing a console that holds the grant
        "group_table",  # a lost one leaves a console outside the sub-task
        "rejection",  # a lost one leaves the ghost running a command that never ran
        "execution_report",  # t'_E: an SM operator releases once its commands are stable
    }
)
"""Message kinds sent ``copies`` times."""


def check_copies(copies: object) -> int:
    """``copies`` as an integer >= 1.

    Raises:
        ValueError: not an integer >= 1.
    """
    if isinstance(copies, bool) or not isinstance(copies, int) or copies < 1:
        raise ValueError(f"copies must be an integer >= 1, got {copies!r}")
    return copies


def repeat(out: list[Outgoing], copies: int) -> list[Outgoing]:
    """``out`` with every critical message repeated to ``copies`` in all, in place order."""
    if copies <= 1 or not out:
        return out
    res: list[Outgoing] = []
    extra = copies - 1
    for item in out:
        res.append(item)
        if getattr(item[1], "kind", None) in CRITICAL_KINDS:
            res.extend([item] * extra)
    return res

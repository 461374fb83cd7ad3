"""The console's e-stop line names who pressed, from ``GET /health``."""

from __future__ import annotations

from mmteleop.console.app.viser_app import estop_text


def test_released_reads_none() -> None:
    """No press standing: nothing to show."""
    assert estop_text({"estop": False, "estop_by": []}) is None


def test_every_presser_is_named() -> None:
    """Two presses: both pressers, first first."""
    assert estop_text({"estop": True, "estop_by": ["c1", "c3"]}) == "pressed by c1, c3"


def test_an_older_server_without_pressers_still_reads_pressed() -> None:
    """A server that does not name the pressers: the latch alone."""
    assert estop_text({"estop": True}) == "pressed"

"""The report's terminal summary: units in every header, the paper's signed E named
as such beside our |E|, and the findings' verdicts (not only in report.md)."""

from __future__ import annotations

from rich.console import Console

from mmteleop.cli.runs import findings_text, summary_table
from mmteleop.scenarios.report.findings import HOLDS, Finding

ROW: dict[str, object] = {
    "group": 1, "console": "c1", "shares": True, "R": 0.5, "E_abs_mdeg": 1.25,
    "E_ma_max_mdeg": 2.5, "E_p_mdeg": 9.0, "late": 0, "E_paper_mdeg": -0.4,
}  # fmt: skip


def _text(table: object) -> str:
    con = Console(record=True, width=300, color_system=None)
    con.print(table)
    return " ".join(con.export_text().split())


def test_every_numeric_header_has_its_unit_and_the_paper_e_is_called_signed() -> None:
    t = summary_table([ROW])
    heads = [str(c.header) for c in t.columns]
    for h in heads[2:]:
        assert "[" in h and h.endswith("]"), h
    assert "paper E, signed [mdeg]" in heads and "|E| [mdeg]" in heads
    text = _text(t)
    assert "signed (compare magnitudes only)" in text
    assert "1.25" in text and "-0.40" in text


def test_findings_are_printed_with_their_verdicts() -> None:
    lines = findings_text([Finding("errors stay flat", HOLDS, "numbers")])
    assert lines == ["finding 1: errors stay flat -> holds"]

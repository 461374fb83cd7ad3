"""report.md's tables render as tables: pipes inside cells (``|E|``) are escaped."""

from __future__ import annotations

from markdown_it import MarkdownIt

from mmteleop.scenarios.report.report_md_tables import md_table, rule_markdown


def _cells(md: str, tag: str) -> list[str]:
    tokens = MarkdownIt("commonmark").enable("table").parse(md)
    out, inside = [], False
    for t in tokens:
        if t.type == f"{tag}_open":
            inside = True
        elif t.type == f"{tag}_close":
            inside = False
        elif inside and t.type == "inline":
            out.append("".join(c.content for c in t.children or () if c.type == "text"))
    return out


def test_pipes_in_header_and_cells_stay_in_their_cell() -> None:
    md = md_table(["group", "|E|", "worst |E_ma|"], [["g1", "1.20", "a | b"]])
    assert _cells(md, "th") == ["group", "|E|", "worst |E_ma|"]
    assert _cells(md, "td") == ["g1", "1.20", "a | b"]


def test_the_rule_table_renders_with_its_seven_columns() -> None:
    """A real table of the report (its header has ``|E|`` and ``worst |E_ma|``)."""
    md = rule_markdown([])
    assert _cells(md, "th") == [
        "group",
        "console",
        "late",
        "rejected",
        "|E|",
        "worst |E_ma|",
        "E_p",
    ]

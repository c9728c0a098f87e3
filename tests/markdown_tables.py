"""The tables of a Markdown file as a real parser reads them (markdown-it-py, its GFM table rule on).

Shared by the tests of the files the project writes (reproduction.md, faults.md); import it as
``markdown_tables``.
"""
from __future__ import annotations

from markdown_it import MarkdownIt


def tables(text: str) -> list[list[list[str]]]:
    """Every table in ``text``: its rows (the header first), each a list of cell texts as rendered inline."""
    out: list[list[list[str]]] = []
    row: list[str] | None = None
    for tok in MarkdownIt("commonmark").enable("table").parse(text):
        if tok.type == "table_open":
            out.append([])
        elif tok.type == "tr_open":
            row = []
        elif tok.type == "inline" and row is not None:
            row.append("".join(c.content for c in tok.children or []))  # escapes resolved, as rendered
        elif tok.type == "tr_close":
            out[-1].append(row)
            row = None
    return out

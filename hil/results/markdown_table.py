"""Rows of a Markdown (GFM) table whose cells are someone else's text: escaped, so a cell cannot split its row."""
from __future__ import annotations

from typing import Any, Sequence


def md_cell(text: Any) -> str:
    """A Markdown table cell: ``|`` (and ``\\``) escaped so that a cell cannot split its row, one line."""
    return " ".join(str(text).replace("\\", "\\\\").replace("|", "\\|").split())


def md_row(cells: Sequence[Any]) -> str:
    """``| a | b |`` with every cell :func:`md_cell`-escaped."""
    return "| " + " | ".join(md_cell(c) for c in cells) + " |"

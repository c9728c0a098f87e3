"""The tables of the HTML reports (templates/report.html.j2, templates/sweep_report.html.j2): cells with a CSS class."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable


@dataclass(frozen=True)
class Cell:
    """One table cell: its text and a CSS class (``pass``, ``fail``, ``known``, ``na``, ``code`` or none)."""

    text: str
    cls: str = ""


@dataclass
class Table:
    """A titled table; ``rows`` of :class:`Cell` (other values are wrapped, shown by ``fmt``)."""

    title: str
    head: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    fmt: Callable[[Any], str] = str

    def add(self, *cells: Cell | Any) -> None:
        """Append a row; a value that is not a :class:`Cell` becomes one of ``fmt(value)``."""
        self.rows.append([c if isinstance(c, Cell) else Cell(self.fmt(c)) for c in cells])

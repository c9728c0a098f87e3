"""The claims table of ``pipebot reproduce`` as terminal lines: within 120 columns, or one column per transport.

The table is the dict that :func:`pipebot.hil.runners.reproduce.run_all` returns (and writes as reproduction.json):
its ``columns`` (the float model, then each transport, as many as were run: the list is data, a new
transport is one more column), its ``rows`` with ``measured`` and ``passed`` per column, and what was
bit-identical, the errors and the notes.
"""
from __future__ import annotations

import textwrap
from typing import Any

TABLE_WIDTH = 120
"""The widest line of the terminal table without ``--wide``."""
# without --wide: the widest each column may be before its text wraps (claim, paper, measured, verdict)
_CAPS = (36, 22, 42, 14)


def table_lines(table: dict[str, Any], wide: bool = False) -> list[str]:
    """The claims table as terminal lines, then what was bit-identical, the errors and the notes.

    By default it fits :data:`TABLE_WIDTH` columns: the columns that measured
    the same text share one cell (``sil=serial=can=pil: 0.068 ok``), and long
    cells wrap, continued two spaces in. ``wide`` gives one column per
    transport, one line per claim, however wide that is.
    """
    cols = table["columns"]

    def cell(r: dict[str, Any], c: str) -> str:
        p = r["passed"].get(c)
        return r["measured"].get(c, "") + ("" if p is None else (" ok" if p else " NO"))

    if wide:
        head = ["claim", "paper", *cols, "verdict"]
        body = [[r["claim"], r["paper"], *(cell(r, c) for c in cols), r["verdict"]] for r in table["rows"]]
        widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
        lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)).rstrip()
                 for line in [head, ["-" * w for w in widths], *body]]
    else:
        head = ["claim", "paper", "measured (columns that agree share a cell)", "verdict"]
        body = [[r["claim"], r["paper"], _grouped([(c, cell(r, c)) for c in cols]), r["verdict"]]
                for r in table["rows"]]
        widths = [min(cap, max(len("; ".join(x)) if isinstance(x, list) else len(x) for x in col))
                  for cap, col in zip(_CAPS, zip(head, *body))]
        lines = []
        for row in [head, ["-" * w for w in widths], *body]:
            wrapped = [_wrap(x, w) for x, w in zip(row, widths)]
            for k in range(max(len(w) for w in wrapped)):
                lines.append("  ".join((w[k] if k < len(w) else "").ljust(width)
                                       for w, width in zip(wrapped, widths)).rstrip())
    same = [n for n, v in table["bit_identical"].items() if v]
    differ = [n for n, v in table["bit_identical"].items() if not v]
    firmware = ", ".join(cols[1:])
    extra = ([f"torques bit-identical over {firmware}: {', '.join(same)}"] if same else []) + \
            ([f"torques DIFFER over {firmware}: {', '.join(differ)}"] if differ else []) + \
            [f"{where}: {err}" for where, err in table["errors"].items()] + list(table.get("notes", []))
    if wide:
        return lines + extra
    return lines + [ln for e in extra for ln in textwrap.wrap(e, TABLE_WIDTH, subsequent_indent="  ")]


def _grouped(cells: list[tuple[str, str]]) -> list[str]:
    """``["a=b: x", "c: y"]``: the columns with the same (non-empty) text, in the order each text first appears."""
    groups: dict[str, list[str]] = {}
    for col, text in cells:
        if text:
            groups.setdefault(text, []).append("float" if col == "float model" else col)
    return [f"{'='.join(names)}: {text}" for text, names in groups.items()]


def _wrap(text: str | list[str], width: int) -> list[str]:
    """``text`` in lines of ``width``, continued two spaces in; a list of groups breaks between groups first."""
    if isinstance(text, str):
        return textwrap.wrap(text, width, subsequent_indent="  ", break_on_hyphens=False) or [""]
    lines: list[str] = []
    for k, group in enumerate(text):
        piece = group + (";" if k < len(text) - 1 else "")
        if lines and len(lines[-1]) + 1 + len(piece) <= width:
            lines[-1] += " " + piece
        elif len(piece) + (2 if lines else 0) <= width:  # a new line for the group
            lines.append(("  " if lines else "") + piece)
        else:  # longer than a line itself: the columns' names on one line, what they measured on the next
            names, _, value = piece.partition(": ")
            lines += _wrap(("  " if lines else "") + names + ":", width) + _wrap("  " + value, width)
    return lines or [""]

"""The claims table of ``pipebot reproduce`` as terminal lines: within 120 columns, or one column per transport.

The table is the dict that :func:`pipebot.hil.runners.reproduce.run_all` returns (and writes as reproduction.json):
its ``columns`` (the float model, then each transport, as many as were run: the list is data, a new
transport is one more column), its ``rows`` with ``measured`` and ``passed`` per column, and what was
bit-identical, the errors and the notes.
"""
from __future__ import annotations

import textwrap
from typing import Any

from pipebot.hil.contract.checks import FAIL, KNOWN, PASS, XPASS, verdict

TABLE_WIDTH = 120
"""The widest line of the terminal table without ``--wide``."""
# without --wide: the widest each column may be before its text wraps (claim, paper, measured, verdict)
_CAPS = (36, 22, 42, 14)
INSTRUCTION_NOTE = ("Instruction counts (pil, QEMU -icount): each step's count is exact within its run; between "
                    "identical runs about one step in 2,000 counts one instruction more or less (QEMU's virtual "
                    "clock, not the firmware: hil/links/pil/frames.py), so the minimum may read 225 or 226 from run "
                    "to run; the median does not change.")
"""The footnote wherever instruction counts are shown: what is exact in them and what is not."""
INSTRUCTION_NOTE_SHORT = ("each step's count is exact within this run; between identical runs about one step in "
                          "2,000 differs by one instruction (QEMU's clock), so min and max may differ by one")
"""The same, in one terminal line (``pipebot hil --transport pil``)."""


def cell_mark(row: dict[str, Any], column: str, symbols: bool = False) -> str:
    """The mark after a measured value: `` ok``/`` NO`` (``symbols``: ✓/✗), `` known`` for a known deviation,
    `` XPASS`` for an unexpected pass; "" where the column is not judged."""
    p = row["passed"].get(column)
    if p is None:
        return ""
    v = verdict(p, row.get("known") or "")
    if symbols:
        return {PASS: " ✓", FAIL: " ✗", KNOWN: " ✗ known", XPASS: " ✓ XPASS"}[v]
    return {PASS: " ok", FAIL: " NO", KNOWN: " known", XPASS: " XPASS"}[v]


def has_instructions(table: dict[str, Any]) -> bool:
    """Whether the table has the instruction-count row (a pil column ran): :data:`INSTRUCTION_NOTE` goes under it."""
    return any(r["claim"].startswith("instructions per control step") for r in table["rows"])


def known_lines(table: dict[str, Any]) -> list[str]:
    """One line per claim declared known: why, or that it now holds (an unexpected pass: remove ``known``)."""
    out = []
    for r in table["rows"]:
        if not r.get("known"):
            continue
        if r.get("fails"):
            out.append(f"unexpected pass: {r['claim']} holds although declared known ({r['known']}): remove "
                       "`known` from its check (exit status 1)")
        else:
            out.append(f"known deviation: {r['claim']} ({r['known']}); it does not fail the exit status")
    return out


def table_lines(table: dict[str, Any], wide: bool = False) -> list[str]:
    """The claims table as terminal lines, then what was bit-identical, the errors and the notes.

    By default it fits :data:`TABLE_WIDTH` columns: the columns that measured
    the same text share one cell (``sil=serial=can=pil: 0.068 ok``), and long
    cells wrap, continued two spaces in. ``wide`` gives one column per
    transport, one line per claim, however wide that is.
    """
    cols = table["columns"]

    def cell(r: dict[str, Any], c: str) -> str:
        return r["measured"].get(c, "") + cell_mark(r, c)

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
            [f"{where}: {err}" for where, err in table["errors"].items()] + list(table.get("notes", [])) + \
        known_lines(table) + ([INSTRUCTION_NOTE] if has_instructions(table) else [])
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
